"""What a storage root holds: its models, its trips and each step's state, SQL over it."""

from pathlib import Path

import pyarrow.parquet as pq
import pytest

from peduncle import artefacts
from peduncle import catalog as C
from peduncle.config import PipelineConfig
from peduncle.storage import Storage
from tests.catalog_store import CFG, SETTINGS, TRIP, stored


@pytest.fixture(scope="module")
def store(sim_trip, tmp_path_factory):
    return stored(sim_trip, tmp_path_factory.getbasetemp() / "catalog-store")


def test_models_versions_training_and_validation(store):
    storage, first = store
    found = {m.name: m for m in C.models(storage)}
    assert set(found) == {"pepper-hsv", *first}
    svm = found["pfh-svm-all"]
    assert svm.kind == "pfh-svm" and len(svm.versions) == 2
    assert [v.latest for v in svm.versions].count(True) == 1
    assert svm.latest != first["pfh-svm-all"]  # retrained with another seed
    assert {v.version for v in svm.versions} == {svm.latest, first["pfh-svm-all"]}
    latest = next(v for v in svm.versions if v.latest)
    assert latest.version == svm.latest and latest.trained_on["seed"] == 1
    on = next(v for v in found["pfh-svm-all-2f"].versions).trained_on
    assert on["cultivar"] == "all" and on["trips"] == [TRIP]
    assert on["frames"] == {"requested": 2, "used": 2, "available": 3}
    assert on["splits"]["train"]["recordings"] == 1 and on["splits"]["train"]["frames"] == 2
    colour = found["colour-only-all"].versions[0]
    assert (
        colour.created and colour.created.startswith("20") and colour.path.endswith(colour.version)
    )
    assert all(isinstance(v, int | float | None) for v in colour.validation.values())
    pepper = found["pepper-hsv"].versions[0]
    assert pepper.kind == "pepper" and "threshold" in pepper.validation
    assert pepper.trained_on["recordings"] == 1 and pepper.trained_on["frames"] == {"used": 3}
    # sweep 13, U5: it was the manifest's mtime (a copied root showed the copy's time)
    assert pepper.created == artefacts.read_manifest(storage, pepper.path)["trained_at"]


def test_one_model_and_an_unknown_one(store, tmp_path):
    storage, _ = store
    assert [m.name for m in C.models(storage, "colour-only-all")] == ["colour-only-all"]
    with pytest.raises(C.CatalogError, match="no model 'nope'.*colour-only-all"):
        C.models(storage, "nope")
    assert C.models(Storage(tmp_path / "empty")) == []


@pytest.mark.parametrize("quick", [False, True])
def test_trip_and_its_steps(store, quick):
    storage, first = store
    (t,) = C.trips(storage, CFG, quick=quick)
    assert (t.trip, t.cultivars, t.sites, t.recordings) == (TRIP, ["ducati"], ["cleveland"], 1)
    assert t.frames == {"total": 3, "labelled": 3, "unlabelled": 0}
    assert t.splits == {"train": 1}
    assert t.build["state"] == C.DONE and t.build["features"] is True
    assert set(t.models) == set(first)
    done = t.models["colour-only-all"]
    assert [done[s]["state"] for s in ("detections", "metrics", "report")] == [C.DONE] * 3
    assert done["detections"]["made_with"] == "latest"
    older = t.models["pfh-svm-all"]
    assert older["detections"]["made_with"] == "older"
    assert older["detections"]["versions"] == [first["pfh-svm-all"]]
    assert [older[s]["state"] for s in ("detections", "metrics", "report")] == [C.STALE] * 3
    assert older["report"]["versions"] == [first["pfh-svm-all"]]
    missing = t.models["pfh-svm-all-2f"]
    assert [missing[s]["state"] for s in ("detections", "metrics", "report")] == [C.MISSING] * 3
    assert C.trips(storage, CFG, TRIP, quick=quick)[0] == t


def test_another_config_makes_steps_stale(store):
    storage, _ = store
    roi = PipelineConfig.load(None, [*SETTINGS, "roi.scale=1.5"])  # the build hash changes
    (t,) = C.trips(storage, roi)
    assert t.build["state"] == C.STALE and t.build["stale"] == 1
    assert t.models["colour-only-all"]["detections"]["state"] == C.STALE  # RoIs to rebuild
    # another filter: detect would redo it (exact), which model versions alone do not show
    other = PipelineConfig.load(None, [*SETTINGS, "filter.min_cluster_points=7"])
    (exact,) = C.trips(storage, other)
    assert exact.build["state"] == C.DONE
    assert exact.models["colour-only-all"]["detections"]["state"] == C.STALE
    assert exact.models["colour-only-all"]["metrics"]["state"] == C.STALE  # follows its input
    (quick,) = C.trips(storage, other, quick=True)
    assert quick.models["colour-only-all"]["detections"]["state"] == C.DONE


def test_a_trip_without_the_evaluated_split_has_no_metrics_to_miss(store):
    storage, _ = store
    test_split = PipelineConfig.load(None, [*SETTINGS, "evaluation.split=test"])
    (t,) = C.trips(storage, test_split, quick=True)  # its one recording is training data
    steps = t.models["pfh-svm-all-2f"]
    assert (steps["metrics"]["state"], steps["report"]["state"]) == (C.NOT_APPLICABLE,) * 2
    assert "training data" in steps["metrics"]["detail"]


def test_unknown_trip_and_empty_storage(store, tmp_path):
    storage, _ = store
    with pytest.raises(C.CatalogError, match=f"no trip '2026-01-01'.*trips: {TRIP}"):
        C.trips(storage, CFG, "2026-01-01")
    assert C.trips(Storage(tmp_path / "empty"), CFG) == []


def test_sql_over_the_datasets(store):
    storage, _ = store
    r = C.sql(
        storage,
        f"SELECT typeof(trip), trip, count(*) FROM frames WHERE trip = '{TRIP}' GROUP BY ALL",
    )
    assert r.columns[1] == "trip" and r.rows == [("VARCHAR", TRIP, 3)]
    views = C.dataset_views(storage)
    assert {"frames", "rois", "points", "detections", "metrics", "splits"} <= set(views)
    r = C.sql(
        storage, "SELECT model, count(DISTINCT model_version) FROM detections GROUP BY 1 ORDER BY 1"
    )
    assert r.rows == [("colour-only-all", 1), ("pfh-svm-all", 1)]
    assert C.sql(storage, "SELECT * FROM splits").columns[:2] == ["cultivar", "trip"]
    with pytest.raises(C.CatalogError, match="views: frames"):
        C.sql(storage, "SELECT * FROM nope")
    with pytest.raises(C.CatalogError):  # read only: nothing written, nothing else read
        C.sql(storage, f"COPY (SELECT 1) TO '{storage.root}/x.csv'")
    with pytest.raises(C.CatalogError):
        C.sql(storage, "SELECT * FROM read_csv('/etc/hostname')")


def test_sql_refuses_url_roots_and_says_when_empty(tmp_path):
    with pytest.raises(C.CatalogError, match="local storage root only"):
        C.sql(Storage("memory://catalog-test"), "SELECT 1")
    with pytest.raises(C.NothingStored):
        C.sql(Storage(tmp_path), "SELECT 1")


def test_sql_reads_parts_written_before_partition_columns_were_stored(tmp_path):
    storage = Storage(tmp_path)
    storage.replace(
        "splits",
        "ab" * 16,
        [{"recording": "r", "split": "test", "seed": 0}],
        cultivar="ducati",
        trip=TRIP,
    )
    (new,) = (tmp_path / "datasets" / "splits").rglob("*.parquet")
    old = tmp_path / "datasets" / "splits" / "cultivar=ducati" / f"trip={TRIP}" / new.name
    old.parent.mkdir()
    pq.write_table(pq.read_table(new, partitioning=None).drop_columns(["cultivar", "trip"]), old)
    new.unlink()
    r = C.sql(storage, "SELECT typeof(trip), trip, cultivar FROM splits")
    assert r.rows == [("VARCHAR", TRIP, "ducati")]


def test_a_report_whose_figures_changed_since_is_stale(store, sim_trip, tmp_path):
    """Sweep 5, K1's follow-up: metrics scored again with the same model versions (new truth)
    left the report of the old figures, and `trips` called it done."""
    import shutil

    from peduncle.evaluation import evaluate, ingest_ground_truth

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    evaluate(copy, CFG)  # the same figures again: still done
    (t,) = C.trips(copy, CFG, quick=True)
    assert t.models["colour-only-all"]["report"]["state"] == C.DONE
    ingest_ground_truth(copy, sim_trip / "ground_truth", CFG)  # cut success can be scored now
    evaluate(copy, CFG)
    (t,) = C.trips(copy, CFG, quick=True)
    report = t.models["colour-only-all"]["report"]
    assert report["state"] == C.STALE and "changed since the report" in report["detail"]


def test_a_training_split_report_is_marked_and_leaves_the_test_trends(store, tmp_path):
    """Sweep 22, D2: a report of the training split (the models' own training recordings)
    was listed in the index as held out, and its trend pages replaced the test split's."""
    import json
    import shutil

    from peduncle.report import write_reports

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    reports = Path(copy.root) / "reports"
    test_trend = reports / "_trends" / "ducati.html"  # as a test split's report left it
    test_trend.parent.mkdir()
    test_trend.write_text("the test split's trend")
    paths = write_reports(copy, CFG, TRIP)
    assert test_trend.read_text() == "the test split's trend"
    assert sorted(Path(p).relative_to(reports).as_posix() for p in paths.trends) == [
        "_trends-train/all.html",
        "_trends-train/ducati.html",
    ]
    summary = json.loads((reports / TRIP / "summary.json").read_text())
    assert "colour-only-all" in summary["not_held_out_models"]
    assert any("1 of the 1 recording(s) of the train split" in w for w in summary["not_held_out"])
    index = (reports / "index.html").read_text()
    assert "(not held out: see its report)" in index
    assert 'href="_trends-train/ducati.html">ducati (train split)' in index
    assert 'href="_trends/ducati.html">ducati<' in index
    trip_page = (reports / TRIP / "ducati.html").read_text()
    assert 'href="../_trends-train/ducati.html"' in trip_page
    assert f"{TRIP} (train split)" in index  # sweep 23, E4: the row read as held out
    # a report of another split replaces the trip's (one folder per trip): said (E4)
    from peduncle.evaluation import evaluate

    every = PipelineConfig.load(None, [*SETTINGS[1:], "evaluation.split=all"])
    evaluate(copy, every)
    reports_of = write_reports(copy, every, TRIP)
    assert reports_of.warnings[-1].startswith(
        f"this report of the all split replaces trip {TRIP}'s report of the train split"
    )


def test_recordings_ingested_since_and_not_built_are_said_as_such(store, tmp_path):
    """Sweep 24, F2: the report said "0 of 6 recording(s) changed since their RoIs were built;
    2 not built"; evaluate and train (the catalog's stale-build note) said nothing (F1)."""
    import shutil

    from peduncle.ingest.images import ingest_images
    from peduncle.report import stale_figures
    from tests.colour_images import write_labelled_images

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    more = write_labelled_images(tmp_path / "more", 2, prefix="new")
    ingest_images(more, more / "labels.csv", copy, cultivar="ducati", trip=TRIP)
    (why,) = stale_figures(copy, CFG, TRIP, {"colour-only-all"})
    assert why.startswith(f"These figures are stale: trip {TRIP}'s build is stale (2 not built);")
    note = C.stale_build_notes(copy, CFG, TRIP)[TRIP]
    assert "(2 recording(s) ingested since and not built yet)" in note


def test_a_deleted_model_is_said_so_not_called_an_older_version(store, tmp_path):
    """Sweep 6, L6: after a model's folder was removed, `trips` printed "stale (older version)"
    and the report headlined its figures without a word."""
    import shutil

    from peduncle.report import write_reports

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    shutil.rmtree(copy.models_path("colour-only-all"))
    (t,) = C.trips(copy, CFG, quick=True)
    detections = t.models["colour-only-all"]["detections"]
    assert detections["made_with"] == "deleted" and detections["state"] == C.STALE
    paths = write_reports(copy, CFG, TRIP)
    page = " ".join(
        copy.read_bytes(next(p for p in paths.html if p.endswith("all.html"))).decode().split()
    )
    assert "is no longer stored (deleted since it was evaluated)" in page
    # and the report says its figures are stale, as `trips` does (sweep 11)
    assert any(w.startswith("colour-only-all's figures are stale") for w in paths.warnings)


def test_figures_scored_with_other_evaluation_settings_are_not_reported_as_these(store, tmp_path):
    """Sweep 6, L1: a report under an 80 mm blade said "a cut succeeds when a 80 mm blade ..."
    above figures scored with 20 mm, and `trips` called metrics and report done."""
    import shutil

    from peduncle.evaluation import evaluate
    from peduncle.report import ReportError, write_reports

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    evaluate(copy, CFG)
    write_reports(copy, CFG, TRIP)
    (t,) = C.trips(copy, CFG, quick=True)
    assert t.models["colour-only-all"]["metrics"]["state"] == C.DONE
    wide = PipelineConfig.load(None, [*SETTINGS, "evaluation.blade_width_m=0.08"])
    (t,) = C.trips(copy, wide, quick=True)
    steps = t.models["colour-only-all"]
    assert steps["metrics"]["state"] == steps["report"]["state"] == C.STALE
    assert "other evaluation settings" in steps["metrics"]["detail"]
    with pytest.raises(ReportError, match="scored with other evaluation settings"):
        write_reports(copy, wide, TRIP)
    examples = PipelineConfig.load(None, [*SETTINGS, "evaluation.examples=1"])
    write_reports(copy, examples, TRIP)  # the report's own settings change no figure


def test_trends_leave_out_figures_of_other_evaluation_settings(store, tmp_path):
    """Sweep 7, N3: the trend pages set trips scored with two cut tests side by side."""
    import shutil

    from peduncle.evaluation import evaluate, evaluation_hash
    from peduncle.report import trends

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    wide = PipelineConfig.load(None, [*SETTINGS, "evaluation.blade_width_m=0.08"])
    evaluate(copy, wide)
    assert trends.trend_rows(copy, "train", {}, evaluation_hash(wide))
    assert trends.trend_rows(copy, "train", {}, evaluation_hash(CFG)) == {}


def test_a_model_without_latest_is_not_called_deleted(store, tmp_path):
    """Sweep 11: LATEST removed by hand, the version that made the detections still stored:
    `trips` said "the model is no longer stored"."""
    import shutil

    from peduncle.artefacts import LATEST

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    Path(copy.models_path("colour-only-all", LATEST)).unlink()
    (t,) = C.trips(copy, CFG, quick=True)
    detections = t.models["colour-only-all"]["detections"]
    assert detections["made_with"] == "no latest" and detections["state"] == C.STALE
    assert "no latest version" in detections["detail"] and "still stored" in detections["detail"]


def test_a_truncated_model_file_is_said_by_models_and_load(store, tmp_path):
    """Sweep 11: a version whose model file was truncated was listed as LATEST without a word."""
    import shutil

    from peduncle import artefacts, detectors
    from peduncle.detectors.common import ModelLoadError

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    path = artefacts.resolve(copy, "colour-only-all")
    listed = artefacts.read_manifest(copy, path)[artefacts.FILES]
    assert listed and all(len(d) == 64 for d in listed.values())
    victim = Path(path) / sorted(listed)[0]
    victim.write_bytes(victim.read_bytes()[:10])
    (info,) = C.models(copy, "colour-only-all")
    assert any(f"{sorted(listed)[0]}: its bytes differ" in p for p in info.problems), info.problems
    with pytest.raises(ModelLoadError, match=f"{sorted(listed)[0]}: its bytes differ"):
        detectors.load(copy, "colour-only-all")
    victim.unlink()
    (info,) = C.models(copy, "colour-only-all")
    assert any(f"{sorted(listed)[0]}: missing" in p for p in info.problems)


def test_a_renamed_recording_counts_once_in_its_trips_splits(sim_trip, tmp_path):
    """Sweep 14, V2: the old name's splits row stays beside the new one's: "split test 3" for
    two recordings."""
    import shutil

    from peduncle import build as B
    from peduncle.ingest.recordings import IngestOptions, ingest_paths

    storage = Storage(tmp_path / "st")
    opts = IngestOptions(annotations=str(sim_trip / "annotations"))
    ingest_paths([sim_trip / "recordings"], storage, opts)
    B.build(storage, fruit_labels=sim_trip / "ground_truth")
    [rec] = (sim_trip / "recordings").glob("*.mcap")
    (tmp_path / "copy").mkdir()
    shutil.copy(rec, tmp_path / "copy" / "renamed.mcap")
    [s] = ingest_paths([tmp_path / "copy" / "renamed.mcap"], storage, IngestOptions())
    assert any("renamed from" in n for n in s.notes)
    B.build(storage)
    assert len(storage.read("splits").to_pylist()) == 2  # the old name's row stays (its split)
    (t,) = C.trips(storage, CFG)
    assert t.recordings == 1 and sum(t.splits.values()) == 1  # before: 2
    for key in storage.keys("splits"):  # sweep 16, M3: a lost splits part, until build
        storage.delete_key("splits", key)
    (t,) = C.trips(storage, CFG)
    assert t.splits == {"train": 1}  # before: {} ("no split") until the next build


@pytest.mark.parametrize("quick", [False, True])
def test_a_cultivar_model_is_judged_on_its_cultivars_recordings_only(tmp_path_factory, quick):
    """Sweep 15, W3: `reprocess-cultivar --retrain` detects with ``<kind>-ducati`` on the ducati
    recordings only; `trips` (and the report's stale warning) counted the mercuno ones as "to
    (re)detect" with it, and its figures stale for good. A model of every cultivar detected on
    one cultivar still has the others to detect. `detect` of a cultivar model without
    --cultivar scores its cultivar's recordings (it scored every cultivar's: its figures on the
    others' pages, sweep 21)."""
    from peduncle import build as B
    from peduncle import detect as D
    from peduncle import train as T
    from peduncle.evaluation import evaluate
    from peduncle.ingest.recordings import IngestOptions, ingest_paths
    from peduncle.sim.trip import TripSpec, write_trip
    from peduncle.training_data import TrainRequest

    folder = tmp_path_factory.getbasetemp() / "two-cultivars"
    storage = Storage(folder / "st")
    if not (folder / "st").exists():  # built once for both parametrizations
        spec = TripSpec(("ducati", "mercuno"), recordings=1, frames_per_recording=2, seed=1)
        write_trip(folder, spec)
        opts = IngestOptions(annotations=str(folder / "annotations"))
        ingest_paths([folder / "recordings"], storage, opts)
        B.build(storage, CFG, fruit_labels=folder / "ground_truth", forced_split="train")
        for cultivar in ("ducati", "all"):
            r = T.train("colour-only", storage, CFG, TrainRequest(cultivar=cultivar))
            D.detect(storage, r.name, CFG, cultivar=None if cultivar == "ducati" else "ducati")
        evaluate(storage, CFG)
    (t,) = C.trips(storage, CFG, quick=quick)
    assert t.cultivars == ["ducati", "mercuno"] and t.recordings == 2
    assert t.build["state"] == C.DONE
    own = t.models["colour-only-ducati"]
    assert [own[s]["state"] for s in ("detections", "metrics")] == [C.DONE] * 2
    assert "detail" not in own["detections"] and own["detections"]["recordings"] == 1
    dets = storage.read("detections", columns=["cultivar", "model"]).to_pylist()
    assert {d["cultivar"] for d in dets if d["model"] == "colour-only-ducati"} == {"ducati"}
    heard = []  # sweep 23, E6: the ducati model's "no detections" of mercuno was a false lead
    evaluate(storage, CFG, on_warning=heard.append)
    unscored = [h for h in heard if "cultivar mercuno has" in h and "but no detections" in h]
    assert [h.split(":")[0] for h in unscored] == ["trip 2026-03-02, model colour-only-all"], heard
    with pytest.raises(D.DetectError, match="no ducati recording to detect .* \\(trip t9\\)"):
        D.detect(storage, "colour-only-ducati", CFG, cultivar="ducati", trip="t9")
    every = t.models["colour-only-all"]  # the mercuno recording is still to detect with it
    assert [every[s]["state"] for s in ("detections", "metrics")] == [C.STALE] * 2
    assert every["detections"]["detail"] == "1 of 2 recordings to (re)detect"
    from peduncle.report import stale_figures  # the report's warning reads `trips`

    (why,) = stale_figures(storage, CFG, t.trip, {"colour-only-ducati", "colour-only-all"})
    assert why.startswith("colour-only-all's figures are stale (1 of 2 recordings")
    assert "run detect and evaluate (`--model colour-only-all" in why


def test_a_cultivar_model_of_a_trip_without_that_cultivar_is_not_applicable(store, tmp_path):
    """A model of mercuno on a ducati-only trip: detect passes over the trip, yet `trips`
    called its steps missing for good."""
    import shutil

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    models = Path(copy.models_path())
    shutil.copytree(models / "colour-only-all", models / "colour-only-mercuno")
    (t,) = C.trips(copy, CFG, quick=True)
    steps = t.models["colour-only-mercuno"]
    assert [steps[s]["state"] for s in ("detections", "metrics", "report")] == [
        C.NOT_APPLICABLE
    ] * 3
    assert (
        steps["detections"]["detail"]
        == "no mercuno recording: colour-only-mercuno scores mercuno's"
    )
    assert t.models["colour-only-all"]["detections"]["state"] == C.DONE


def test_metrics_of_detections_made_again_since_are_stale(store, tmp_path):
    """Sweep 16, X1: detect again with the same model version (another filter, or RoIs rebuilt
    from corrected labels): `trips` called metrics and report done (versions alone), and the
    report showed the old figures without a word."""
    import shutil

    from peduncle import detect as D
    from peduncle.report import write_reports

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    other = PipelineConfig.load(None, [*SETTINGS, "filter.min_cluster_points=7"])
    D.detect(copy, "colour-only-all", other)
    (t,) = C.trips(copy, other)
    steps = t.models["colour-only-all"]
    assert steps["detections"]["state"] == C.DONE
    assert steps["metrics"]["state"] == steps["report"]["state"] == C.STALE
    assert "detected again since" in steps["metrics"]["detail"]
    paths = write_reports(copy, other, TRIP)
    assert any(
        w.startswith("colour-only-all's figures are stale (scored from other detections")
        and ": run evaluate (`--model colour-only-all" in w  # detections are current
        for w in paths.warnings
    ), paths.warnings


def test_metrics_whose_pose_errors_or_truth_are_gone_are_stale(store, sim_trip, tmp_path):
    """Sweep 16, X2: a lost pose_errors part, or the trip's ground truth deleted: `trips` said
    done and the report kept the metrics' cut success without a word (the summary's blank)."""
    import shutil

    from peduncle.evaluation import evaluate, ingest_ground_truth
    from peduncle.report import write_reports

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    ingest_ground_truth(copy, sim_trip / "ground_truth", CFG)
    evaluate(copy, CFG)
    write_reports(copy, CFG, TRIP)
    (t,) = C.trips(copy, CFG, quick=True)
    assert t.models["colour-only-all"]["metrics"]["state"] == C.DONE
    datasets = Path(copy.root) / "datasets"
    errors = list((datasets / "pose_errors").glob("*/model=colour-only-all/*.parquet"))
    assert errors
    for f in errors:
        f.unlink()
    (t,) = C.trips(copy, CFG, quick=True)
    metrics = t.models["colour-only-all"]["metrics"]
    assert metrics["state"] == C.STALE and "pose error rows are stored" in metrics["detail"]
    paths = write_reports(copy, CFG, TRIP)
    assert any(w.startswith("colour-only-all's figures are stale") for w in paths.warnings)
    evaluate(copy, CFG)  # the pose errors back; now the truth goes
    for f in (datasets / "ground_truth").rglob("*.parquet"):
        f.unlink()
    (t,) = C.trips(copy, CFG, quick=True)
    metrics = t.models["colour-only-all"]["metrics"]
    assert metrics["state"] == C.STALE and "ground truth of" in metrics["detail"]


def test_a_recording_whose_points_part_is_lost_is_not_built(store, tmp_path):
    """Sweep 16, M2: the points part of a recording with depth deleted: `trips` said the build
    was done (build rebuilds it; the next detect failed)."""
    import shutil

    copy = Storage(shutil.copytree(store[0].root, tmp_path / "copy"))
    points = list((Path(copy.root) / "datasets" / "points").rglob("*.parquet"))
    assert points
    for f in points:
        f.unlink()
    (t,) = C.trips(copy, CFG, quick=True)
    assert t.build["state"] == C.MISSING and t.build["missing"] == 1
