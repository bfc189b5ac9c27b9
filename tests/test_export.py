"""The Foxglove export read back with the mcap library: per frame calibration, world <- camera
transform and image annotations, with the recording's frame ids and the frame's stamps."""

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from peduncle import build as B
from peduncle import detect as D
from peduncle import export as E
from peduncle import train as T
from peduncle.config import PipelineConfig
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.sim.trip import OPTICAL_FRAME, WORLD_FRAME
from peduncle.storage import Storage

TOPICS = {
    E.IMAGE_TOPIC: "foxglove.CompressedImage",
    E.CALIBRATION_TOPIC: "foxglove.CameraCalibration",
    E.TF_TOPIC: "foxglove.FrameTransform",
    E.ANNOTATIONS_TOPIC: "foxglove.ImageAnnotations",
    E.POINTS_TOPIC: "foxglove.PointCloud",
    E.POSE_TOPIC: "foxglove.SceneUpdate",
}


@pytest.fixture(scope="module")
def exported(sim_trip, tmp_path_factory):
    storage = Storage(tmp_path_factory.mktemp("export-storage"))
    ingest_paths(
        [sim_trip / "recordings"], storage, IngestOptions(annotations=str(sim_trip / "annotations"))
    )
    B.build(storage, fruit_labels=sim_trip / "ground_truth", with_features=False)
    cfg = PipelineConfig()
    model = T.train("colour-only", storage, cfg).name
    assert not D.detect(storage, model, cfg).errors
    trip = storage.read("detections", columns=["trip"]).column(0)[0].as_py()
    _, n = E.export_trip(storage, trip, model)
    messages = defaultdict(list)  # topic -> [(log_time, schema name, message)]
    with open(E.mcap_path(storage, trip, model), "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            messages[channel.topic].append((message.log_time, schema.name, decoded))
    return storage, model, n, messages


def _ns(ts) -> int:
    return ts.seconds * 1_000_000_000 + ts.nanos


def _by_stamp(messages, topic) -> dict:
    out = {}
    for log_time, _, m in messages[topic]:
        assert log_time not in out, f"{topic}: two messages at {log_time}"
        out[log_time] = m
    return out


def test_the_export_names_its_trip_model_and_versions(exported):
    # sweep 11: an export of detections pooling two versions of a model named no version at all
    storage, model, _, _ = exported
    trip = storage.read("detections", columns=["trip"]).column(0)[0].as_py()
    version = storage.read("detections", columns=["model_version"]).column(0)[0].as_py()
    with open(E.mcap_path(storage, trip, model), "rb") as fh:
        records = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert records[E.EXPORT_METADATA] == {"trip": trip, "model": model, "model_version": version}
    pooled = [
        {"cultivar": "ducati", "model_version": "v1"},
        {"cultivar": "mercuno", "model_version": "v2"},
        {"cultivar": "sven", "model_version": "v1"},
    ]
    assert E.export_metadata("t", "m", pooled)["model_version"] == "v1: ducati, sven; v2: mercuno"


def test_every_frame_has_every_topic_at_its_stamp(exported):
    storage, model, n, messages = exported
    stamps = sorted(set(storage.read("detections", columns=["stamp_ns"]).column(0).to_pylist()))
    assert n == len(stamps) == 3
    assert {t: {s for _, s, _ in ms} for t, ms in messages.items()} == {
        t: {s} for t, s in TOPICS.items()
    }
    for topic in TOPICS:
        by = _by_stamp(messages, topic)
        assert sorted(by) == stamps, topic
        for ns, m in by.items():  # SceneUpdate has no stamp of its own; its entities do
            ts = m.entities[0].timestamp if topic == E.POSE_TOPIC and m.entities else m.timestamp
            if topic != E.POSE_TOPIC or m.entities:
                assert _ns(ts) == ns, topic
    # written in log-time order
    for topic in TOPICS:
        times = [t for t, _, _ in messages[topic]]
        assert times == sorted(times)


def test_calibration_and_transforms_are_the_frames(exported):
    storage, _, _, messages = exported
    frames = {f["stamp_ns"]: f for f in storage.read("frames").to_pylist()}
    calibrations = _by_stamp(messages, E.CALIBRATION_TOPIC)
    transforms = _by_stamp(messages, E.TF_TOPIC)
    images = _by_stamp(messages, E.IMAGE_TOPIC)
    for ns, cal in calibrations.items():
        f = frames[ns]
        assert cal.frame_id == f["frame_id"] == OPTICAL_FRAME
        assert (cal.width, cal.height) == (f["width"], f["height"])
        assert list(cal.K) == pytest.approx([f["fx"], 0, f["cx"], 0, f["fy"], f["cy"], 0, 0, 1])
        assert list(cal.P) == pytest.approx(
            [f["fx"], 0, f["cx"], 0, 0, f["fy"], f["cy"], 0, 0, 0, 1, 0]
        )
        assert list(cal.D) == pytest.approx(f["distortion"])
        assert cal.distortion_model == (f["distortion_model"] or "")

        tf = transforms[ns]
        assert tf.parent_frame_id == f["world_frame"] == WORLD_FRAME
        assert tf.child_frame_id == OPTICAL_FRAME
        t = [tf.translation.x, tf.translation.y, tf.translation.z]
        assert t == pytest.approx(f["world_from_camera_translation"])
        q = [tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w]
        assert np.allclose(
            Rotation.from_quat(q).as_matrix(),
            np.reshape(f["world_from_camera_rotation"], (3, 3)),
            atol=1e-9,
        )
        assert images[ns].frame_id == OPTICAL_FRAME
        assert images[ns].data == f["colour"]
    for _, _, m in messages[E.POINTS_TOPIC]:
        assert m.frame_id == OPTICAL_FRAME
    for _, _, m in messages[E.POSE_TOPIC]:
        assert all(e.frame_id == OPTICAL_FRAME for e in m.entities)


def test_annotation_boxes_are_the_rois_and_arrows_start_at_the_pose(exported):
    storage, model, _, messages = exported
    rois = defaultdict(dict)
    for r in storage.read("rois", columns=["stamp_ns", "pepper_index", "roi_box"]).to_pylist():
        rois[r["stamp_ns"]][r["pepper_index"]] = r["roi_box"]
    dets = defaultdict(list)
    for d in storage.read("detections", filter=pc.field("model") == model).to_pylist():
        dets[d["stamp_ns"]].append(d)
    frames = {
        f["stamp_ns"]: f
        for f in storage.read("frames", columns=["stamp_ns", "fx", "fy", "cx", "cy"]).to_pylist()
    }
    arrows = 0
    for ns, ann in _by_stamp(messages, E.ANNOTATIONS_TOPIC).items():
        loops = [p for p in ann.points if p.type == p.LINE_LOOP and len(p.points) == 4]
        boxes = {
            tuple((q.x, q.y) for q in p.points)
            for p in loops
            if p.thickness == 2.0  # the RoI boxes (a cluster's outline is drawn thinner)
        }
        expected = {
            ((b["x0"], b["y0"]), (b["x1"], b["y0"]), (b["x1"], b["y1"]), (b["x0"], b["y1"]))
            for b in rois[ns].values()
        }
        assert boxes == expected
        assert len(ann.texts) == len(rois[ns])
        f = frames[ns]
        feet = [(c.position.x, c.position.y) for c in ann.circles]
        lines = [p for p in ann.points if p.type == p.LINE_LIST]
        for d in dets[ns]:
            if d["pose_position"] is None:
                continue
            x, y, z = d["pose_position"]
            foot = (f["fx"] * x / z + f["cx"] + 0.5, f["fy"] * y / z + f["cy"] + 0.5)
            assert any(np.allclose(foot, c) for c in feet)
            shafts = [p for p in lines if np.allclose(foot, (p.points[0].x, p.points[0].y))]
            assert shafts and len(shafts[0].points) == 6  # shaft and the head's two strokes
            arrows += 1
        # one filled outline per final cluster, inside an RoI box of the frame
        outlines = [p for p in ann.points if p.type == p.LINE_LOOP and p.fill_color.a > 0]
        assert len(outlines) == sum(d["cluster_size"] > 0 for d in dets[ns])
        for p in outlines:
            xy = np.array([(q.x, q.y) for q in p.points])
            assert any(
                np.all((xy >= (b["x0"], b["y0"])) & (xy <= (b["x1"], b["y1"])))
                for b in rois[ns].values()
            )
    assert arrows > 0  # the test can fail: some RoIs have a cutting pose


def test_the_layout_shows_the_exported_topics():
    layout = json.loads(E.layout_path().read_text())
    panels = layout["configById"]
    (image,) = [v for k, v in panels.items() if k.startswith("Image!")]
    (three_d,) = [v for k, v in panels.items() if k.startswith("3D!")]
    mode = image["imageMode"]
    assert mode["imageTopic"] == E.IMAGE_TOPIC
    assert mode["calibrationTopic"] == E.CALIBRATION_TOPIC
    assert mode["annotations"] == {E.ANNOTATIONS_TOPIC: {"visible": True}}
    assert set(three_d["topics"]) <= set(TOPICS)
    assert three_d["topics"][E.POINTS_TOPIC]["visible"]
    assert three_d["topics"][E.POSE_TOPIC]["visible"]
    assert set(layout["layout"].values()) >= set(panels)


def test_arrow_projection_and_outline_helpers():
    k = E.Intrinsics(100.0, 100.0, 50.0, 40.0)
    uv = E.project(np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 0.5], [0.0, 0.0, -1.0]]), k)
    assert np.allclose(uv[:2], [[50.5, 40.5], [70.5, 0.5]]) and np.all(np.isnan(uv[2]))
    segs = E.arrow_segments([0.0, 0.0, 0.5], [0.0, -1.0, 0.0], k)  # up in the image
    (bx, by), (tx, ty) = (segs[0].x, segs[0].y), (segs[1].x, segs[1].y)
    assert (bx, by) == pytest.approx((50.5, 40.5)) and tx == pytest.approx(50.5) and ty < by
    assert E.arrow_segments([0.0, 0.0, 0.5], [0.0, 0.0, 1.0], k) is None  # along the view
    assert E.arrow_segments([0.0, 0.0, -0.5], [0.0, 1.0, 0.0], k) is None  # behind the camera
    hull = E.cluster_outline(np.array([[10, 20], [10, 30], [15, 25], [20, 20], [20, 30]]))
    corners = {(p.x, p.y) for p in hull}
    assert corners == {(20.5, 10.5), (30.5, 10.5), (20.5, 20.5), (30.5, 20.5)}


def test_images_and_points_are_streamed_not_read_whole(exported, monkeypatch):
    storage, model, _, messages = exported
    real = Storage.read

    def read(self, name, columns=None, filter=None, files=None):  # noqa: A002 - Storage.read's
        heavy = {"frames": {"colour", "depth", "labels"}, "points": {"xyz", "pixel_row"}}
        assert columns is not None and not heavy.get(name, set()) & set(columns), name
        return real(self, name, columns, filter, files)

    monkeypatch.setattr(Storage, "read", read)
    monkeypatch.setattr(E, "_BATCH_ROWS", 1)
    trip = real(storage, "detections", columns=["trip"]).column(0)[0].as_py()
    E.export_trip(storage, trip, model)
    with open(E.mcap_path(storage, trip, model), "rb") as fh:
        again = [
            (c.topic, m.log_time)
            for _, c, m in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_messages()
        ]
    assert sorted(again) == sorted((t, ns) for t, ms in messages.items() for ns, _, _ in ms)


def test_a_ply_name_fits_a_file_name_whatever_the_recording_is_called():
    from peduncle.export import ply_name

    assert ply_name("r00", 5, 1) == "r00_5_1.ply"
    long_a, long_b = "a" * 240, "a" * 239 + "b"  # once: OSError "File name too long"
    names = {ply_name(n, 1_700_000_000_000_000_000, 12) for n in (long_a, long_b)}
    assert len(names) == 2 and all(len(n.encode()) < 255 for n in names)
    assert len(ply_name("é" * 200, 1, 0).encode()) < 255  # cut on a character, not a byte


def test_the_ply_folder_holds_exactly_the_current_clusters(exported, tmp_path):
    """Sweep 4, H5: `detect --ply` only wrote: after a rerun with fewer clusters ("PLY: 0 files")
    the folder still held every earlier file."""
    import shutil

    storage, model, _, _ = exported
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    trip = copy.read("detections", columns=["trip"]).column(0)[0].as_py()
    folder, n = E.export_ply(copy, trip, model.split("@")[0])
    stale = Path(folder) / "gone_1_0.ply"  # a cluster an earlier run wrote
    stale.write_bytes(b"ply\n")
    (Path(folder) / "notes.txt").write_text("a user's own file stays")
    assert E.export_ply(copy, trip, model.split("@")[0])[1] == n
    assert not stale.exists() and (Path(folder) / "notes.txt").exists()
    assert len(list(Path(folder).glob("*.ply"))) == n
