"""The field-trip and reprocess-cultivar flows, end to end on a tiny simulated trip, under one
Prefect test harness: every step runs, a report with every section is written, and a rerun
changes nothing (datasets and report files byte for byte)."""

import hashlib
import json
from pathlib import Path

import pytest

from peduncle.config import PipelineConfig
from peduncle.storage import Storage

FAST = [
    "miniinception.working_size=32",
    "miniinception.epochs=1",
    "miniinception.batch_size=2",
    "svm.c_grid=[10.0]",
    "svm.gamma_grid=[0.1]",
    "svm.cv_sample_per_class=60",
    "svm.sample_per_class=200",
    "evaluation.split=all",  # the tiny trip has one recording: evaluate whatever split it is in
    "evaluation.examples=2",
]
DATASETS = ["frames", "rois", "points", "detections", "metrics", "pose_errors", "ground_truth"]


TIMINGS = {"score_seconds", "filter_seconds", "points_per_s"}  # measured, not computed


def dataset_digest(storage: Storage, name: str, skip: set[str] = frozenset()) -> str:
    """Order-free content hash of a dataset's rows (less the `skip` columns)."""
    rows = sorted(
        json.dumps(
            {k: v for k, v in r.items() if k not in skip},
            sort_keys=True,
            default=lambda b: hashlib.sha256(b).hexdigest(),
        )
        for r in storage.read(name).to_pylist()
    )
    return hashlib.sha256("\n".join(rows).encode()).hexdigest()


def report_digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted((root / "reports").rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def field_trip_run(sim_trip, tmp_path_factory, prefect_harness):
    from peduncle_flows.field_trip import field_trip_flow

    root = tmp_path_factory.mktemp("field-trip-storage")
    cfg = PipelineConfig.load(None, FAST).to_dict()
    result = field_trip_flow(inbox=str(sim_trip), storage=str(root), config=cfg)
    return root, cfg, result


def test_field_trip_runs_every_step_and_reports(field_trip_run):
    root, _, result = field_trip_run
    s = Storage(root)
    assert result["trained"] == ["miniinception-all", "pfh-svm-all"]  # no model existed yet
    (trip,) = result["trips"]
    for name in DATASETS:
        assert s.keys(name), f"{name} is empty"
    models = set(s.read("metrics", columns=["model"]).column(0).to_pylist())
    assert models == {"miniinception-all", "pfh-svm-all"}
    html = [Path(p) for p in result["reports"][trip]]
    assert {p.name for p in html} == {"ducati.html", "all.html"}
    reports = root / "reports" / trip
    assert (reports / "summary.json").is_file() and (reports / "headline.csv").is_file()
    text = html[0].read_text()
    for section in (
        "summary",
        "published",
        "precision",
        "training",
        "example",
        "filter",
        "version",
    ):
        assert section in text.lower(), f"report lacks a {section} section"
    assert "<img" in text and 'src="data:image/png;base64,' in text  # self-contained
    for model in models:
        assert (root / "exports" / trip / f"{model}.mcap").stat().st_size > 0


def test_field_trip_rerun_is_idempotent(field_trip_run, sim_trip):
    from peduncle_flows.field_trip import field_trip_flow

    root, cfg, _ = field_trip_run
    s = Storage(root)
    before = {n: dataset_digest(s, n) for n in DATASETS}
    reports = report_digests(root)
    again = field_trip_flow(inbox=str(sim_trip), storage=str(root), config=cfg)
    assert again["trained"] == []  # models exist: nothing retrained
    assert {n: dataset_digest(s, n) for n in DATASETS} == before
    assert report_digests(root) == reports


def test_reprocess_cultivar(field_trip_run):
    from peduncle_flows.field_trip import reprocess_cultivar_flow

    root, cfg, first = field_trip_run
    result = reprocess_cultivar_flow(cultivar="ducati", storage=str(root), config=cfg)
    assert result["models"] == ["miniinception-all", "pfh-svm-all"]  # no ducati model: 'all'
    assert result["trips"] == first["trips"]
    with pytest.raises(ValueError, match="no frames of cultivar 'mercuno'"):
        reprocess_cultivar_flow(cultivar="mercuno", storage=str(root), config=cfg)


def test_deployments_schedule_and_parameters():
    from peduncle_flows.serve import deployments

    nightly, on_demand = deployments("/data/inbox", "/data/store", "30 1 * * *", "Europe/Berlin")
    assert nightly.name == "nightly" and on_demand.name == "on-demand"
    (schedule,) = nightly.schedules
    assert schedule.schedule.cron == "30 1 * * *"
    assert schedule.schedule.timezone == "Europe/Berlin"
    assert nightly.parameters == {"inbox": "/data/inbox", "storage": "/data/store"}
    assert not on_demand.schedules and on_demand.parameters == {"storage": "/data/store"}
    assert nightly.concurrency_limit == 1 and on_demand.concurrency_limit == 1


def test_field_trip_on_dask_equals_the_local_runner(field_trip_run, sim_trip, tmp_path):
    """The same flow with its tasks on a LocalCluster of 2 worker processes writes the same
    datasets, row for row (but the measured timings)."""
    from peduncle_flows.field_trip import field_trip_flow

    local_root, cfg, _ = field_trip_run
    result = field_trip_flow(
        inbox=str(sim_trip), storage=str(tmp_path), config=cfg, task_runner="dask", dask_workers=2
    )
    assert result["trained"] == ["miniinception-all", "pfh-svm-all"]
    for name in DATASETS:
        assert dataset_digest(Storage(tmp_path), name, TIMINGS) == dataset_digest(
            Storage(local_root), name, TIMINGS
        ), f"{name} differs between the Dask and the local runner"


def test_an_inbox_of_trips_and_annotations_that_arrive_a_night_later(tmp_path, prefect_harness):
    import shutil

    from peduncle.sim.trip import TripSpec, write_trip
    from peduncle_flows.field_trip import field_trip_flow

    inbox, root = tmp_path / "inbox", tmp_path / "storage"
    cfg = PipelineConfig.load(None, FAST).to_dict()
    empty = field_trip_flow(inbox=str(inbox.mkdir() or inbox), storage=str(root), config=cfg)
    assert empty["nothing_new"] and not root.exists()  # a completed run that wrote nothing
    for i, name in enumerate(["trip-a", "trip-b", "trip-c"]):
        spec = TripSpec(("ducati",), ("cleveland",), 1, 2, seed=40 + i, date=f"2026-04-0{i + 1}")
        write_trip(inbox / name, spec)
    shutil.move(inbox / "trip-c" / "annotations", tmp_path / "late-annotations")
    first = field_trip_flow(inbox=str(inbox), storage=str(root), config=cfg)
    assert first["trips"] == ["trip-a", "trip-b", "trip-c"]  # each folder names its trip
    s = Storage(root)

    def labelled(trip):
        rows = s.read("frames", columns=["trip", "labels"]).to_pylist()
        return [r["labels"] is not None for r in rows if r["trip"] == trip]

    assert all(labelled("trip-a")) and all(labelled("trip-b")) and not any(labelled("trip-c"))
    # ingested, detected and reported as not yet labelled
    assert set(first["reports"]) == {"trip-a", "trip-b", "trip-c"}
    unlabelled = json.loads((root / "reports" / "trip-c" / "summary.json").read_text())
    assert unlabelled["labelled"] is False
    assert unlabelled["cultivars"]["ducati"]["models"]["pfh-svm-all"]["targets"] == 2
    assert "not yet labelled" in (root / "reports" / "trip-c" / "ducati.html").read_text()
    built = {
        r["trip"]: r["build_hash"]
        for r in s.read("rois", columns=["trip", "build_hash"]).to_pylist()
    }
    # the annotations arrive: the next run labels trip-c's frames and rebuilds only them
    shutil.move(tmp_path / "late-annotations", inbox / "trip-c" / "annotations")
    second = field_trip_flow(inbox=str(inbox), storage=str(root), config=cfg)
    assert second["trained"] == [] and all(labelled("trip-c"))
    rebuilt = {
        r["trip"]: r["build_hash"]
        for r in s.read("rois", columns=["trip", "build_hash"]).to_pylist()
    }
    assert rebuilt["trip-a"] == built["trip-a"] and rebuilt["trip-b"] == built["trip-b"]
    assert rebuilt["trip-c"] != built["trip-c"]
    rows = s.read("rois", columns=["trip", "labels_crop"]).to_pylist()
    assert all(r["labels_crop"] is not None for r in rows if r["trip"] == "trip-c")
    labelled_now = json.loads((root / "reports" / "trip-c" / "summary.json").read_text())
    assert "labelled" not in labelled_now and "f1_filtered" in json.dumps(labelled_now)

    # another night's inbox: trip-a's recording as it was (it stays in trip-a), and trip-b's
    # with corrected labels, which is ingested again into trip-e: trip-b is left empty
    import cv2

    later = tmp_path / "inbox-2"
    for src, dst in (("trip-a", "trip-d"), ("trip-b", "trip-e")):
        shutil.copytree(inbox / src / "recordings", later / dst / "recordings")
    shutil.copytree(inbox / "trip-b" / "annotations", later / "trip-e" / "annotations")
    mask_path = sorted((later / "trip-e" / "annotations").rglob("*.png"))[0]
    mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
    mask[0, 0] = 2 if mask[0, 0] != 2 else 0
    cv2.imwrite(str(mask_path), mask)
    # sweep 8: a link to a trip folder ("latest", read first) once moved trip-e's recordings into
    # a trip called "latest"; a recording that fails once left the run's exit status 0
    # sweep 10: trip-d's copy of trip-a's recordings came with other truth, which replaced
    # trip-a's (its figures moved by centimetres, unsaid)
    import pyarrow as pa
    import pyarrow.parquet as pq

    (later / "trip-d" / "ground_truth").mkdir()
    for f in (inbox / "trip-a" / "ground_truth").glob("*.parquet"):
        t = pq.read_table(f)
        column = t.column("cut_point")
        moved = pa.array([[v + 0.05 for v in p] for p in column.to_pylist()], column.type)
        t = t.set_column(t.schema.get_field_index("cut_point"), "cut_point", moved)
        pq.write_table(t, later / "trip-d" / "ground_truth" / f.name)

    def truth_of(trip):
        rows = s.read("ground_truth", columns=["trip", "cut_point"]).to_pylist()
        return sorted(r["cut_point"] for r in rows if r["trip"] == trip)

    truth_a = truth_of("trip-a")
    (later / "latest").symlink_to("trip-e")
    broken = later / "trip-d" / "recordings" / "broken.mcap"
    broken.write_bytes(b"not a recording" * 100)
    third = field_trip_flow(inbox=str(later), storage=str(root), config=cfg)
    assert third["trips"] == ["trip-a", "trip-b", "trip-e"]
    assert third["failed"] == [str(broken)]
    assert truth_of("trip-a") == truth_a
    trips = {t: set() for t in ("frames", "detections", "metrics")}
    for name in trips:
        trips[name] = set(s.read(name, columns=["trip"]).column(0).to_pylist())
    assert trips["frames"] == trips["detections"] == trips["metrics"]  # nothing left behind
    assert "trip-b" not in trips["frames"] and {"trip-a", "trip-e"} <= trips["frames"]
    assert "trip-d" not in trips["frames"]
    # trip-b's reports went with its figures; the index lists the trips that are left
    assert not list((root / "reports" / "trip-b").glob("*"))
    index_page = (root / "reports" / "index.html").read_text()
    assert "trip-e" in index_page and "trip-b" not in index_page


def test_the_run_reports_its_steps_and_leaves_report_and_headline_artifacts(field_trip_run):
    from prefect.artifacts import Artifact

    root, _, result = field_trip_run
    steps = {s["step"]: s for s in result["steps"]}
    assert {"find trips", "build"} <= set(steps) and any(k.startswith("detect ") for k in steps)
    assert steps["build"]["unit"] == "frames" and steps["build"]["items"] > 0
    (trip,) = result["reports"]
    headline = Artifact.get(f"headline-{trip}")
    assert headline is not None and headline.type == "table"
    assert "f1" in headline.data.lower()  # the headline.csv's columns
    link = Artifact.get(f"report-{trip}-all")
    assert link is not None and link.type == "markdown"  # Prefect stores links as markdown
    # (the latest version of the key: this module's runs all write this trip's report)
    assert "](file:///" in link.data and f"/reports/{trip}/all.html)" in link.data


def test_the_config_parameter_is_typed_and_refuses_unknown_fields():
    from prefect.exceptions import ParameterTypeError

    from peduncle_flows.field_trip import field_trip_flow

    schema = field_trip_flow.parameters.model_dump()
    assert "PipelineConfig" in json.dumps(schema["properties"]["config"])
    assert "CameraConfig" in schema["definitions"]
    ok = field_trip_flow.validate_parameters({"config": {"camera": {"fx": "600"}}})
    assert ok["config"].camera.fx == 600.0
    with pytest.raises(ParameterTypeError, match="nope"):
        field_trip_flow.validate_parameters({"config": {"camera": {"nope": 1}}})


def test_two_runs_on_one_storage_take_turns(tmp_path):
    """The second run waits (and says so) until the first one's run lock is released."""
    import logging
    import threading
    import time

    from peduncle_flows.runners import storage_slot

    order, logs = [], []
    logger = logging.getLogger("test-slot")
    logger.addHandler(handler := logging.Handler())
    handler.emit = lambda record: logs.append(record.getMessage())
    logger.setLevel(logging.INFO)

    def second_run():
        with storage_slot(str(tmp_path), logger):
            order.append("second")

    with storage_slot(str(tmp_path), logger):
        t = threading.Thread(target=second_run)
        t.start()
        time.sleep(0.5)
        order.append("first done")
    t.join(10)
    assert order == ["first done", "second"]
    assert any("in use by another run: waiting" in m for m in logs)


def test_the_ground_truth_task_names_truth_files_that_match_no_frame(
    sim_trip, tmp_path, prefect_harness, monkeypatch
):
    """Sweep 10, R10 in the field-trip flow: truth files of recordings never ingested were
    dropped unsaid when the folder's other files matched."""
    import shutil

    import pyarrow.parquet as pq
    from prefect import flow

    import peduncle_flows.field_trip as FT
    from peduncle.ingest.recordings import IngestOptions, ingest_paths

    truth = shutil.copytree(sim_trip / "ground_truth", tmp_path / "truth")
    [mine] = truth.glob("*.parquet")
    t = pq.read_table(mine)
    stray = truth / "mercuno_giru_2026-03-02_r07.parquet"
    names = ["mercuno_giru_2026-03-02_r07"] * t.num_rows
    pq.write_table(t.set_column(t.schema.get_field_index("recording"), "recording", [names]), stray)
    root = tmp_path / "storage"
    ingest_paths([sim_trip / "recordings"], Storage(root), IngestOptions())
    said: list[str] = []

    class Logger:  # the run's logger, as the task sees it
        def warning(self, fmt: str, *args: object) -> None:
            said.append(fmt % args)

    monkeypatch.setattr(FT, "get_run_logger", Logger)

    @flow
    def read_truth() -> int:
        return FT.ground_truth(str(root), str(truth), PipelineConfig().to_dict(), None)

    assert read_truth() == 3
    assert len(said) == 1 and "1 of 2 file(s) match no stored frame" in said[0], said
    assert stray.name in said[0] and mine.name not in said[0]


def test_site_and_date_given_fill_in_recordings_already_stored_without_them(
    tmp_path, prefect_harness, capsys
):
    """Sweep 14, V3: `run field-trip --site giru --date ...` over a bag already stored without
    a site and date (`ingest --cultivar ducati --trip ...` earlier) planned it as ingested:
    its frames kept no site or date, unsaid. It is ingested again, its labels kept; a stored
    recording with a site of its own keeps it (said once)."""
    import cv2
    import numpy as np
    from prefect import flow

    import peduncle_flows.field_trip as FT
    from peduncle import fieldtrip
    from peduncle.cli import main
    from peduncle.ingest.recordings import IngestOptions, ingest_paths
    from tests.recording import factory as F

    trip = tmp_path / "inbox" / "2026-03-16"
    frames = F.make_frames(2, seed=1)
    bare = F.write(trip / "recordings" / "bare.mcap", frames, F.Spec(metadata=None))
    other = F.write(
        trip / "recordings" / "other.mcap", F.make_frames(2, seed=2), F.Spec(metadata=None)
    )
    masks = trip / "annotations" / "bare"
    masks.mkdir(parents=True)
    mask = np.zeros((24, 32), np.uint8)
    mask[4:9, 5:12] = 1
    cv2.imwrite(str(masks / f"{frames[0].stamp_ns}.png"), mask)
    root = tmp_path / "storage"
    facts = {"cultivar": "ducati", "trip": "2026-03-16"}
    ingest_paths(
        [bare], Storage(root), IngestOptions(annotations=str(trip / "annotations"), **facts)
    )
    # another stored with a cultivar and site of its own (given when it was ingested)
    ingest_paths(
        [other], Storage(root), IngestOptions(**facts | {"cultivar": "sven", "site": "mackay"})
    )
    columns = ["recording", "stamp_ns", "site", "date", "cultivar", "trip", "labels"]

    def stored():
        return {
            (r["recording"], r["stamp_ns"]): r
            for r in Storage(root).read("frames", columns=columns).to_pylist()
        }

    before = stored()
    assert {r["site"] for r in before.values()} == {None, "mackay"}
    given = {"cultivar": "ducati", "site": "giru", "date": "2026-03-16"}
    [plan] = fieldtrip.read_once(
        [fieldtrip.plan_trip(Storage(root), t) for t in fieldtrip.find_trips(str(trip.parent))]
    )[0]
    assert plan.new == [] and plan.relabel == [] and plan.fill == {}  # no facts given
    [plan] = [
        fieldtrip.plan_trip(Storage(root), t, given) for t in fieldtrip.find_trips(str(trip.parent))
    ]
    assert plan.new == [] and plan.relabel == []
    assert plan.fill == {
        str(bare): {"site": "giru", "date": "2026-03-16"},
        str(other): {"date": "2026-03-16"},
    }
    assert fieldtrip.kept_values([plan], given) == [
        f"--{k} {given[k]}: 1 recording(s) already stored keep their own {k} (`peduncle ingest "
        f"FILE --{k} ...` changes it)"
        for k in ("cultivar", "site")
    ]
    # --dry-run says so
    inbox = ["--inbox", str(trip.parent), "--storage", str(root)]
    options = ["--cultivar", "ducati", "--site", "giru", "--date", "2026-03-16"]
    assert main(["run", "field-trip", *inbox, *options, "--dry-run"]) == 0
    said = " ".join("".join(capsys.readouterr()).split())  # the plan, and warnings on stderr
    reason = "its stored frames have no site, date: filled in from --site giru, --date 2026-03-16"
    assert f"ingest {bare} again ({reason})" in said
    assert "1 recording(s) already stored keep their own site" in said
    assert stored() == before  # a dry run writes nothing

    @flow
    def plan_and_ingest() -> list[str]:  # the field-trip flow's planning and ingest, as wired
        plans = FT.find_trips(str(root), str(trip.parent), None, None, None, given)
        return [
            f
            for p in plans
            for f in FT._ingest(
                str(root), p, p["name"], PipelineConfig().to_dict(), given, None, FT.Steps()
            )
        ]

    assert plan_and_ingest() == []  # nothing failed
    after = stored()
    assert set(after) == set(before)
    for key, row in after.items():
        own = ("ducati", "giru") if key[0] == "bare" else ("sven", "mackay")  # other keeps its own
        assert (row["cultivar"], row["site"]) == own
        assert (row["date"], row["trip"]) == ("2026-03-16", "2026-03-16")
        assert row["labels"] == before[key]["labels"]  # the labels kept
    assert sum(r["labels"] is not None for r in after.values()) == 1
    # filled in: a rerun plans nothing
    [plan] = [
        fieldtrip.plan_trip(Storage(root), t, given) for t in fieldtrip.find_trips(str(trip.parent))
    ]
    assert plan.fill == {} and plan.new == [] and plan.relabel == []
