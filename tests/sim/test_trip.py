"""Simulated field trips: recordings read back with the mcap reader and decode to what was rendered."""

import json

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from peduncle.config import CameraConfig
from peduncle.geometry import quaternion_from_matrix
from peduncle.sim import trip as T
from peduncle.sim.generate import simulate_recording


@pytest.fixture(scope="module")
def trip_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("trip")
    spec = T.TripSpec(
        cultivars=("mercuno",), sites=("giru",), recordings=1, frames_per_recording=2, seed=3
    )
    T.write_trip(out, spec)
    return out, spec


def read_messages(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        msgs = [
            (ch.topic, sc.name, m, msg)
            for sc, ch, m, msg in reader.iter_decoded_messages(log_time_order=True)
        ]
    return summary, metadata, msgs


def stamp_ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_layout(trip_dir):
    out, spec = trip_dir
    stem = T.recording_stem("mercuno", "giru", spec, 0)
    assert (out / "recordings" / f"{stem}.mcap").is_file()
    assert len(list((out / "annotations" / stem).glob("*.png"))) == 2
    assert json.loads((out / "trip.json").read_text())["frames"] == 2
    assert not list(out.rglob("*.tmp"))  # nothing half-written left behind


def test_recording_decodes_to_rendered_frames(trip_dir):
    out, spec = trip_dir
    stem = T.recording_stem("mercuno", "giru", spec, 0)
    summary, metadata, msgs = read_messages(out / "recordings" / f"{stem}.mcap")
    assert summary.statistics.message_count == 8
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert metadata["field_trip"]["cultivar"] == "mercuno"
    assert metadata["field_trip"]["site"] == "giru"
    assert metadata["field_trip"]["trip"] == spec.trip_name

    expected = list(simulate_recording(spec.seed, "mercuno", "giru", 0, 2))
    colour = [m for t, _, _, m in msgs if t == T.COLOUR_TOPIC]
    depth = [m for t, _, _, m in msgs if t == T.DEPTH_TOPIC]
    info = [m for t, _, _, m in msgs if t == T.INFO_TOPIC]
    tf = [m for t, _, _, m in msgs if t == T.TF_TOPIC]
    assert len(colour) == len(depth) == len(info) == len(tf) == 2
    gt = pq.read_table(out / "ground_truth" / f"{stem}.parquet").to_pylist()
    k = CameraConfig()
    for exp, c, d, i, t, g in zip(expected, colour, depth, info, tf, gt, strict=True):
        assert c.encoding == "rgb8" and (c.height, c.width, c.step) == (
            k.height,
            k.width,
            3 * k.width,
        )
        img = np.frombuffer(bytes(c.data), np.uint8).reshape(c.height, c.width, 3)
        assert np.array_equal(img, exp.rendered.colour)
        assert d.encoding == "16UC1" and d.is_bigendian == 0
        dep = np.frombuffer(bytes(d.data), "<u2").reshape(d.height, d.width)
        assert np.array_equal(dep, exp.rendered.depth_mm)
        assert abs(stamp_ns(d) - stamp_ns(c)) < 20_000_000
        assert list(i.k) == list(k.k) and stamp_ns(i) == stamp_ns(c)
        assert g["stamp_ns"] == stamp_ns(c)
        ann = cv2.imread(
            str(out / "annotations" / stem / f"{stamp_ns(c)}.png"), cv2.IMREAD_UNCHANGED
        )
        assert np.array_equal(ann, exp.annotation)
        q = t.transforms[0].transform.rotation
        r = rotation_from_quaternion(np.array([q.x, q.y, q.z, q.w]))
        assert np.allclose(r, np.asarray(g["camera_rotation_world"]), atol=1e-9)
        parts = cv2.imdecode(np.frombuffer(g["parts_png"], np.uint8), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(parts, exp.rendered.parts)
    stamps = [stamp_ns(c) for c in colour]
    assert 0.2e9 < stamps[1] - stamps[0] < 0.5e9  # a camera at a few Hz


def rotation_from_quaternion(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_jpeg_colour(tmp_path):
    spec = T.TripSpec(
        cultivars=("ducati",),
        sites=("cleveland",),
        recordings=1,
        frames_per_recording=1,
        colour="jpeg",
    )
    T.write_trip(tmp_path, spec)
    _, _, msgs = read_messages(next((tmp_path / "recordings").glob("*.mcap")))
    comp = [(s, m) for t, s, _, m in msgs if t == T.COLOUR_COMPRESSED_TOPIC]
    assert len(comp) == 1 and comp[0][0] == "sensor_msgs/msg/CompressedImage"
    assert comp[0][1].format == "jpeg"
    img = cv2.imdecode(np.frombuffer(bytes(comp[0][1].data), np.uint8), cv2.IMREAD_COLOR)
    exp = next(simulate_recording(spec.seed, "ducati", "cleveland", 0, 1)).rendered.colour
    assert np.abs(img[..., ::-1].astype(int) - exp).mean() < 4  # lossy, but the same image


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        q *= np.sign(np.linalg.det(q))
        assert np.allclose(rotation_from_quaternion(quaternion_from_matrix(q)), q, atol=1e-9)


def test_bad_spec():
    with pytest.raises(ValueError, match="unknown cultivar"):
        T.TripSpec(cultivars=("habanero",))
    with pytest.raises(ValueError, match="colour"):
        T.TripSpec(colour="bmp")


def test_a_folder_holding_another_trip_is_refused_unless_overwritten(tmp_path):
    """Before: seed 7's second recording and masks stayed beside seed 8's trip, and an inbox
    run would have ingested both."""
    from peduncle.sim.trip import TripSpec, write_trip

    one = TripSpec(("ducati",), ("cleveland",), recordings=2, frames_per_recording=1, seed=7)
    write_trip(tmp_path, one)
    write_trip(tmp_path, one)  # the same trip again: its files rewritten, nothing refused
    other = TripSpec(("ducati",), ("cleveland",), recordings=1, frames_per_recording=1, seed=8)
    with pytest.raises(ValueError, match="already holds another simulated trip"):
        write_trip(tmp_path, other)
    assert len(list((tmp_path / "recordings").iterdir())) == 2  # nothing touched
    write_trip(tmp_path, other, overwrite=True)
    assert len(list((tmp_path / "recordings").iterdir())) == 1
