"""An open vocabulary: a cultivar and site the simulator has never heard of go through every
step from the command line, get their own report page, and can be reprocessed."""

from peduncle.cli import main
from peduncle.config import PipelineConfig
from peduncle.storage import Storage

from .test_flows_field_trip import FAST


def test_a_new_cultivar_goes_through_every_step(sim_trip, tmp_path, prefect_harness, capsys):
    from peduncle_flows.field_trip import reprocess_cultivar_flow

    root = str(tmp_path / "storage")
    fast = [a for s in FAST for a in ("--set", s)]
    store = ["--storage", root]
    ingest = [
        "ingest",
        str(sim_trip / "recordings"),
        "--annotations",
        str(sim_trip / "annotations"),
    ]
    assert main([*ingest, "--cultivar", "california-wonder", "--site", "bundaberg", *store]) == 0
    assert main(["build", "--fruit-labels", str(sim_trip / "ground_truth"), *store]) == 0
    for kind in ("pfh-svm", "miniinception"):
        assert (
            main([*fast, "train", "--model", kind, "--cultivar", "california-wonder", *store]) == 0
        )
        assert main([*fast, "detect", "--model", f"{kind}-california-wonder", *store]) == 0
    assert main([*fast, "evaluate", *store]) == 0
    (trip,) = set(Storage(root).read("frames", columns=["trip"]).column(0).to_pylist())
    assert main([*fast, "report", "--trip", trip, *store]) == 0
    page = tmp_path / "storage" / "reports" / trip / "california-wonder.html"
    assert page.is_file() and "california-wonder" in page.read_text()
    frames = Storage(root).read("frames", columns=["cultivar", "site"]).to_pylist()
    assert {(r["cultivar"], r["site"]) for r in frames} == {("california-wonder", "bundaberg")}
    cfg = PipelineConfig.load(None, FAST).to_dict()
    done = reprocess_cultivar_flow(cultivar="california-wonder", storage=root, config=cfg)
    assert done["models"] == ["miniinception-california-wonder", "pfh-svm-california-wonder"]
    assert done["trips"] == [trip]
    capsys.readouterr()
