"""The commands end to end through `main`: arguments in, exit status and printed lines out."""

import json
from pathlib import Path

import pytest

# imported here, not inside a test: Prefect's log handlers keep the stderr they find at import,
# and a test's captured stderr is closed when the test ends (later flow logs then recurse)
import peduncle_flows.field_trip as field_trip
from peduncle.cli import main
from peduncle.cli.run import bench_argv
from peduncle.storage import Storage


def test_simulate_and_hardness(tmp_path, capsys):
    out = tmp_path / "trip"
    assert (
        main(
            [
                "simulate",
                str(out),
                "--cultivar",
                "ducati",
                "--recordings",
                "1",
                "--frames-per-recording",
                "1",
                "--seed",
                "4",
            ]
        )
        == 0
    )
    assert len(list((out / "recordings").glob("*.mcap"))) == 1
    js = tmp_path / "h.json"
    assert (
        main(
            [
                "sim-hardness",
                "--cultivar",
                "mercuno",
                "--frames",
                "2",
                "--frames-per-recording",
                "2",
                "--out",
                str(js),
                "--limit",
                "1",  # this simulator's scenes fall to some single-cue rules (docs/simulator.md)
            ]
        )
        == 0
    )
    assert (
        json.loads(js.read_text())["results"]["mercuno"]["every RoI pixel is peduncle"]["recall"]
        == 1.0
    )


def test_bad_arguments_are_clear(tmp_path, capsys):
    assert main(["--set", "filter.nope=1", "simulate", str(tmp_path)]) == 2
    assert "nope" in capsys.readouterr().err


def test_unknown_cultivar_exits_with_the_known_ones(tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(tmp_path), "--cultivar", "ducati,nope"])
    assert str(exc.value) == "unknown cultivar nope (known: ducati, mercuno, or all)"


def test_sim_hardness_fails_above_the_limit(capsys):
    args = ["sim-hardness", "--cultivar", "ducati", "--frames", "1", "--frames-per-recording", "1"]
    assert main([*args, "--limit", "0"]) == 1
    captured = capsys.readouterr()
    assert "Trivial rules inside the RoI (1 frames per cultivar, seed 12345)" in captured.out
    assert "the scenes are too easy" in captured.err


def test_the_pipeline_through_the_command_line(sim_trip, tmp_path, capsys):
    """ingest -> build -> train -> detect (MCAP and PLY exports) -> evaluate -> report."""
    store = str(tmp_path / "store")
    every = ["--set", "evaluation.split=all"]  # one recording: no test split
    rc = main(
        ["ingest", str(sim_trip / "recordings"), "--annotations", str(sim_trip / "annotations")]
        + ["--storage", store]
    )
    assert rc == 0 and "1 recording(s), 0 failed: 3 frames written" in capsys.readouterr().out
    assert main(["build", "--storage", store]) == 1  # no pepper model, no fruit labels
    assert "give --fruit-labels" in capsys.readouterr().err
    rc = main(["build", "--storage", store, "--fruit-labels", str(sim_trip / "ground_truth")])
    assert rc == 0 and "built 1 recording(s) (0 up to date" in capsys.readouterr().out
    # a mistyped folder is bad input naming the option and the path (once: ignored, exit 0,
    # now that a pepper model exists)
    typo = str(tmp_path / "ground_trth")
    assert main(["build", "--storage", store, "--fruit-labels", typo]) == 2
    assert f"error: --fruit-labels {typo}: no such directory" in capsys.readouterr().err
    # --json: stdout holds one JSON document, the human summary moves to stderr
    assert main(["build", "--json", "--storage", store]) == 0
    captured = capsys.readouterr()
    built = json.loads(captured.out)
    assert (built["parts_built"], built["parts_up_to_date"], built["storage"]) == (0, 1, store)
    assert "built 0 recording(s) (1 up to date" in captured.err
    assert main(["train", "--model", "colour-only", "--storage", store]) == 0
    assert "trained colour-only-all@" in capsys.readouterr().out
    assert main(["detect", "--model", "nope-all", "--storage", store]) == 2  # a missing name
    assert "error:" in capsys.readouterr().err
    assert main(["detect", "--model", "colour-only-all", "--storage", store, "--ply"]) == 0
    err = capsys.readouterr().out
    assert "detected with colour-only-all@" in err
    assert "Foxglove: " in err and "colour-only-all.mcap (3 frames; layout " in err
    assert "PLY: " in err and "colour-only-all-ply" in err
    # up to date: nothing detected again, and --no-export writes nothing
    rc = main(["detect", "--model", "colour-only-all", "--storage", store, "--no-export"])
    err = capsys.readouterr().out
    assert rc == 0 and "0 recording(s) (1 up to date)" in err and "Foxglove" not in err
    rc = main(
        [*every, "evaluate", "--storage", store, "--ground-truth", str(sim_trip / "ground_truth")]
    )
    captured = capsys.readouterr()
    assert rc == 0 and "ground truth: 3 frames from" in captured.err
    assert "metrics (all split)" in captured.out
    metrics = Storage(store).read("metrics", columns=["model", "cultivar"]).to_pylist()
    assert {(m["model"], m["cultivar"]) for m in metrics} == {
        ("colour-only-all", "all"),
        ("colour-only-all", "ducati"),
    }
    # another trip's truth matches nothing here: said (sweep 4, H7: once only "0 frames")
    from peduncle.sim.trip import TripSpec, write_trip

    spec = TripSpec(("ducati",), recordings=1, frames_per_recording=1, seed=99)
    write_trip(tmp_path / "other", spec)
    truth = str(tmp_path / "other" / "ground_truth")
    assert main([*every, "evaluate", "--storage", store, "--ground-truth", truth]) == 0
    assert "matches no stored frame" in " ".join(capsys.readouterr().err.split())
    # the default test split holds nothing here: once an empty table and exit 0 (sweep 3, G10)
    assert main(["evaluate", "--storage", store]) == 3
    assert "nothing to evaluate: no detections of the test split" in capsys.readouterr().err
    # once exit 1 ("no Parquet files"), as for a step that could not finish
    assert main(["evaluate", "--storage", store, "--ground-truth", typo]) == 2
    assert f"error: --ground-truth {typo}: no such directory" in capsys.readouterr().err
    empty_truth = tmp_path / "no-truth"
    empty_truth.mkdir()  # a folder without truth files is bad input too (sweep 11: exit 1)
    assert main(["evaluate", "--storage", store, "--ground-truth", str(empty_truth)]) == 2
    assert str(empty_truth) in capsys.readouterr().err
    assert main(["evaluate", "--storage", str(tmp_path / "empty")]) == 1
    assert "no detections in" in capsys.readouterr().err
    trip = "2026-03-02"
    assert main([*every, "report", "--trip", trip, "--storage", store]) == 0
    err = capsys.readouterr().out.replace("\n", "")  # rich folds long paths
    assert err.count("wrote ") == 4 + 1 + 2  # the trip's, the index, 2 trend pages
    for name in ("ducati.html", "all.html", "summary.json", "headline.csv"):
        assert f"wrote {Storage(store).report_path(trip, name)}" in err
    assert f"wrote {Storage(store).path('reports', 'index.html')}" in err
    # evaluated on every split: the pages read every split's rows (sweep 5, K3: an equality on
    # "all" left them without detections, RoIs or intervals) and do not call it held out
    page = Path(Storage(store).report_path(trip, "all.html")).read_text()
    assert "No point detections on this trip" not in page and "No regions of interest" not in page
    assert "frames held out from training" not in page and "the training ones included" in page
    summary = json.loads(Path(Storage(store).report_path(trip, "summary.json")).read_text())
    [model] = summary["cultivars"]["all"]["models"].values()
    assert model["f1_raw_ci95"] is not None
    assert main(["report", "--trip", "nope", "--storage", store]) == 2  # no such trip


@pytest.mark.parametrize(
    "argv",
    [
        ["ingest", "x.mcap", "--workers", "-1"],
        ["ingest", "x.mcap", "--workers", "two"],
        ["run", "field-trip", "--inbox", "x", "--dask-workers", "0"],
        ["run", "reprocess-cultivar", "--cultivar", "ducati", "--dask-workers", "-2"],
    ],
)
def test_a_negative_worker_count_is_a_usage_error(argv, capsys):
    # once: --workers -1 reached the thread pool ("max_workers must be greater than 0", exit 2
    # as a ValueError, the option unnamed); 0 means one per core, as the help says
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    option = "--dask-workers" if "--dask-workers" in argv else "--workers"
    assert exc.value.code == 2 and f"argument {option}: " in err and "whole number >=" in err


def test_zero_workers_is_one_per_core_and_a_negative_count_is_refused_in_the_api_too():
    from peduncle.ingest.recordings import IngestOptions

    assert IngestOptions(workers=0).threads >= 1 and IngestOptions(workers=3).threads == 3
    with pytest.raises(ValueError, match="workers must be a whole number >= 0"):
        IngestOptions(workers=-1)


def test_bench_passes_its_options_on():
    ns = type("Args", (), {"quick": True, "only": ["ingest", "build"], "out": "x.json"})
    assert bench_argv(ns) == ["--quick", "--only", "ingest", "--only", "build", "--out", "x.json"]
    ns = type("Args", (), {"quick": False, "only": [], "out": None})
    assert bench_argv(ns) == []


def test_run_calls_the_flow_with_the_options(monkeypatch, capsys, tmp_path):
    calls = {}
    monkeypatch.chdir(tmp_path)  # the inputs are checked before the flow starts: make them
    for f in ("in/recordings/r.mcap", "a.mcap", "b/x.mcap"):
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_bytes(b"recorded")
    monkeypatch.setattr("peduncle.fieldtrip.cultivar_trips", lambda storage, c: ["t1"])

    def fake(name):
        def flow(return_state, **kwargs):
            calls[name] = kwargs
            return FakeState({"reports": {"t1": ["/r/t1/all.html", "/r/t1/ducati.html"]}})

        return flow

    monkeypatch.setattr(field_trip, "field_trip_flow", fake("field-trip"))
    monkeypatch.setattr(field_trip, "reprocess_cultivar_flow", fake("reprocess"))
    args = ["--set", "filter.threshold=0.7", "run", "field-trip", "a.mcap", "b", "--inbox", "in"]
    args += ["--split", "test", "--models", "pfh-svm", "--train-frames", "41", "74"]
    args += ["--cultivar", "sven"]  # for recordings that name none (ROS 1 bags)
    assert main([*args, "--size-models", "miniinception"]) == 0
    got = calls["field-trip"]
    assert got["config"]["filter"]["threshold"] == 0.7
    assert {k: v for k, v in got.items() if k != "config"} == {
        "inbox": "in",
        "paths": ["a.mcap", "b"],
        "storage": None,
        "trip": None,
        "cultivar_if_missing": "sven",
        "site_if_missing": None,
        "date_if_missing": None,
        "split": "test",
        "train": False,
        "models": ["pfh-svm"],
        "train_frames": [41, 74],
        "size_models": ["miniinception"],
        "seed": 0,
        "task_runner": "local",
        "dask_address": None,
        "dask_workers": 2,
    }
    captured = capsys.readouterr()
    assert captured.out.splitlines()[-3:] == [
        "reports for t1:",
        "  /r/t1/all.html",
        "  /r/t1/ducati.html",
    ]
    assert "flow run 0000: " in captured.err and "/runs/flow-run/0000" in captured.err
    args = ["run", "reprocess-cultivar", "--cultivar", "ducati", "--retrain", "--seed", "3"]
    assert main([*args, "--task-runner", "dask", "--dask-workers", "4"]) == 0
    got = calls["reprocess"]
    assert {k: v for k, v in got.items() if k != "config"} == {
        "cultivar": "ducati",
        "storage": None,
        "retrain": True,
        "models": None,
        "seed": 3,
        "task_runner": "dask",
        "dask_address": None,
        "dask_workers": 4,
    }
    calls.clear()
    assert main(["run", "field-trip", "--inbox", "in"]) == 0
    assert calls["field-trip"]["paths"] is None  # no paths: None, not []
    capsys.readouterr()


class FakeState:
    """What a flow called with ``return_state=True`` gives the command."""

    def __init__(self, result: dict) -> None:
        self.state_details = type("Details", (), {"flow_run_id": "0000"})
        self._result = {"steps": [], **result}

    def result(self) -> dict:
        return self._result


def test_run_prints_its_steps_and_exits_3_when_nothing_is_new(monkeypatch, capsys, tmp_path):
    (tmp_path / "in" / "recordings").mkdir(parents=True)
    (tmp_path / "in" / "recordings" / "r.mcap").write_bytes(b"recorded")
    step = {"step": "build", "done": "1 recording(s)", "items": 6, "unit": "frames", "seconds": 2.0}
    result = {"reports": {}, "steps": [step]}
    monkeypatch.setattr(field_trip, "field_trip_flow", lambda **kw: FakeState(result))
    args = ["run", "field-trip", "--inbox", str(tmp_path / "in"), "--storage", str(tmp_path / "s")]
    assert main(args) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "build" in x)
    assert "1 recording(s)" in line and "2.0" in line and "3.0 frames/s" in line
    result.update(nothing_new=True, steps=[])
    assert main([*args, "--json"]) == 3
    summary = json.loads(capsys.readouterr().out)
    assert summary["nothing_new"] is True and summary["flow_run_id"] == "0000"
    # sweep 8: recordings that failed once left the exit status 0; a failed flow run ended in
    # a traceback
    result.update(nothing_new=False, failed=["in/recordings/bad.mcap"])
    assert main(args) == 1
    assert "1 recording(s) failed (see ingest_errors): in/recordings/bad.mcap" in " ".join(
        capsys.readouterr().err.split()
    )

    class FailedState(FakeState):
        def result(self):
            raise RuntimeError("no recording of this run could be ingested")

    monkeypatch.setattr(field_trip, "field_trip_flow", lambda **kw: FailedState({}))
    assert main([*args, "--json"]) == 1
    said = capsys.readouterr()
    assert json.loads(said.out)["errors"] == [
        "flow run 0000 failed: RuntimeError: no recording of this run could be ingested"
    ]
    assert "Traceback" not in said.err


def test_run_checks_its_inputs_before_the_flow_starts(monkeypatch, capsys, tmp_path):
    called = []
    monkeypatch.setattr(field_trip, "field_trip_flow", lambda **kw: called.append(kw))
    monkeypatch.setattr(field_trip, "reprocess_cultivar_flow", lambda **kw: called.append(kw))
    store = ["--storage", str(tmp_path / "s")]
    assert main(["run", "field-trip", *store]) == 2
    assert "give an inbox directory or recording paths" in capsys.readouterr().err
    assert main(["run", "field-trip", "--inbox", str(tmp_path / "typo"), *store]) == 2
    assert "no such directory" in capsys.readouterr().err
    for trip in ("t-a", "t-b"):
        (tmp_path / "inbox" / trip / "recordings").mkdir(parents=True)
        (tmp_path / "inbox" / trip / "recordings" / f"{trip}.mcap").write_bytes(trip.encode())
    inbox = ["--inbox", str(tmp_path / "inbox")]
    assert main(["run", "field-trip", *inbox, "--trip", "x", *store]) == 2
    assert "--trip names one trip" in capsys.readouterr().err
    assert main(["run", "reprocess-cultivar", "--cultivar", "ducati", *store]) == 2
    assert "no frames of cultivar 'ducati'" in capsys.readouterr().err
    # sweep 9: frames but no model of the kinds asked for: once refused inside the flow, after
    # Prefect's start and with a traceback
    monkeypatch.setattr("peduncle.fieldtrip.cultivar_trips", lambda storage, c: ["t1"])
    assert main(["run", "reprocess-cultivar", "--cultivar", "ducati", *store]) == 2
    assert "no trained miniinception, pfh-svm model for ducati" in capsys.readouterr().err
    assert called == []
    # --dry-run: the plan, nothing run or written
    assert main(["run", "field-trip", *inbox, "--dry-run", *store]) == 0
    err = capsys.readouterr().out
    assert "trip t-a" in err and "trip t-b" in err and "1 new" in err
    assert "train: miniinception-all, pfh-svm-all" in err
    assert called == [] and not (tmp_path / "s").exists()


def test_dry_run_says_a_copied_trip_folders_truth_will_not_be_used(tmp_path, capsys):
    """Sweep 11: `--dry-run` listed a copied trip folder's ground truth as if it were used; the
    run warns that it matches no frame of the trip (its recordings stay in the first trip)."""
    import shutil

    from peduncle.ingest.recordings import ingest_recording
    from tests.recording import factory as F

    rec = F.write(tmp_path / "first" / "recordings" / "r.mcap", F.make_frames(2))
    store = str(tmp_path / "s")
    ingest_recording(rec, Storage(store))  # into trip t1, its metadata's
    copy = tmp_path / "inbox" / "t2"
    shutil.copytree(tmp_path / "first", copy)
    (copy / "ground_truth").mkdir()
    (copy / "ground_truth" / "r.parquet").write_bytes(b"PAR1")
    inbox = ["--inbox", str(copy.parent)]  # an inbox of trip folders: t2 names its trip
    assert main(["run", "field-trip", *inbox, "--dry-run", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().out.split())
    assert "keep" in said and "in trip t1" in said
    assert f"ground truth {copy / 'ground_truth'}: not used" in said and "stays in t1" in said
