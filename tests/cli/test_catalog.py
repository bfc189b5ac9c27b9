"""`peduncle models`, `trips` and `sql`: results on stdout (JSON parsed back), messages on
stderr, exit codes 0 / 1 / 2 / 3."""

import argparse
import csv
import io
import json
import sys

import pytest

from peduncle.cli import catalog, main
from peduncle.cli.console import ExitCode
from tests.catalog_store import SETTINGS, TRIP, stored


@pytest.fixture(scope="module")
def store(sim_trip, tmp_path_factory):
    return stored(sim_trip, tmp_path_factory.getbasetemp() / "catalog-store")


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_every_option_has_help():
    p = argparse.ArgumentParser(prog="peduncle")
    catalog.add_commands(p.add_subparsers(dest="command", required=True))
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == {"models", "trips", "sql"}
    for name, p in sub.choices.items():
        for action in p._actions:
            assert action.help, f"{name} {action.option_strings or action.dest} has no help"


def test_models(store, capsys):
    storage, first = store
    rc, out, err = run(["models", "--storage", storage.root, "--json"], capsys)
    assert rc == ExitCode.DONE
    models = {m["name"]: m for m in json.loads(out)}
    assert set(models) == {"pepper-hsv", *first}
    svm = models["pfh-svm-all"]
    assert [v["latest"] for v in svm["versions"]].count(True) == 1
    assert svm["latest"] in {v["version"] for v in svm["versions"]}
    assert models["pfh-svm-all-2f"]["versions"][0]["trained_on"]["frames"]["used"] == 2
    rc, out, _ = run(["models", "--storage", storage.root, "--name", "colour-only-all"], capsys)
    assert rc == ExitCode.DONE and "colour-only-all" in out and "(LATEST)" in out
    assert "pfh-svm-all" not in out


def test_a_model_whose_training_data_changed_is_said(store, sim_trip, capsys, tmp_path):
    """Sweep 3, G2: labels corrected and rebuilt after training: `models`, `evaluate` and the
    report went on showing the model and its figures as if it had learnt from today's data."""
    import shutil
    from pathlib import Path

    import numpy as np

    root = str(shutil.copytree(store[0].root, tmp_path / "copy"))
    assert "changed since" not in run(["models", "--storage", root], capsys)[2]
    ann = Path(shutil.copytree(sim_trip / "annotations", tmp_path / "ann"))
    import cv2

    mask = sorted(ann.rglob("*.png"))[0]
    cv2.imwrite(str(mask), np.zeros_like(cv2.imread(str(mask), cv2.IMREAD_UNCHANGED)))
    recordings = str(sim_trip / "recordings")
    assert run(["ingest", recordings, "--annotations", str(ann), "--storage", root], capsys)[0] == 0
    assert run(["build", "--storage", root], capsys)[0] == 0
    rc, out, err = run(["models", "--storage", root, "--json"], capsys)
    changed = {m["name"]: m["versions"][-1]["data_changed"] for m in json.loads(out)}
    assert changed["colour-only-all"] == changed["pfh-svm-all"] == [sim_trip_recording(sim_trip)]
    assert changed["pepper-hsv"] == []
    err = " ".join(run(["models", "--storage", root], capsys)[2].split())
    assert "colour-only-all@" in err and "whose rows have changed since" in err
    settings = [x for s in SETTINGS for x in ("--set", s)]
    rc, _, err = run(["evaluate", "--storage", root, *settings], capsys)
    assert "the model learnt from 1 recording(s) whose rows have changed" in " ".join(err.split())
    # sweep 6b, M6: the report chose its best model on such validation figures without a word
    assert run(["report", "--trip", TRIP, "--storage", root, *settings], capsys)[0] == 0
    page = " ".join((Path(root) / "reports" / TRIP / "all.html").read_text().split())
    assert "colour-only-all learnt from 1 recording(s) whose rows have changed since" in page


def test_a_trip_renamed_by_re_ingesting_is_retired_by_report(store, sim_trip, capsys, tmp_path):
    """Sweep 3, G5: every recording of a trip re-ingested under another trip name left the old
    trip's figures, reports and exports behind, and `report --trip OLD` (exit 2: no such trip)
    could not remove them; only the field-trip flow retired such a trip."""
    import shutil
    from pathlib import Path

    from peduncle.export import export_trip
    from peduncle.storage import Storage

    root = Path(shutil.copytree(store[0].root, tmp_path / "copy"))
    export_trip(Storage(str(root)), TRIP, "colour-only-all")
    assert list((root / "reports" / TRIP).iterdir()) and list((root / "exports" / TRIP).iterdir())
    args = [str(sim_trip / "recordings"), "--trip", "renamed", "--storage", str(root)]
    assert run(["ingest", *args], capsys)[0] == 0
    rc, out, err = run(["report", "--trip", TRIP, "--storage", str(root)], capsys)
    assert rc == ExitCode.DONE and "has no recordings any more" in err
    # N5: nor the empty folders
    assert not (root / "reports" / TRIP).exists() and not (root / "exports" / TRIP).exists()
    # N5: `trips` said its build was done, and counted the moved recordings' splits rows there
    rc, out, _ = run(["--json", "trips", "--storage", str(root)], capsys)
    listed = {t["trip"]: t for t in json.loads(out)}
    old = listed[TRIP]
    assert (old["recordings"], old["splits"]) == (0, {})
    assert old["build"]["state"] == "stale" and old["build"]["left_behind"] > 0
    metrics = Storage(str(root)).read("metrics", columns=["trip"]).to_pylist()
    assert TRIP not in {m["trip"] for m in metrics}
    assert TRIP not in (root / "reports" / "index.html").read_text()
    rc, _, err = run(["report", "--trip", TRIP, "--storage", str(root)], capsys)
    assert rc == ExitCode.BAD_INPUT and "no trip" in err  # nothing left of it: unknown now


def test_detect_writes_a_damaged_detections_part_again(store, capsys, tmp_path):
    """Sweep 3, G8: one damaged detections part stopped every detect (exit 2: it reads the
    dataset first), so the step that could rewrite it never ran."""
    import shutil
    from pathlib import Path

    root = Path(shutil.copytree(store[0].root, tmp_path / "copy"))
    parts = root / "datasets" / "detections"
    [mine] = parts.rglob("model=colour-only-all/*.parquet")
    [other] = parts.rglob("model=pfh-svm-all/*.parquet")
    for part in (mine, other):
        part.write_bytes(part.read_bytes()[:64])
    settings = [x for s in SETTINGS for x in ("--set", s)]
    argv = ["detect", "--model", "colour-only-all", "--no-export", "--storage", str(root)]
    rc, out, err = run([*argv, *settings], capsys)
    err = " ".join(err.split())
    assert rc == ExitCode.DONE and "1 damaged detections part(s) (not readable)" in err
    assert "1 detections part(s) still do not read" in err and other.name in err
    import pyarrow.parquet as pq

    assert pq.read_table(mine).num_rows > 0  # whole again


def test_evaluate_says_when_detections_are_of_an_older_model_version(store, capsys, tmp_path):
    """Sweep 3, G11: after a retrain without detect, evaluate scored the older version's
    detections without a word (the report then showed them under the model's name)."""
    import shutil

    root = str(shutil.copytree(store[0].root, tmp_path / "copy"))
    settings = [x for s in SETTINGS for x in ("--set", s)]
    for model, said in (("pfh-svm-all", True), ("colour-only-all", False)):
        rc, _, err = run(["evaluate", "--model", model, "--storage", root, *settings], capsys)
        assert rc == ExitCode.DONE
        assert ("these detections are of version" in " ".join(err.split())) is said, err
    # --json carries them too (sweep 5, K5: a script once saw none)
    argv = ["--json", "evaluate", "--model", "pfh-svm-all", "--storage", root, *settings]
    rc, out, _ = run(argv, capsys)
    assert any("these detections are of version" in w for w in json.loads(out)["warnings"])


def sim_trip_recording(sim_trip) -> str:
    [rec] = (sim_trip / "recordings").glob("*.mcap")
    return rec.stem


def test_models_unknown_and_none(store, capsys, tmp_path):
    storage, _ = store
    rc, out, err = run(["models", "--storage", storage.root, "--name", "nope"], capsys)
    assert rc == ExitCode.BAD_INPUT and not out and "nope" in err
    rc, out, err = run(["models", "--storage", str(tmp_path), "--json"], capsys)
    assert rc == ExitCode.NOTHING_TO_DO and "no models" in err
    assert json.loads(out) == {"exit_code": 3, "errors": []}  # stdout: one JSON document


def test_trips(store, capsys):
    storage, _ = store
    settings = [a for s in SETTINGS for a in ("--set", s)]
    rc, out, _ = run(["trips", "--storage", storage.root, "--json", *settings], capsys)
    assert rc == ExitCode.DONE
    (trip,) = json.loads(out)
    assert trip["trip"] == TRIP and trip["frames"]["labelled"] == 3
    assert trip["build"]["state"] == "done"
    steps = trip["models"]
    assert steps["colour-only-all"]["report"]["state"] == "done"
    assert steps["pfh-svm-all"]["detections"]["made_with"] == "older"
    assert steps["pfh-svm-all-2f"]["detections"]["state"] == "missing"
    argv = ["trips", "--storage", storage.root, "--trip", TRIP, "--quick", *settings]
    rc, out, _ = run(argv, capsys)
    assert rc == ExitCode.DONE and TRIP in out and "stale (older version)" in out


def test_trips_unknown_and_none(store, capsys, tmp_path):
    storage, _ = store
    rc, out, err = run(["trips", "--storage", storage.root, "--trip", "2026-01-01"], capsys)
    assert rc == ExitCode.BAD_INPUT and not out and "2026-01-01" in err
    rc, out, err = run(["trips", "--storage", str(tmp_path)], capsys)
    assert rc == ExitCode.NOTHING_TO_DO and not out and "no trips" in err


def test_sql(store, capsys):
    storage, _ = store
    query = f"SELECT trip, recording, colour FROM frames WHERE trip = '{TRIP}' ORDER BY stamp_ns"
    rc, out, err = run(["sql", query, "--storage", storage.root, "--json"], capsys)
    assert rc == ExitCode.DONE and "3 row(s)" in err
    rows = json.loads(out)
    assert len(rows) == 3 and list(rows[0]) == ["trip", "recording", "colour"]
    assert rows[0]["trip"] == TRIP and rows[0]["colour"].endswith(" bytes>")  # not the bytes
    rc, out, _ = run(["sql", query, "--storage", storage.root, "--csv"], capsys)
    got = list(csv.reader(io.StringIO(out)))
    assert got[0] == ["trip", "recording", "colour"] and len(got) == 4 and got[1][0] == TRIP
    rc, out, _ = run(["sql", "SELECT count(*) AS n FROM rois", "--storage", storage.root], capsys)
    assert rc == ExitCode.DONE and " n " in out


def test_sql_errors(store, capsys, tmp_path, monkeypatch):
    storage, _ = store
    rc, out, err = run(["sql", "SELECT * FROM nope", "--storage", storage.root], capsys)
    assert rc == ExitCode.BAD_INPUT and not out and "nope" in err
    for empty in ("", ";", "-- only a comment"):  # before: AttributeError, a traceback
        rc, out, err = run(["sql", empty, "--storage", storage.root], capsys)
        assert rc == ExitCode.BAD_INPUT and "holds no SQL statement" in err
    rc, out, err = run(["sql", "SELECT 1", "--storage", "memory://catalog-cli"], capsys)
    # sweep 11: an in-memory root is refused by every command (`sql`'s own refusal of URL
    # roots: tests/test_catalog.py)
    assert rc == ExitCode.BAD_INPUT and "in-memory filesystem keeps nothing" in err
    rc, out, err = run(["sql", "SELECT 1", "--storage", str(tmp_path)], capsys)
    assert rc == ExitCode.NOTHING_TO_DO and not out
    rc, out, err = run(["sql", "SELECT 1", "--storage", storage.root, "--json", "--csv"], capsys)
    assert rc == ExitCode.BAD_INPUT
    monkeypatch.setitem(sys.modules, "duckdb", None)  # as if it were not installed
    rc, out, err = run(["sql", "SELECT 1", "--storage", storage.root], capsys)
    assert rc == ExitCode.SOME_FAILED and "pip install 'peduncle[sql]'" in err


def test_sql_writes_nothing(store, capsys, tmp_path):
    """Sweep 8, P6: the sandbox lets DuckDB into the dataset folders, and COPY ... TO rewrote a
    part there. Only SELECT (and EXPLAIN of one) runs now; anything else is bad input."""
    import shutil
    from pathlib import Path

    root = Path(shutil.copytree(store[0].root, tmp_path / "copy"))
    [part, *_] = sorted((root / "datasets" / "rois").rglob("*.parquet"))
    before = part.read_bytes()
    copy = f"COPY (SELECT 1 AS x) TO '{part}' (FORMAT parquet)"
    for query in (
        copy,
        f"SELECT 1; {copy}",  # one read, then the write
        f"EXPLAIN ANALYZE {copy}",  # EXPLAIN ANALYZE runs its statement
        "INSERT INTO rois SELECT * FROM rois",
        f"ATTACH '{tmp_path / 'x.db'}'",
        "SET enable_external_access=true",
    ):
        rc, out, err = run(["sql", query, "--storage", str(root)], capsys)
        assert rc == ExitCode.BAD_INPUT and not out, query
        assert "peduncle sql only reads" in " ".join(err.split()), query
    assert part.read_bytes() == before
    assert not (tmp_path / "x.db").exists()
    for query in ("EXPLAIN SELECT count(*) FROM rois", "DESCRIBE frames"):
        rc, out, err = run(["sql", query, "--storage", str(root)], capsys)
        assert rc == ExitCode.DONE, (query, err)


def test_sql_over_a_dataset_folder_that_is_a_symlink(store, capsys, tmp_path):
    """Sweep 5, K4: a dataset folder moved to another disk and linked back read everywhere but
    in `sql`, where DuckDB's sandbox refused it ("Permission Error")."""
    import shutil
    from pathlib import Path

    root = Path(shutil.copytree(store[0].root, tmp_path / "copy"))
    (root / "datasets" / "frames").rename(tmp_path / "frames-elsewhere")
    (root / "datasets" / "frames").symlink_to(tmp_path / "frames-elsewhere")
    rc, out, err = run(["sql", "SELECT count(*) AS n FROM frames", "--storage", str(root)], capsys)
    assert rc == ExitCode.DONE and " 3 " in out, err


def test_sql_over_a_damaged_or_stray_part(store, capsys, tmp_path):
    """Sweep 3, G7: one damaged part was a DuckDB traceback (exit 1) for every query, and a
    stray copy of a part was read as data (the view globbed the folder)."""
    import shutil
    from pathlib import Path

    root = Path(shutil.copytree(store[0].root, tmp_path / "copy"))
    [part, *_] = sorted((root / "datasets" / "rois").rglob("*.parquet"))
    part.write_bytes(part.read_bytes()[:100])
    rc, out, err = run(["sql", "SELECT count(*) AS n FROM frames", "--storage", str(root)], capsys)
    assert rc == ExitCode.DONE and " 3 " in out  # the other datasets still answer
    assert f"{part.name} is damaged" in " ".join(err.split())
    rc, out, err = run(["sql", "SELECT * FROM rois", "--storage", str(root)], capsys)
    assert rc == ExitCode.BAD_INPUT and "no view rois" in " ".join(err.split())
    [frames] = (root / "datasets" / "frames").rglob("*.parquet")
    shutil.copy(frames, frames.with_name("copy.parquet"))
    rc, out, err = run(["sql", "SELECT count(*) FROM frames", "--storage", str(root)], capsys)
    assert rc == ExitCode.BAD_INPUT and "copy.parquet is not one of its parts" in err


@pytest.mark.parametrize(
    "command",
    [
        ["detect", "--model", "colour-only-all", "--trip", "nosuch"],
        ["detect", "--model", "nosuch-all"],
        ["evaluate", "--trip", "nosuch"],
        ["report", "--trip", "nosuch"],
        ["train", "--model", "colour-only", "--cultivar", "nosuch"],
    ],
)
def test_an_unknown_name_is_bad_input_naming_the_known_ones(store, capsys, command):
    """Before: exit 1, and "run build first" for a trip that does not exist."""
    storage, _ = store
    rc, _, err = run([*command, "--storage", storage.root], capsys)
    assert rc == ExitCode.BAD_INPUT and "nosuch" in err
    if "nosuch-all" not in command:
        assert "(trips: " in err or "(cultivars: " in err


@pytest.mark.parametrize(
    "ref,why",
    [("pfh-svm-all@", "the version after '@' is empty"), ("@v1", "name before '@' is empty")],
)
def test_a_malformed_model_reference_is_bad_input(store, capsys, ref, why):
    """Sweep 8, P10: `detect --model pfh-svm-all@` exited 1, as if detection had failed."""
    storage, _ = store
    rc, out, err = run(["detect", "--model", ref, "--no-export", "--storage", storage.root], capsys)
    assert rc == ExitCode.BAD_INPUT and not out
    assert why in " ".join(err.split())


def test_a_signal_after_train_saved_its_model_says_it_is_saved(
    store, capsys, tmp_path, monkeypatch
):
    """Sweep 3, G12: SIGTERM while `train` printed its summary (the model already saved) said
    "run the command again", and the rerun trained the same model once more."""
    import shutil

    from peduncle.cli import Terminated
    from peduncle.cli import models as cli_models

    root = str(shutil.copytree(store[0].root, tmp_path / "copy"))

    def signalled(*args):  # the signal arrives as the summary prints
        raise Terminated

    monkeypatch.setattr(cli_models, "print_trained", signalled)
    rc, _, err = run(["train", "--model", "colour-only", "--storage", root], capsys)
    err = " ".join(err.split())
    assert rc == 143 and "run the command again" not in err
    assert "saved whole" in err
    rc, out, _ = run(["models", "--storage", root, "--name", "colour-only-all", "--json"], capsys)
    assert f"after model colour-only-all@{json.loads(out)[0]['latest']} was saved" in err
    # and a signal before anything is saved still asks for a rerun
    monkeypatch.setattr("peduncle.train.train", lambda *a, **k: signalled())
    rc, _, err = run(["train", "--model", "colour-only", "--storage", root], capsys)
    assert rc == 143 and "run the command again" in " ".join(err.split())


def test_recordings_without_depth_are_no_work_for_a_model_of_3d_points(store, capsys, tmp_path):
    """Sweep 6, L4: colour-only images in a trip: PFH-SVM (3D points) detected "1 recording(s)"
    with 0 RoIs at every run, and `trips` called its detections stale for good."""
    import shutil

    from peduncle import catalog as C
    from tests.colour_images import write_labelled_images

    root = str(shutil.copytree(store[0].root, tmp_path / "copy"))
    folder = write_labelled_images(tmp_path / "img", 2)
    images = ["ingest-images", str(folder), "--labels", str(folder / "labels.csv")]
    assert run([*images, "--cultivar", "ducati", "--trip", TRIP, "--storage", root], capsys)[0] == 0
    settings = [x for s in SETTINGS for x in ("--set", s)]
    assert run([*settings, "build", "--storage", root], capsys)[0] == 0
    detect = [*settings, "detect", "--model", "pfh-svm-all", "--no-export", "--storage", root]
    rc, out, err = run(detect, capsys)
    assert rc == 0 and "2 recording(s) without depth (colour-only) passed over" in " ".join(
        err.split()
    )
    rc, out, _ = run(detect, capsys)
    assert rc == 0 and "0 recording(s) (1 up to date)" in out  # before: 2 more, every run
    from peduncle.config import PipelineConfig
    from peduncle.storage import Storage

    cfg = PipelineConfig.load(None, SETTINGS)
    for quick in (True, False):
        (t,) = C.trips(Storage(root), cfg, quick=quick)
        assert t.models["pfh-svm-all"]["detections"]["state"] == C.DONE
    # a trip of images alone: nothing such a model can do there
    assert (
        run([*images, "--cultivar", "ducati", "--trip", "photos", "--storage", root], capsys)[0]
        == 0
    )
    assert run([*settings, "build", "--storage", root], capsys)[0] == 0
    (photos,) = C.trips(Storage(root), cfg, "photos", quick=True)
    steps = photos.models["pfh-svm-all"]
    assert {steps[k]["state"] for k in steps} == {C.NOT_APPLICABLE}


def test_evaluate_of_an_unknown_model_is_a_usage_error_naming_the_models(store, capsys):
    """Sweep 6, L5: "no detections for trip=None model=nope", exit 1."""
    rc, _, err = run(["evaluate", "--model", "nope", "--storage", store[0].root], capsys)
    err = " ".join(err.split())
    assert rc == ExitCode.BAD_INPUT and "no model 'nope'" in err and "colour-only-all" in err


@pytest.mark.parametrize("pointer", ["v0000000000ff\n", "", "a/b"])
def test_models_with_a_dangling_latest_lists_the_others_and_says_which(
    store, capsys, tmp_path, pointer
):
    """Sweep 10, R12: a LATEST naming a version whose folder is gone (or naming none at all)
    hid every model (`models` failed) or passed unsaid."""
    import shutil
    from pathlib import Path

    root = Path(shutil.copytree(store[0].root, tmp_path / "copy"))
    latest = root / "models" / "pfh-svm-all" / "LATEST"
    shutil.rmtree(latest.parent / latest.read_text().strip())
    latest.write_text(pointer)
    rc, out, err = run(["models", "--storage", str(root), "--json"], capsys)
    assert rc == ExitCode.DONE
    models = {m["name"]: m for m in json.loads(out)}
    assert set(models) == {"pepper-hsv", *store[1]}
    assert models["pfh-svm-all"]["latest"] is None
    assert [v["version"] for v in models["pfh-svm-all"]["versions"]] == [store[1]["pfh-svm-all"]]
    err = " ".join(err.split())
    assert f"pfh-svm-all: {latest} names" in err and "LATEST" in err
    assert ("not stored (dangling)" in err) is bool(pointer.strip() == "v0000000000ff")
    assert len(models["pfh-svm-all"]["problems"]) == 1
    rc, out, _ = run(["models", "--storage", str(root)], capsys)
    assert rc == ExitCode.DONE and "colour-only-all" in out and "pfh-svm-all-2f" in out


def test_a_damaged_manifest_is_said_damaged_not_no_longer_stored(store, capsys, tmp_path):
    """Sweep 10, R13: a truncated manifest.json made `models` fail for every model and
    `evaluate` call the version "no longer stored"."""
    import shutil
    from pathlib import Path

    root = Path(shutil.copytree(store[0].root, tmp_path / "copy"))
    version = store[1]["colour-only-all"]
    manifest = root / "models" / "colour-only-all" / version / "manifest.json"
    manifest.write_bytes(manifest.read_bytes()[:40])
    rc, out, err = run(["models", "--storage", str(root), "--json"], capsys)
    assert rc == ExitCode.DONE
    models = {m["name"]: m for m in json.loads(out)}
    assert "pfh-svm-all" in models and models["colour-only-all"]["versions"] == []
    err = " ".join(err.split())
    assert f"colour-only-all@{version}: its manifest {manifest} is damaged" in err
    settings = [x for s in SETTINGS for x in ("--set", s)]
    argv = ["evaluate", "--model", "colour-only-all", "--storage", str(root), *settings]
    rc, _, err = run(argv, capsys)
    err = " ".join(err.split())
    assert f"manifest {manifest} is damaged" in err and "no longer stored" not in err, err
