"""rosbag2 directories, ROS 1 bags and compressedDepth depth: read as MCAP recordings are."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from peduncle.ingest.recordings import IngestOptions, expand_paths, ingest_paths, ingest_recording
from peduncle.recording import decode as D
from peduncle.recording.bags import FORMATS, recording_format
from peduncle.recording.reader import RecordingError
from peduncle.storage import Storage
from tests.recording import bags as B

DEPTH = "/camera/aligned_depth_to_color/image_raw"
COMPRESSED_DEPTH = DEPTH + B.COMPRESSED_DEPTH_SUFFIX
FACTS = ("cultivar", "site", "trip", "date", "robot")


@pytest.fixture(scope="module")
def sim(sim_trip):
    """The simulated recording (3 frames) and its annotations."""
    mcap = next((sim_trip / "recordings").glob("*.mcap"))
    return mcap, str(sim_trip / "annotations")


def _rows(path: Path, root: Path, **opts) -> list[dict]:
    storage = Storage(str(root))
    summary = ingest_recording(path, storage, IngestOptions(**opts))
    assert summary.ok and summary.errors == 0, summary
    return sorted(storage.read("frames").to_pylist(), key=lambda r: r["stamp_ns"])


def _facts(mcap: Path) -> dict:
    from mcap.reader import make_reader

    with open(mcap, "rb") as fh:
        meta = {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
    return {k: meta["field_trip"][k] for k in FACTS}


@pytest.mark.parametrize(
    "kind", ["rosbag2-sqlite3-compressed-depth", "rosbag1-compressed-depth", "rosbag2-mcap"]
)
def test_a_bag_ingests_to_the_rows_of_its_mcap(sim, tmp_path, kind):
    mcap, annotations = sim
    if kind.startswith("rosbag2-sqlite3"):
        # depth as compressedDepth png; trip facts from custom_data field_trip.*
        bag = B.write_rosbag2(mcap, tmp_path / "bag" / mcap.stem, depth_topic=DEPTH)
        opts = {}
    elif kind.startswith("rosbag1"):
        bag = B.write_rosbag1(mcap, tmp_path / "bag" / f"{mcap.stem}.bag", depth_topic=DEPTH)
        opts = _facts(mcap)  # ROS 1 bags have no metadata: the facts come from the options
    else:  # mcap storage: the MCAP walk, raw depth
        bag = B.write_rosbag2(mcap, tmp_path / "bag" / mcap.stem, storage="mcap")
        opts = {}
    fmt = recording_format(str(bag))
    assert fmt == kind.split("-")[0]
    want = _rows(mcap, tmp_path / "from-mcap", annotations=annotations)
    got = _rows(bag, tmp_path / "from-bag", annotations=annotations, **opts)
    assert len(want) == 3 and all(r["labels"] is not None for r in want)
    assert all(r["depth"] is not None and r["world_frame"] for r in want)
    for w, g in zip(want, got, strict=True):
        # the content hash is the bag's own, and the source names its format; every other
        # column (pixels, depth, stamps, calibration, pose, labels, trip facts) is the same
        assert g["recording_sha256"] != w["recording_sha256"]
        assert (w["source"], g["source"]) == ("mcap", fmt)
        keys = set(w) - {"recording_sha256", "source"}
        assert {k: g[k] for k in keys} == {k: w[k] for k in keys}


def test_directories_yield_bags_and_rosbag2_directories_once(sim, tmp_path):
    mcap, _ = sim
    root = tmp_path / "trip"
    (root / "a").mkdir(parents=True)
    shutil.copy(mcap, root / "a" / "x.mcap")
    B.write_rosbag1(mcap, root / "a" / "y.bag")
    B.write_rosbag2(mcap, root / "b" / "z", storage="mcap")  # holds z/z.mcap: not a recording
    B.write_rosbag2(mcap, root / "w")
    found = expand_paths([root])
    assert found == [root / "a" / "x.mcap", root / "a" / "y.bag", root / "b" / "z", root / "w"]
    assert expand_paths([root / "b" / "z"]) == [root / "b" / "z"]  # a rosbag2 directory given
    (tmp_path / "none").mkdir()
    with pytest.raises(FileNotFoundError, match="no recordings.*rosbag2"):
        expand_paths([tmp_path / "none"])


def _depth_msg(fmt: str, payload: bytes) -> D.ImageMsg:
    msg = {"header": {"stamp": {"sec": 5, "nanosec": 7}, "frame_id": "cam"}}
    return D.image_msg({**msg, "format": fmt, "data": payload}, compressed=True)


def test_compressed_depth_16uc1_round_trips_exactly():
    rng = np.random.default_rng(0)
    mm = rng.integers(0, 65536, (24, 32), dtype=np.uint16)
    mm[0, :3] = (0, 1, 65535)
    for fmt in ("16UC1; compressedDepth png", "16UC1; compressedDepth"):  # older: no name
        img = _depth_msg(fmt, B.compressed_depth_payload(mm))
        assert (img.compressed, img.encoding, img.width, img.height) == (False, "16UC1", 32, 24)
        assert D.image_kind(img) == "depth"
        D.check_raw(img, "depth")
        out, nonfinite, out_of_range = D.depth_mm_counted(img)
        saturated = mm == 65535  # "too far": missing, counted
        assert out.dtype == np.uint16 and np.array_equal(out, np.where(saturated, 0, mm))
        assert (nonfinite, out_of_range) == (0, int(saturated.sum()))


def test_compressed_depth_32fc1_is_unquantised_to_millimetres():
    rng = np.random.default_rng(1)
    metres = rng.uniform(0.2, 3.0, (24, 32)).astype(np.float32)
    metres[0, 0] = np.nan  # no depth: 0 in the payload, 0 mm (missing) out
    metres[0, 1] = 12.0  # beyond depth_max: likewise
    img = _depth_msg("32FC1; compressedDepth png", B.compressed_depth_32f_payload(metres))
    mm, _, out_of_range = D.depth_mm_counted(img)
    assert mm[0, 0] == 0 and mm[0, 1] == 0 and out_of_range == 0
    want = np.rint(metres[1:] * 1000)
    # inverse-depth quantisation: steps of d^2 / A, under 1 mm at 3 m with A = 10100
    assert np.abs(mm[1:].astype(float) - want).max() <= 1.0


def test_malformed_compressed_depth_is_a_frame_error():
    good = B.compressed_depth_payload(np.ones((4, 5), np.uint16))
    with pytest.raises(D.FrameError, match="shorter than its 12-byte header"):
        _depth_msg("16UC1; compressedDepth png", good[:12])
    with pytest.raises(D.FrameError, match="no PNG after the 12-byte header"):
        _depth_msg("16UC1; compressedDepth png", struct.pack("<iff", 0, 0, 0) + b"\xff\xd8 jpeg")
    cut = _depth_msg("16UC1; compressedDepth png", good[:-20])  # header whole, pixels cut
    with pytest.raises(D.FrameError, match="its PNG .* does not decode"):
        D.check_raw(cut, "depth")
    huge = _depth_msg("16UC1; compressedDepth png", good)
    with pytest.raises(D.FrameError, match="more than the limit"):
        D.check_raw(huge, "depth", max_pixels=10)
    # a form not unpacked stays a compressed image (the stream selection says why)
    rvl = _depth_msg("16UC1; compressedDepth rvl", b"\0" * 40)
    assert rvl.compressed and D.image_kind(rvl) == "depth"


def test_a_broken_compressed_depth_frame_is_recorded_and_skipped(sim, tmp_path):
    mcap, _ = sim

    def pack(depth, index):
        fmt, payload = B.png_depth(depth, index)
        return fmt, payload[:-100] if index == 1 else payload

    bag = B.write_rosbag2(mcap, tmp_path / "bag" / mcap.stem, depth_topic=DEPTH, pack=pack)
    storage = Storage(str(tmp_path / "st"))
    s = ingest_recording(bag, storage)
    assert s.ok and s.frames == 2 and s.unpaired_colour == 1
    [err] = storage.read("ingest_errors").to_pylist()
    assert err["level"] == "frame" and err["topic"] == COMPRESSED_DEPTH
    assert err["stamp_ns"] is not None and COMPRESSED_DEPTH in err["reason"]
    assert "does not decode" in err["reason"]
    stamps = {r["depth_stamp_ns"] for r in storage.read("frames").to_pylist()}
    assert err["stamp_ns"] not in stamps


def test_unsupported_compressed_depth_names_topic_and_format(sim, tmp_path):
    mcap, _ = sim
    bag = B.write_rosbag2(
        mcap,
        tmp_path / "bag" / mcap.stem,
        depth_topic=DEPTH,
        pack=lambda depth, i: ("16UC1; compressedDepth rvl", b"\0" * 64),
    )
    with pytest.raises(RecordingError, match=f"{COMPRESSED_DEPTH}: compressed depth format.*rvl"):
        ingest_recording(bag, Storage(str(tmp_path / "st")))


def test_other_formats_get_an_error_naming_file_and_formats(tmp_path):
    zipped = tmp_path / "a.bag"
    zipped.write_bytes(b"PK\x03\x04 a zip file")
    old = tmp_path / "old.bag"
    old.write_bytes(b"#ROSBAG V1.2\n...")
    plain = tmp_path / "plain"
    plain.mkdir()
    half = tmp_path / "half"  # a recorder killed before it wrote metadata.yaml
    half.mkdir()
    (half / "half_0.db3").write_bytes(b"SQLite format 3\x00" + b"\0" * 100)
    cases = {
        zipped: "a.bag: not an MCAP file, rosbag2 directory or ROS 1 bag",
        old: "old.bag: ROS 1 bag version 1.2, not 2.0",
        plain: "plain: a directory without metadata.yaml",
        half: "half: a directory with storage files .*ros2 bag reindex",
        half / "half_0.db3": "half_0.db3: a rosbag2 sqlite3 storage file: give its directory",
    }
    for path, match in cases.items():
        with pytest.raises(RecordingError, match=match):
            recording_format(str(path))
    assert FORMATS in str(pytest.raises(RecordingError, recording_format, str(zipped)).value)
    # through ingest: a failed recording with its ingest_errors row, the others go on
    storage = Storage(str(tmp_path / "st"))
    [s] = ingest_paths([zipped], storage)
    assert not s.ok and "ROS 1 bags" in s.error
    assert [e["level"] for e in storage.read("ingest_errors").to_pylist()] == ["recording"]


def test_damaged_bags_are_reported_by_file(sim, tmp_path):
    mcap, _ = sim
    bag1 = B.write_rosbag1(mcap, tmp_path / "r.bag")
    bag1.write_bytes(bag1.read_bytes()[: bag1.stat().st_size // 2])
    with pytest.raises(RecordingError, match="r.bag: ROS 1 bag cannot be read.*rosbag reindex"):
        ingest_recording(bag1, Storage(str(tmp_path / "st")))
    bag2 = B.write_rosbag2(mcap, tmp_path / "d", depth_topic=DEPTH)
    db3 = next(bag2.glob("*.db3"))
    db3.write_bytes(db3.read_bytes()[: db3.stat().st_size // 2])
    with pytest.raises(RecordingError, match=r"no messages \(damaged in storage file d.db3"):
        ingest_recording(bag2, Storage(str(tmp_path / "st")))
    (bag2 / "metadata.yaml").write_text("rosbag2_bagfile_information: [")
    with pytest.raises(RecordingError, match="metadata.yaml: not a readable rosbag2 metadata"):
        ingest_recording(bag2, Storage(str(tmp_path / "st")))


def test_types_without_definitions_come_from_the_standard_store():
    # a rosbag2 .db3 of Humble or older holds no message definitions
    from rosbags.interfaces import Connection, MessageDefinition, MessageDefinitionFormat

    from peduncle.recording.bags import typestore

    none = MessageDefinition(MessageDefinitionFormat.NONE, "")
    conns = [
        Connection(1, "/info", "sensor_msgs/msg/CameraInfo", none, "", 1, None, None),
        Connection(2, "/x", "acme_msgs/msg/Gripper", none, "", 1, None, None),
    ]
    store, errors = typestore(conns, ros1=False, distro="humble")
    info = store.types["sensor_msgs/msg/CameraInfo"]
    assert "sensor_msgs/msg/RegionOfInterest" in store.fielddefs and info is not None
    assert (
        list(errors) == ["acme_msgs/msg/Gripper"]
        and "no message definition" in errors["acme_msgs/msg/Gripper"]
    )


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_a_storage_file_metadata_does_not_list_is_recorded_damage(sim, tmp_path, storage):
    """Sweep 8, P5: a recorder killed after a split leaves a storage file that metadata.yaml
    does not list; it was dropped without a word. Its frames are counted as lost now: the
    listed files are ingested, and the unlisted one is named in the summary and ingest_errors."""
    mcap, _ = sim
    bag = B.write_rosbag2(mcap, tmp_path / "run", storage=storage)
    ext = ".db3" if storage == "sqlite3" else ".mcap"
    [listed] = bag.glob(f"*{ext}")
    shutil.copy(listed, bag / f"run_1{ext}")  # the split the metadata never heard of
    st = Storage(str(tmp_path / "st"))
    s = ingest_recording(bag, st)
    assert s.ok and s.frames == 3 and s.errors == 1 and s.messages_lost is None
    assert f"run_1{ext}" in s.damage and "not listed in metadata.yaml" in s.damage
    [row] = st.read("ingest_errors").to_pylist()
    assert row["level"] == "damage" and f"run_1{ext}" in row["reason"]
    assert "count of lost messages is unknown" in row["reason"]


_LAST_FRAME = "SELECT max(timestamp) FROM messages WHERE topic_id = 1"  # the colour topic


def _drop_last_frame(db: Path) -> list[tuple]:
    """Delete the last frame's rows (from the last colour image on) from `db`; return them."""
    import sqlite3

    con = sqlite3.connect(db)
    with con:
        [(last,)] = con.execute(_LAST_FRAME).fetchall()
        rows = con.execute(
            "SELECT id, topic_id, timestamp, data FROM messages WHERE timestamp >= ?", (last,)
        ).fetchall()
        con.execute("DELETE FROM messages WHERE timestamp >= ?", (last,))
    con.close()
    return rows


def test_messages_in_a_write_ahead_log_are_recorded_damage(sim, tmp_path):
    """Sweep 9, Q1: a recorder killed before its checkpoint leaves its last messages in
    ``bag.db3-wal``; rosbags opens the database immutable and reads none of them, and the
    ingest said "0 errors". The log is named now, the missing messages counted lost."""
    import pickle
    import sqlite3
    import subprocess
    import sys

    mcap, _ = sim
    bag = B.write_rosbag2(mcap, tmp_path / "run")
    [db] = bag.glob("*.db3")
    rows = _drop_last_frame(db)
    assert len(rows) == 4
    # the last frame back, in WAL mode, by a process that dies before any checkpoint
    script = (
        "import os, pickle, sqlite3, sys\n"
        "rows = pickle.loads(sys.stdin.buffer.read())\n"
        "con = sqlite3.connect(sys.argv[1])\n"
        "con.execute('PRAGMA journal_mode=WAL')\n"
        "con.execute('PRAGMA wal_autocheckpoint=0')\n"
        "con.executemany('INSERT INTO messages VALUES (?, ?, ?, ?)', rows)\n"
        "con.commit()\n"
        "os._exit(0)\n"
    )
    subprocess.run([sys.executable, "-c", script, str(db)], input=pickle.dumps(rows), check=True)
    wal = bag / "run.db3-wal"
    assert wal.stat().st_size > 0
    before = sorted(x.name for x in bag.iterdir())
    st = Storage(str(tmp_path / "st"))
    s = ingest_recording(bag, st)
    assert s.ok and s.frames == 2 and s.errors == 1 and s.messages_lost == 4
    assert "run.db3-wal" in s.damage and "PRAGMA wal_checkpoint" in s.damage
    assert "1 of /camera/color/image_raw" in s.damage
    [row] = st.read("ingest_errors").to_pylist()
    assert row["level"] == "damage" and "run.db3-wal" in row["reason"]
    assert "4 message(s) lost" in row["reason"]
    assert sorted(x.name for x in bag.iterdir()) == before  # the folder is left as it was
    # what the damage says recovers them: the checkpoint merges the log into the database
    sqlite3.connect(db).execute("PRAGMA wal_checkpoint").fetchall()
    s = ingest_recording(bag, Storage(str(tmp_path / "st2")))
    assert s.ok and s.frames == 3 and s.errors == 0 and s.messages_lost == 0


def test_messages_fewer_than_metadata_counts_are_recorded_damage(sim, tmp_path):
    """Sweep 9, Q1: a .db3 holding fewer messages than metadata.yaml counts ingested without a
    word; the shortfall is damage now, per topic, and counted lost."""
    mcap, _ = sim
    bag = B.write_rosbag2(mcap, tmp_path / "run")
    [db] = bag.glob("*.db3")
    _drop_last_frame(db)
    st = Storage(str(tmp_path / "st"))
    s = ingest_recording(bag, st)
    assert s.ok and s.frames == 2 and s.errors == 1 and s.messages_lost == 4
    assert "4 message(s) fewer than metadata.yaml counts" in s.damage
    assert "1 of /camera/color/image_raw" in s.damage and "1 of /tf" in s.damage
    [row] = st.read("ingest_errors").to_pylist()
    assert row["level"] == "damage" and "4 message(s) lost" in row["reason"]


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_an_intact_rosbag2_recording_has_no_damage(sim, tmp_path, storage):
    mcap, _ = sim
    bag = B.write_rosbag2(mcap, tmp_path / "run", storage=storage)
    s = ingest_recording(bag, Storage(str(tmp_path / "st")))
    assert s.ok and s.frames == 3 and s.errors == 0 and s.messages_lost == 0 and not s.damage


@pytest.mark.parametrize("compression", ["message", "file"])
@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_zstd_compressed_rosbag2_reads_as_the_uncompressed_one(sim, tmp_path, storage, compression):
    """Sweep 10, R11: mcap storage with `compression_mode: message` failed ("none of its 3
    message(s) decodes as an image"): `_mcap_part` never decompressed each message."""
    mcap, ann = sim
    plain_rows = _rows(
        B.write_rosbag2(mcap, tmp_path / "plain" / "run", storage=storage),
        tmp_path / "st0",
        annotations=ann,
    )
    bag = B.write_rosbag2(mcap, tmp_path / "z" / "run", storage=storage, compression=compression)
    rows = _rows(bag, tmp_path / "st1", annotations=ann)
    drop = ("recording_sha256", "source")
    assert [{k: v for k, v in r.items() if k not in drop} for r in rows] == [
        {k: v for k, v in r.items() if k not in drop} for r in plain_rows
    ]


def test_a_message_that_does_not_decompress_is_damage_naming_file_and_mode(sim, tmp_path):
    """Sweep 10, R11: a per-message zstd frame that does not decompress (db3 storage) became
    empty data, a "does not decode" with no word of compression; it is damage now, naming the
    storage file and the compression mode, the message counted lost."""
    import sqlite3

    mcap, _ = sim
    bag = B.write_rosbag2(mcap, tmp_path / "run", compression="message")
    [db] = bag.glob("*.db3")
    con = sqlite3.connect(db)
    with con:
        [(last,)] = con.execute(_LAST_FRAME).fetchall()
        con.execute(
            "UPDATE messages SET data = substr(data, 1, 20) WHERE topic_id = 1 AND timestamp = ?",
            (last,),
        )
    con.close()
    st = Storage(str(tmp_path / "st"))
    s = ingest_recording(bag, st)
    assert s.ok and s.frames == 2 and s.messages_lost == 1, s
    assert f"damaged in storage file {db.name}: 1 message(s) do not decompress" in s.damage
    assert "(zstd, rosbag2 compression_mode message)" in s.damage
    assert f"/camera/color/image_raw at log time {last} ns" in s.damage
