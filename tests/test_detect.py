"""Detection end to end on a tiny trip: every detector through the same filter, rows deterministic."""

from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from peduncle import build as B
from peduncle import detect as D
from peduncle import detectors
from peduncle import train as T
from peduncle.codecs import decode_png, encode_png
from peduncle.config import PipelineConfig
from peduncle.datasets import DETECTIONS, FRAMES
from peduncle.export import export_ply, export_trip, mcap_path, ply_folder
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.method import STEPS
from peduncle.metrics import counts
from peduncle.sim.trip import OPTICAL_FRAME, WORLD_FRAME
from peduncle.storage import Storage

TINY = [
    "miniinception.epochs=1",
    "miniinception.working_size=64",
    "svm.c_grid=[10.0]",
    "svm.gamma_grid=[0.1]",
    "svm.cv_sample_per_class=100",
    "svm.sample_per_class=300",
]


@pytest.fixture(scope="module")
def trained(sim_trip, tmp_path_factory):
    storage = Storage(tmp_path_factory.mktemp("detect-storage"))
    ingest_paths(
        [sim_trip / "recordings"], storage, IngestOptions(annotations=str(sim_trip / "annotations"))
    )
    B.build(storage, fruit_labels=sim_trip / "ground_truth")
    cfg = PipelineConfig.load(None, TINY)
    refs = {kind: T.train(kind, storage, cfg).name for kind in detectors.kinds()}
    return storage, cfg, refs


@pytest.mark.parametrize("kind", ["miniinception", "pfh-svm", "colour-only"])
def test_detect_rows(trained, kind):
    storage, cfg, refs = trained
    s = D.detect(storage, refs[kind], cfg)
    assert s.parts_built == 1 and not s.errors and s.rois > 0
    rows = storage.read("detections").to_pylist()
    rows = [r for r in rows if r["model"] == refs[kind]]
    rois = storage.read("rois", columns=["stamp_ns", "pepper_index", "labels_crop"]).to_pylist()
    assert len(rows) == len(rois)
    labels = {(r["stamp_ns"], r["pepper_index"]): r["labels_crop"] for r in rois}
    thresholds = D.operating_thresholds(D.load_model(storage, refs[kind]), cfg)
    grid = D.threshold_grid(cfg, thresholds)
    depthless = 0
    for r in rows:
        assert r["model_kind"] == kind and r["grid"] == grid.tolist() and len(grid) >= 50
        # the figures at the operating thresholds are exact: both are points of the grid
        assert r["threshold"] == thresholds[0] and set(thresholds) <= set(r["grid"])
        assert len(r["point_scores"]) == len(r["point_stage"]) == r["n_points"]
        sc = np.asarray(r["point_scores"])
        assert np.all((sc >= 0) & (sc <= 1))
        surv = [r["survivors"][k] for k in STEPS]
        assert surv == sorted(surv, reverse=True)  # each step only removes points
        stage = np.asarray(r["point_stage"])
        assert [int((stage >= i + 1).sum()) for i in range(5)] == surv
        assert r["cluster_size"] == surv[-1]
        if r["cluster_size"] == 0:
            assert r["pose_position"] is None  # never an invented pose
        else:
            q = np.asarray(r["pose_quaternion"])
            assert np.isclose(np.linalg.norm(q), 1) and np.isclose(
                np.linalg.norm(r["pose_axis"]), 1
            )
        assert r["heuristic_position"] is not None  # every RoI here has a 3D box
        # raw counts fall as the threshold rises; recall ends at 0
        tp = np.asarray(r["raw_tp"])
        assert np.all(np.diff(tp) <= 0)
        # every labelled peduncle pixel of the RoI counts, with depth or without
        positives = int(
            (decode_png(labels[r["stamp_ns"], r["pepper_index"]], np.uint8, "t") == 1).sum()
        )
        for prefix in ("raw", "filtered"):
            found = np.asarray(r[f"{prefix}_tp"]) + np.asarray(r[f"{prefix}_fn"])
            assert np.all(found == positives), prefix
        depthless += r["depthless_positives"]
    assert depthless > 0  # the tiny trip has peduncle pixels without depth: the test can fail


def test_detections_carry_world_poses_in_the_recordings_frames(trained):
    storage, cfg, refs = trained
    D.detect(storage, refs["pfh-svm"], cfg)
    rows = storage.read("detections", filter=pc.field("model") == refs["pfh-svm"]).to_pylist()
    frames = {
        f["stamp_ns"]: f
        for f in storage.read(
            "frames",
            columns=[
                "stamp_ns",
                "frame_id",
                "world_frame",
                "world_from_camera_rotation",
                "world_from_camera_translation",
            ],
        ).to_pylist()
    }
    posed = 0
    for r in rows:
        f = frames[r["stamp_ns"]]
        # the frame ids the simulator wrote on /tf and in the image headers
        assert r["camera_frame_id"] == f["frame_id"] == OPTICAL_FRAME
        assert r["world_frame_id"] == f["world_frame"] == WORLD_FRAME
        if r["pose_position"] is None:
            assert r["world_pose_position"] is None and r["world_pose_quaternion"] is None
            continue
        posed += 1
        rot = Rotation.from_matrix(np.reshape(f["world_from_camera_rotation"], (3, 3)))
        t = np.asarray(f["world_from_camera_translation"])
        assert np.allclose(r["world_pose_position"], rot.apply(r["pose_position"]) + t)
        assert np.allclose(r["world_pose_axis"], rot.apply(r["pose_axis"]))
        q = (rot * Rotation.from_quat(r["pose_quaternion"])).as_quat()
        q = q if q[3] >= 0 else -q
        assert np.allclose(r["world_pose_quaternion"], q, atol=1e-9)
        # the axis was oriented up in the camera frame through the same transform: up in the world
        assert r["world_pose_axis"][2] > -0.2
    assert posed > 0


def test_no_transform_no_world_pose(trained, tmp_path):
    import shutil

    storage, cfg, refs = trained
    copy = Storage(tmp_path / "copy")
    shutil.copytree(storage.root, copy.root)
    # the frames part as if the recording had no /tf
    frames = copy.read("frames").to_pylist()
    for f in frames:
        f.update(world_frame=None, world_from_camera_rotation=None)
        f.update(world_from_camera_translation=None)
    (key,) = copy.keys("frames")
    copy.replace("frames", key, frames, cultivar=frames[0]["cultivar"], trip=frames[0]["trip"])
    part = copy.read(
        "rois", columns=["cultivar", "trip", "recording", "recording_sha256", "build_hash"]
    ).to_pylist()[0]
    plan = D.plan_detect(copy, refs["pfh-svm"], cfg)
    s = D.detect_part(copy, cfg, plan, part)
    assert not s.errors
    rows = copy.read("detections", filter=pc.field("model") == refs["pfh-svm"]).to_pylist()
    assert rows and any(r["pose_position"] is not None for r in rows)
    for r in rows:
        assert r["camera_frame_id"] == OPTICAL_FRAME and r["world_frame_id"] is None
        assert r["world_pose_position"] is None and r["world_pose_axis"] is None


def test_a_broken_stored_transform_is_an_error_naming_the_frame(trained, tmp_path):
    import shutil

    storage, cfg, refs = trained
    copy = Storage(tmp_path / "copy")
    shutil.copytree(storage.root, copy.root)
    frames = copy.read("frames").to_pylist()
    frames[1]["world_from_camera_rotation"] = [1.0, 0.0, 0.0]
    (key,) = copy.keys("frames")
    copy.replace("frames", key, frames, cultivar=frames[0]["cultivar"], trip=frames[0]["trip"])
    part = copy.read(
        "rois", columns=["cultivar", "trip", "recording", "recording_sha256", "build_hash"]
    ).to_pylist()[0]
    s = D.detect_part(copy, cfg, D.plan_detect(copy, refs["pfh-svm"], cfg), part)
    assert s.parts_built == 0
    assert any(
        f"{frames[1]['recording']} at stamp {frames[1]['stamp_ns']}" in e
        and "world_from_camera_rotation" in e
        for e in s.errors
    )


def test_depthless_positives_are_labelled_pixels_without_a_point():
    crop = np.array([[1, 1, 2], [1, 0, 2]], np.uint8)
    roi = {"labels_crop": encode_png(crop)}
    assert D.depthless_positives(roi, np.array([1, 2, 2], np.uint8)) == 2
    assert D.depthless_positives(roi, np.array([1, 1, 1], np.uint8)) == 0
    assert D.depthless_positives({"labels_crop": None}, np.array([1], np.uint8)) == 0


def test_frame_pixel_counts_count_each_labelled_pixel_of_the_frame_once():
    """Two overlapping colour-only RoIs and a peduncle outside both: summed over the RoIs, the
    counts equal the frame's own (the union scored by the highest score, the rest missed)."""
    rng = np.random.default_rng(0)
    labels = rng.choice(np.array([0, 1, 2], np.uint8), (12, 16), p=[0.2, 0.3, 0.5])
    labels[10:, 14:] = 1  # a peduncle outside every RoI
    boxes = [dict(x0=0, y0=0, x1=9, y1=8), dict(x0=5, y0=3, x1=14, y1=10)]
    scores = [rng.random((b["y1"] - b["y0"], b["x1"] - b["x0"])) for b in boxes]
    grid = np.linspace(0, 1, 11)
    per_roi = D.frame_pixel_counts(boxes, scores, labels, grid)
    best = np.full(labels.shape, -np.inf)
    for b, sc in zip(boxes, scores, strict=True):
        win = np.s_[b["y0"] : b["y1"], b["x0"] : b["x1"]]
        best[win] = np.maximum(best[win], sc)
    for k, t in enumerate(grid):
        want = counts(best >= t, labels)  # outside every RoI: -inf, never predicted
        got = [sum(c[k][i] for c in per_roi) for i in range(3)]
        assert got == [want.tp, want.fp, want.fn]
    outside = int((labels[10:, 14:] == 1).sum())
    assert outside > 0 and per_roi[1][0].fn < per_roi[0][0].fn  # the first RoI holds them
    # before: each crop counted alone, the overlap twice and the outside peduncle nowhere
    crops = [
        counts(sc >= 0.5, labels[b["y0"] : b["y1"], b["x0"] : b["x1"]])
        for b, sc in zip(boxes, scores, strict=True)
    ]
    assert sum(c.tp + c.fp + c.fn for c in crops) != sum(
        c[5].tp + c[5].fp + c[5].fn for c in per_roi
    )


def test_rerun_is_incremental_and_deterministic(trained):
    storage, cfg, refs = trained
    D.detect(storage, refs["pfh-svm"], cfg)
    before = storage.read("detections").sort_by(
        [("model", "ascending"), ("stamp_ns", "ascending"), ("pepper_index", "ascending")]
    )
    again = D.detect(storage, refs["pfh-svm"], cfg)
    assert again.parts_built == 0 and again.parts_up_to_date == 1
    # forced re-detection gives the same rows
    plan = D.plan_detect(storage, refs["pfh-svm"], cfg)
    assert plan.todo == []
    part = storage.read(
        "rois", columns=["cultivar", "trip", "recording", "recording_sha256", "build_hash"]
    ).to_pylist()[0]
    D.detect_part(storage, cfg, plan, part)
    after = storage.read("detections").sort_by(
        [("model", "ascending"), ("stamp_ns", "ascending"), ("pepper_index", "ascending")]
    )
    assert before.drop_columns(["score_seconds", "filter_seconds"]).equals(
        after.drop_columns(["score_seconds", "filter_seconds"])
    )


def test_changed_filter_config_re_detects(trained):
    storage, cfg, refs = trained
    D.detect(storage, refs["pfh-svm"], cfg)
    changed = PipelineConfig.load(None, [*TINY, "filter.min_cluster_points=50"])
    assert D.detect(storage, refs["pfh-svm"], changed).parts_built == 1
    D.detect(storage, refs["pfh-svm"], cfg)


def test_other_feature_settings_than_the_models_are_said(trained):
    """Sweep 12, T8: detect scored features of other settings than the model learnt, unsaid."""
    storage, cfg, refs = trained
    assert D.plan_detect(storage, refs["pfh-svm"], cfg).warnings == []
    other = PipelineConfig.load(None, [*TINY, "features.fpfh_radius_m=0.05"])
    said, stale = D.plan_detect(storage, refs["pfh-svm"], other).warnings
    assert "fpfh_radius_m 0.025 vs 0.05" in said and "retrain" in said
    assert "its build is stale" in stale  # its points were built with the model's settings
    # a model of pixels: no mismatch of features (the stale build alone)
    assert D.plan_detect(storage, refs["miniinception"], other).warnings == [stale]


def test_points_built_with_other_settings_than_detects_are_said(trained, tmp_path):
    """Sweep 15, W2: points built with other feature settings were scored by detect unsaid
    (and evaluate then blamed corrected labels)."""
    import shutil

    storage, cfg, refs = trained
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    B.build(copy, PipelineConfig.load(None, [*TINY, "features.fpfh_radius_m=0.05"]))
    [said] = D.plan_detect(copy, refs["pfh-svm"], cfg).warnings
    assert "its build is stale" in said and "features.*" in said and "run build first" in said


def test_unknown_model_is_a_clear_error(trained):
    storage, cfg, _ = trained
    with pytest.raises(D.DetectError, match="nope"):
        D.detect(storage, "miniinception-nope", cfg)


def test_foxglove_export_and_ply(trained, tmp_path):
    storage, cfg, refs = trained
    D.detect(storage, refs["pfh-svm"], cfg)
    trip = storage.read("detections", columns=["trip"]).column(0)[0].as_py()
    _, n = export_trip(storage, trip, refs["pfh-svm"])
    assert n == 3
    topics = {}
    with open(mcap_path(storage, trip, refs["pfh-svm"]), "rb") as fh:
        for schema, channel, _, _msg in make_reader(
            fh, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages():
            topics[channel.topic] = schema.name
    assert topics == {
        "/camera/color/compressed": "foxglove.CompressedImage",
        "/camera/color/calibration": "foxglove.CameraCalibration",
        "/tf": "foxglove.FrameTransform",
        "/peduncle/annotations": "foxglove.ImageAnnotations",
        "/peduncle/points": "foxglove.PointCloud",
        "/peduncle/pose": "foxglove.SceneUpdate",
    }
    _, m = export_ply(storage, trip, refs["pfh-svm"])
    assert m == len(list(Path(ply_folder(storage, trip, refs["pfh-svm"])).glob("*.ply"))) > 0


def test_detect_flow_matches_plain_detect(trained, tmp_path, prefect_harness):
    import shutil

    from peduncle_flows.detect import detect_flow

    storage, cfg, refs = trained
    D.detect(storage, refs["miniinception"], cfg)
    copy = tmp_path / "copy"
    shutil.copytree(storage.root, copy)
    for key in Storage(copy).keys("detections"):
        Storage(copy).delete_key("detections", key)
    result = detect_flow(refs["miniinception"], storage=str(copy), config=cfg.to_dict())
    assert result["parts_built"] == 1 and not result["errors"]
    order = [("stamp_ns", "ascending"), ("pepper_index", "ascending")]
    timing = ["score_seconds", "filter_seconds"]
    a, b = (
        Storage(s)
        .read("detections")
        .filter(pc.field("model") == refs["miniinception"])
        .sort_by(order)
        .drop_columns(timing)
        for s in (storage.root, copy)
    )
    assert a.equals(b)


def test_a_lost_points_part_is_an_error_not_zero_rois(trained, tmp_path):
    import shutil

    storage, cfg, refs = trained
    copy = Storage(tmp_path / "copy")
    shutil.copytree(storage.root, copy.root)
    (key,) = copy.keys("points")
    assert copy.delete_key("points", key) == 1  # lost with a disk, or deleted by hand
    for k in copy.keys("detections"):  # so that every model detects again
        copy.delete_key("detections", k)
    for kind in ("pfh-svm", "miniinception"):
        s = D.detect(copy, refs[kind], cfg)
        # before: PFH-SVM wrote a part of 0 RoIs and said nothing
        assert s.parts_built == 0 and s.rois == 0
        assert any("no points rows" in e and "run build" in e for e in s.errors), s.errors


def test_a_point_model_on_colour_only_frames_says_it_needs_depth(trained, tmp_path):
    import shutil

    from peduncle.ingest.images import ingest_images
    from peduncle.training_data import TrainError, TrainRequest

    from .colour_images import write_labelled_images

    storage, cfg, refs = trained
    copy = Storage(tmp_path / "copy")
    shutil.copytree(storage.root, copy.root)
    images = write_labelled_images(tmp_path / "img", 2)
    ingest_images(images, images / "labels.csv", copy, cultivar="greenhouse", trip="images")
    B.build(copy, cfg, trip="images")
    s = D.detect(copy, refs["pfh-svm"], cfg, trip="images")
    # before: "1 recording(s), 0 RoIs" and nothing said; then 2 RoIs "not scored" at every run
    assert s.rois == 0 and s.parts_built == 0 and s.recordings_without_depth == 2
    m = D.detect(copy, refs["miniinception"], cfg, trip="images")
    assert m.without_depth == 0 and m.rois == 2
    # every labelled peduncle pixel of the colour-only frames is in the counts, once
    rows = copy.read(DETECTIONS, filter=pc.field("model") == refs["miniinception"]).to_pylist()
    rows = [r for r in rows if r["n_points"] == 0]
    frames = copy.read(FRAMES, filter=pc.field("trip") == "images").to_pylist()
    positives = sum(int((decode_png(f["labels"], np.uint8, "labels") == 1).sum()) for f in frames)
    assert positives > 0 and sum(r["raw_tp"][0] + r["raw_fn"][0] for r in rows) == positives
    with pytest.raises(TrainError, match="PFH-SVM needs 3D points.*colour-only frames"):
        T.train("pfh-svm", copy, cfg, TrainRequest(cultivar="greenhouse"))
