"""The comparative study: its config, how it sizes the trips, its figures and choices (on
synthetic detections), and one tiny study end to end through `peduncle study` (the protocol's
order, the report files, a rerun that reuses everything)."""

import json
import zlib
from pathlib import Path

import numpy as np
import pytest

from peduncle import evaluation, study
from peduncle import train as T
from peduncle.cli import main
from peduncle.config import PipelineConfig, SplitConfig
from peduncle.metrics import f1_of_counts
from peduncle.storage import Storage
from peduncle.study import (
    Measured,
    ModelRun,
    StudyConfig,
    StudyError,
    choose,
    split_counts,
    trip_results,
)

# ------------------------------------------------------------------------------ configuration


def test_config_is_validated():
    assert StudyConfig().sizes == (20, 41, 74, 150, 300)
    assert StudyConfig(sizes=(74, 20)).sizes == (20, 74)  # sorted
    for bad in (
        {"sizes": ()},
        {"sizes": (0,)},
        {"sizes": (5, 5)},
        {"seeds": (1, 1)},
        {"kinds": ("yolo",)},
        {"epochs": 0},
        {"dev_trip": "study-train"},  # two trips, one name
        {"test_seed": 1001},  # not a fresh seed
        {"dev_date": "2026-13-01"},
        {"frame_yield": 0.0},
        {"choose_on": "best_f1"},
        {"compare": ("pfh-svm", "pfh-svm")},
        {"test_trip": "a/b"},
    ):
        with pytest.raises(ValueError):
            StudyConfig(**bad)
    quick = StudyConfig.quick()
    assert quick.sizes == (4, 8) and quick.train_trip != StudyConfig().train_trip


def test_training_trip_has_enough_training_recordings():
    split = SplitConfig()
    cfg = StudyConfig()
    n = study.training_recordings(cfg, split)
    counts = split_counts(n, split)
    per = cfg.train_frames_per_recording * len(cfg.cultivars) * cfg.frame_yield
    assert counts["train"] * per >= 300 and counts["validation"] >= 1
    # one recording fewer would not do (the smallest count that does)
    fewer = split_counts(n - 1, split)
    assert fewer["train"] * per < 300 or not fewer["validation"]
    # whole recordings per split: the counts always add up
    assert sum(counts.values()) == n
    plans = study.trip_plans(StudyConfig(dev_frames=30, trip_frames_per_recording=6), split)
    assert plans["dev"].recordings == 3 and plans["dev"].split == "test"  # 30 / (2 x 6), up
    assert plans["train"].split is None and plans["test"].seed != plans["dev"].seed


# ------------------------------------------------------------------------------ figures

GRID = [0.0, 0.5, 1.0]


def _det(frame: int, tp: int, fp: int, fn: int, threshold: float = 0.5) -> dict:
    """A detection row whose counts are (tp, fp, fn) at every grid threshold."""
    return {
        "cultivar": "ducati",
        "recording": "r",
        "stamp_ns": frame,
        "pepper_index": 0,
        "is_target": True,
        "model_version": "v",
        "n_points": 100,
        "threshold": threshold,
        "grid": GRID,
        **{
            f"{p}_{c}": [v] * 3
            for p in ("raw", "filtered")
            for c, v in zip("tp fp fn".split(), (tp, fp, fn), strict=True)
        },
    }


def _measured(counts: list[tuple[int, int, int]], cuts: list[bool]) -> Measured:
    dets = [_det(i, *c) for i, c in enumerate(counts)]
    errors = [
        {
            "cultivar": "ducati",
            "recording": "r",
            "stamp_ns": i,
            "pepper_index": 0,
            "has_pose": True,
            "cut_success": c,
            "heuristic_cut_success": False,
        }
        for i, c in enumerate(cuts)
    ]
    metrics = {
        "raw_best_f1": 0.9,
        "filtered_best_f1": 0.95,
        "filtered_ap": 0.5,
        "targets": len(cuts),
        "peduncles_found": len(cuts),
        "points_per_s": 1.0,
    }
    return Measured(metrics, dets, errors)


def _run(kind: str, n: int, seed: int, filtered: float | None = 0.5) -> ModelRun:
    name = f"{kind}-all-{n}f"
    return ModelRun(kind, n, seed, name, f"v{seed}", {"filtered_threshold": filtered}, False, 0.0)


def _synthetic(cfg: StudyConfig):
    """MiniInception finds most of the peduncle on every frame, PFH-SVM little."""
    runs, measured = [], {}
    for n in cfg.sizes:
        for s in cfg.seeds:
            a, b = _run("miniinception", n, s), _run("pfh-svm", n, s)
            measured[a.ref] = _measured([(8 + s, 1, 2)] * 6, [True] * 5 + [False])
            measured[b.ref] = _measured([(2, 6, 8 + s)] * 6, [False] * 6)
            runs += [a, b]
    return runs, measured


def test_trip_results_pool_the_seeds_and_pair_the_models():
    cfg = StudyConfig(sizes=(2, 3), seeds=(0, 1), kinds=("miniinception", "pfh-svm"))
    pcfg = study.study_pipeline(PipelineConfig())
    runs, measured = _synthetic(cfg)
    res = trip_results("t", measured, runs, cfg, pcfg)
    assert res.frames == 6
    row = next(r for r in res.curve if (r["kind"], r["train_frames"]) == ("miniinception", 2))
    f = row["f1_filtered"]
    # pooled: F1 of the seeds' counts summed; beside it each seed's own F1
    per_seed = [float(f1_of_counts(np.array([6 * (8 + s), 6, 12]))) for s in (0, 1)]
    pooled = float(f1_of_counts(np.array([6 * 8 + 6 * 9, 12, 24])))
    assert f["pooled"] == pytest.approx(pooled)
    assert f["per_seed"] == pytest.approx(per_seed)
    assert (f["min"], f["max"]) == pytest.approx((min(per_seed), max(per_seed)))
    assert f["mean"] == pytest.approx(np.mean(per_seed))
    assert f["ci95"][0] <= f["pooled"] <= f["ci95"][1]
    assert row["cut_success"]["pooled"] == pytest.approx(5 / 6)
    assert row["oracle_f1_filtered"]["mean"] == 0.95  # the bound, kept apart
    # per model: the same figures `evaluation.estimates` gives
    a = runs[0]
    alone, _ = evaluation.estimates(
        {a.ref: (measured[a.ref].detections, measured[a.ref].errors)}, pcfg, {a.ref: 0.5}
    )
    assert res.models[a.ref]["f1_filtered"] == pytest.approx(alone[a.ref]["f1_filtered"])
    # paired, A - B: MiniInception clearly ahead on every frame
    (c2, c3) = res.comparisons
    assert (c2["train_frames"], c2["a"], c2["b"]) == (2, "miniinception", "pfh-svm")
    assert c2["f1_filtered"]["difference"] > 0 and c2["f1_filtered"]["ci95"][0] > 0
    assert c2["f1_filtered"]["verdict"] == "MiniInception beats PFH-SVM"
    assert [p["seed"] for p in c2["f1_filtered"]["per_seed"]] == [0, 1]
    assert res.heuristic_cut_success["rate"] == 0.0


def test_pooling_keeps_each_seeds_filtered_threshold():
    cfg = StudyConfig(sizes=(2,), seeds=(0, 1), kinds=("pfh-svm",))
    pcfg = study.study_pipeline(PipelineConfig())
    runs = [_run("pfh-svm", 2, 0, filtered=0.0), _run("pfh-svm", 2, 1, filtered=1.0)]
    measured = {}
    for r, (lo_counts, hi_counts) in zip(
        runs, (((9, 1, 1), (0, 0, 10)), ((0, 0, 10), (5, 5, 5))), strict=True
    ):
        dets = []
        for i in range(4):  # counts differ by threshold: (lo at 0.0 and 0.5, hi at 1.0)
            d = _det(i, 0, 0, 0)
            for p in ("raw", "filtered"):
                for j, c in enumerate(("tp", "fp", "fn")):
                    d[f"{p}_{c}"] = [lo_counts[j], lo_counts[j], hi_counts[j]]
            dets.append(d)
        measured[r.ref] = Measured(_measured([(1, 1, 1)], [True]).metrics, dets, [])
    res = trip_results("t", measured, runs, cfg, pcfg)
    f = res.curve[0]["f1_filtered"]
    # seed 0 at 0.0 (9, 1, 1) per frame, seed 1 at 1.0 (5, 5, 5)
    assert f["pooled"] == pytest.approx(float(f1_of_counts(np.array([56, 24, 24]))))
    assert f["per_seed"] == pytest.approx([18 / 20, 0.5])
    assert res.curve[0]["cut_success"] is None  # no truth: nothing said


def test_choices_come_from_the_development_figures():
    cfg = StudyConfig(sizes=(2, 3), seeds=(0, 1), kinds=("miniinception", "pfh-svm"))
    pcfg = study.study_pipeline(PipelineConfig())
    runs, measured = _synthetic(cfg)
    dev = trip_results("dev", measured, runs, cfg, pcfg)
    chosen = choose(dev, runs, cfg)
    # every size is as good for PFH-SVM (within the tolerance): the smallest; its best seed
    assert chosen["pfh-svm"].train_frames == 2
    assert chosen["miniinception"].seed == 1  # seed 1 finds one more point per frame
    assert chosen["miniinception"].dev_value == max(
        dev.models[r.ref]["f1_filtered"]
        for r in runs
        if (r.kind, r.train_frames) == ("miniinception", chosen["miniinception"].train_frames)
    )
    # a size that is better on the development trip by more than the tolerance wins
    better = dict(measured)
    for r in runs:
        if (r.kind, r.train_frames) == ("miniinception", 3):
            better[r.ref] = _measured([(40, 0, 0)] * 6, [True] * 6)
    again = choose(trip_results("dev", better, runs, cfg, pcfg), runs, cfg)
    assert again["miniinception"].train_frames == 3
    loose = choose(
        trip_results("dev", better, runs, cfg, pcfg),
        runs,
        StudyConfig(
            sizes=(2, 3), seeds=(0, 1), kinds=("miniinception", "pfh-svm"), size_tolerance=1.0
        ),
    )
    assert loose["miniinception"].train_frames == 2


# ------------------------------------------------------------------------------ end to end

FAST = [
    "miniinception.working_size=32",
    "miniinception.batch_size=4",
    "svm.c_grid=[1.0, 10.0]",
    "svm.gamma_grid=[0.03, 0.1]",
    "svm.cv_sample_per_class=100",
    "svm.sample_per_class=300",
    "evaluation.bootstrap_samples=200",
    "miniinception.threads=1",  # the cores are shared: one thread each runs faster
    "svm.threads=1",
]
TINY = ["--sizes", "2", "3", "--seeds", "0", "--models", "miniinception", "pfh-svm"]
TINY += ["--epochs", "1", "--cultivar", "ducati", "--train-frames-per-recording", "2"]
TINY += ["--dev-frames", "2", "--test-frames", "2", "--trip-frames-per-recording", "2"]


def _argv(root: Path) -> list[str]:
    return [a for s in FAST for a in ("--set", s)] + ["study", "--storage", str(root), *TINY]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One tiny study through the command line, with the protocol's steps recorded: each
    training (and whether the test trip existed then) and each evaluation (of which trip)."""
    root = tmp_path_factory.mktemp("study")
    calls = []
    train, evaluate = T.train, evaluation.evaluate

    def spy_train(kind, storage, cfg, request, progress=None):
        calls.append(
            ("train", kind, request.train_frames, study.stored_recordings(storage, "study-test"))
        )
        return train(kind, storage, cfg, request, progress)

    def spy_evaluate(storage, cfg, trip=None, model=None):
        calls.append(("evaluate", trip, model))
        return evaluate(storage, cfg, trip=trip, model=model)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(T, "train", spy_train)
        mp.setattr(evaluation, "evaluate", spy_evaluate)
        assert main(_argv(root)) == 0
        first = list(calls)
        summary = json.loads((root / "reports" / "study" / "study.json").read_text())
        calls.clear()
        assert main(_argv(root)) == 0  # the rerun
        rerun = list(calls)
    return root, first, rerun, summary


def test_the_report_files_and_their_keys(tiny):
    root, _, _, s = tiny
    folder = root / "reports" / "study"
    for name in ("study.html", "study.json", "study.csv", "run.json"):
        assert (folder / name).is_file()
    assert set(s) >= {"study", "protocol", "trips", "models", "dev", "test", "choices"}
    assert set(s) >= {"headline", "findings", "published", "config"}
    assert s["study"]["sizes"] == [2, 3] and s["study"]["kinds"] == ["miniinception", "pfh-svm"]
    assert len(s["models"]) == 4  # 2 kinds x 2 sizes x 1 seed
    for role in ("dev", "test"):
        curve = s[role]["learning_curve"]
        assert [(r["kind"], r["train_frames"]) for r in curve] == [
            ("miniinception", 2),
            ("miniinception", 3),
            ("pfh-svm", 2),
            ("pfh-svm", 3),
        ]
        for r in curve:
            for name in ("f1_raw", "f1_filtered", "cut_success"):
                f = r[name]
                assert set(f) >= {"pooled", "ci95", "mean", "min", "max", "per_seed"}
                assert f["ci95"][0] <= f["pooled"] <= f["ci95"][1]
            assert set(r["oracle_f1_filtered"]) >= {"mean", "min", "max"}
        assert [c["train_frames"] for c in s[role]["comparisons"]] == [2, 3]
        assert "verdict" in s[role]["comparisons"][0]["f1_filtered"]
    # the training trip's recordings split by recording; the other two held out whole
    assert s["trips"]["train"]["recordings_by_split"] == {"train": 2, "validation": 1}
    assert s["trips"]["dev"]["recordings_by_split"] == {"test": 1}
    assert s["trips"]["test"]["recordings_by_split"] == {"test": 1}
    rows = (folder / "study.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * len(s["models"]) and rows[0].startswith("trip_role,trip,kind")
    html = (folder / "study.html").read_text()
    assert html.count("data:image/png;base64,") == 2  # test and development curves
    assert "optimistic" in html and "0.564" in html  # the bound labelled; the published figures
    assert "<script" not in html  # self-contained, nothing to run


def test_the_test_trip_is_touched_once_after_every_choice(tiny):
    _, calls, _, s = tiny
    trains = [i for i, c in enumerate(calls) if c[0] == "train"]
    dev = [i for i, c in enumerate(calls) if c[:2] == ("evaluate", "study-dev")]
    test = [i for i, c in enumerate(calls) if c[:2] == ("evaluate", "study-test")]
    assert len(trains) == 4 and len(dev) == 4 and len(test) == 4
    assert max(trains) < min(dev) and max(dev) < min(test)  # train, develop, then test
    assert all(not c[3] for c in calls if c[0] == "train")  # no test trip while training
    # each model once (one seed: a name per model)
    assert sorted(calls[i][2] for i in test) == sorted(m["name"] for m in s["models"])
    assert s["protocol"]["test_trip_evaluations"] == 1
    assert s["protocol"]["choices_from"] == "study-dev"


def test_figures_agree_with_the_evaluation_step(tiny):
    """The study's per-model figures (from `estimates`) are the metrics the evaluate step
    wrote (at the same operating thresholds, over every frame); the bound is never below."""
    root, _, _, s = tiny
    rows = Storage(root).read("metrics").to_pylist()
    for m in s["models"]:
        for role, trip in (("dev", "study-dev"), ("test", "study-test")):
            (row,) = [
                r
                for r in rows
                if (r["trip"], r["model"], r["cultivar"]) == (trip, m["name"], "all")
            ]
            f = m[role]
            assert f["f1_raw"] == pytest.approx(row["raw_f1_at_operating"])
            assert f["f1_filtered"] == pytest.approx(row["filtered_f1_at_operating"])
            assert f["cut_success"] == pytest.approx(row["pose_cut_success_rate"])
            assert f["oracle_f1_filtered"] >= f["f1_filtered"] - 1e-12
    # the cache keeps the pose-error rows whole and the detections but for their bulky arrays,
    # so whatever `estimates` reads of them (a missed target's peduncle pixels, ...) is there
    storage = Storage(root)
    m = s["models"][0]
    run = ModelRun(m["kind"], m["train_frames"], m["seed"], m["name"], m["version"], {}, True, 0)
    cached = json.loads(
        zlib.decompress(storage.read_bytes(study.cache_path(storage, "study-test", run)))
    )
    measured = cached["measured"]
    errors = set(storage.dataset("pose_errors").schema.names)
    assert measured["errors"] and all(set(e) == errors for e in measured["errors"])
    detections = set(storage.dataset("detections").schema.names) - study.BULKY_DETECTION_COLUMNS
    assert measured["detections"] and all(set(d) == detections for d in measured["detections"])


def test_choices_are_the_development_trips_best(tiny):
    _, _, _, s = tiny
    for kind, c in s["choices"].items():
        mine = [m for m in s["models"] if m["kind"] == kind]
        means = {str(m["train_frames"]): m["dev"]["f1_filtered"] for m in mine}
        assert c["dev_size_means"] == pytest.approx(means)  # one seed: its own figure
        best = max(means.values())
        tol = s["study"]["size_tolerance"]
        assert c["train_frames"] == min(int(n) for n, v in means.items() if v >= best - tol)
        chosen = [m for m in mine if m["chosen"]]
        assert [m["ref"] for m in chosen] == [c["ref"]]
        assert (
            s["headline"]["models"][kind]["test"]["f1_filtered"] == chosen[0]["test"]["f1_filtered"]
        )


def test_a_rerun_reuses_trips_models_and_measurements(tiny):
    root, _, rerun, first = tiny
    assert rerun == []  # nothing trained, nothing detected or evaluated again
    again = json.loads((root / "reports" / "study" / "study.json").read_text())
    assert again == first  # the same figures (deterministic given the seeds)
    run = json.loads((root / "reports" / "study" / "run.json").read_text())
    assert (run["models_trained"], run["models_reused"]) == (0, 4)


def test_other_training_data_in_the_storage_is_refused(tiny):
    root = tiny[0]
    with pytest.raises(StudyError, match="study-train"):
        study.check_training_pool(Storage(root), StudyConfig(train_trip="another-trip"))


def test_a_storage_with_field_data_is_refused_before_anything_is_written(tiny, sim_trip, tmp_path):
    """Sweep 5, K6: the study refused a storage with field data only after it had simulated,
    ingested and built its training trip there (the next ordinary `train` trained on it)."""
    from peduncle.ingest.recordings import IngestOptions, ingest_paths

    storage = Storage(str(tmp_path / "field"))
    ingest_paths([sim_trip / "recordings"], storage, IngestOptions())
    before = sorted(p.name for p in (tmp_path / "field").rglob("*.parquet"))
    plans = study.trip_plans(StudyConfig(), PipelineConfig().split)
    with pytest.raises(StudyError, match="nothing was written"):
        study.check_storage_is_the_studys(storage, plans)
    assert sorted(p.name for p in (tmp_path / "field").rglob("*.parquet")) == before
    study.check_storage_is_the_studys(Storage(str(tiny[0])), plans)  # its own trips only


def test_bad_study_options_are_usage_errors(tmp_path, capsys):
    assert main(["study", "--storage", str(tmp_path), "--sizes", "0"]) == 2
    assert "study.sizes" in capsys.readouterr().err
