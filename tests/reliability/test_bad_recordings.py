"""Bad recordings: byte damage (truncation, flipped bytes, lost summary) and bad messages.

Every damaged file goes through ``helpers.check_ingest``: a clear error naming the file or a
recorded skip, the previous dataset untouched, no partial files, whatever is written right,
nothing lost silently, and strict mode turning every recorded problem into an error.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.writer import CompressionType

from peduncle.config import IngestConfig
from peduncle.ingest.recordings import IngestOptions
from tests.recording import factory as F

from . import damage as DM
from .conftest import FRAMES
from .counts import record
from .helpers import check_ingest

# --------------------------------------------------------------------------- byte damage


def _offsets(base):
    path, lay = base
    c0, c1 = lay.chunks[0], lay.chunks[1]
    mid = [(s + e) // 2 for s, e in lay.chunks]
    return {
        "truncated-in-magic": [1, 4, 7],
        "truncated-in-header": [8, 9, (lay.header[0] + lay.header[1]) // 2, lay.header[1] - 1],
        "truncated-mid-chunk": mid + [c0[0] + 20, c1[1] - 3],
        "truncated-at-chunk-boundary": [e for _, e in lay.chunks[:-1]]
        + [e + 1 for _, e in lay.chunks[:3]],
        "truncated-in-summary": [
            lay.summary[0],
            lay.summary[0] + 5,
            (lay.summary[0] + lay.summary[1]) // 2,
            lay.summary[1] - 1,
        ],
        "truncated-in-footer": [lay.footer[0] + 3, lay.footer[1] - 2, lay.size - 4, lay.size - 1],
        "truncated-at-fractions": [lay.size * k // 16 for k in range(1, 16)],
    }


KINDS = [
    "truncated-in-magic",
    "truncated-in-header",
    "truncated-mid-chunk",
    "truncated-at-chunk-boundary",
    "truncated-in-summary",
    "truncated-in-footer",
    "truncated-at-fractions",
]


@pytest.mark.parametrize("kind", KINDS)
def test_truncated(kind, base, frames, fresh, tmp_path):
    path, _ = base
    offsets = sorted(set(_offsets(base)[kind]))
    outcomes = []
    for off in offsets:
        cut = DM.truncated(path, tmp_path / f"cut-{off}.mcap", off)
        r = check_ingest(kind, cut, frames, fresh, expect="damage-or-error")
        outcomes.append((off, r["outcome"], len(r["rows"])))
    if kind == "truncated-in-magic":
        assert all(o == "error" for _, o, _ in outcomes)
    if kind in ("truncated-in-summary", "truncated-in-footer"):  # every message is there
        assert all(o == "ok" and n == len(frames) for _, o, n in outcomes), outcomes
    if kind == "truncated-at-fractions":  # the later the cut, the more frames
        counts = [n for _, _, n in outcomes]
        assert counts == sorted(counts) and counts[-1] == len(frames), outcomes


def test_truncated_mid_record_unchunked(frames, fresh, tmp_path):
    path = DM.write_json_unchunked(tmp_path / "flat.mcap", frames)
    lay = DM.layout(path)
    assert len(lay.messages) >= 12
    for s, e in lay.messages[::3]:
        for off in (s + 1, s + 9, (s + e) // 2):
            cut = DM.truncated(path, tmp_path / f"flat-{off}.mcap", off)
            check_ingest("truncated-mid-record", cut, frames, fresh, expect="damage-or-error")


def test_flipped_byte_in_chunk_is_a_crc_mismatch_and_later_chunks_recover(
    base, frames, fresh, tmp_path
):
    path, lay = base
    k = len(lay.chunks) // 2
    at = DM.chunk_fields(path, lay.chunks[k])["records"] + 10
    bad = DM.flipped(path, tmp_path / "crc.mcap", [at])
    r = check_ingest(
        "flipped-byte-in-chunk", bad, frames, fresh, expect="damage", match="CRC|crc|damaged"
    )
    assert "recovered" in r["summary"].damage and r["summary"].messages_lost > 0
    assert 0 < len(r["rows"]) < len(frames)


def test_flipped_chunk_sizes_and_crc_field(base, frames, fresh, tmp_path):
    path, lay = base
    f = DM.chunk_fields(path, lay.chunks[1])
    huge = DM.flipped(
        path,
        tmp_path / "size.mcap",
        list(range(f["uncompressed_size"], f["uncompressed_size"] + 8)),
        0x7F,
    )
    check_ingest("chunk-claims-huge-uncompressed-size", huge, frames, fresh, expect="damage")
    crc = DM.flipped(path, tmp_path / "crcfield.mcap", [f["crc"]])
    check_ingest("chunk-crc-field-flipped", crc, frames, fresh, expect="damage")
    # a record length claiming more than the whole file
    length = DM.flipped(path, tmp_path / "len.mcap", [lay.chunks[2][0] + 8], 0x7F)
    check_ingest("record-length-beyond-file", length, frames, fresh, expect="damage")


def test_missing_footer_missing_summary_damaged_summary(base, frames, fresh, tmp_path):
    path, lay = base
    data = path.read_bytes()
    nofooter = tmp_path / "nofooter.mcap"
    nofooter.write_bytes(data[: lay.footer[0]])
    r = check_ingest("missing-footer", nofooter, frames, fresh, expect="damage")
    assert len(r["rows"]) == len(frames)
    nosummary = tmp_path / "nosummary.mcap"
    nosummary.write_bytes(data[: lay.data_end[1]])
    r = check_ingest("missing-summary-and-footer", nosummary, frames, fresh, expect="damage")
    assert len(r["rows"]) == len(frames)
    mid = (lay.summary[0] + lay.summary[1]) // 2
    garbled = DM.flipped(path, tmp_path / "summary.mcap", list(range(mid, mid + 16)), 0xEE)
    check_ingest("garbled-summary", garbled, frames, fresh, expect="damage")


def test_empty_not_mcap_and_magic_only(fresh, frames, tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    check_ingest("empty-file", empty, frames, fresh, expect="error", match="empty file")
    text = tmp_path / "notes.mcap"
    text.write_text("field notes, not a recording\n")
    check_ingest("not-mcap-named-mcap", text, frames, fresh, expect="error", match="not an MCAP")
    png = tmp_path / "photo.mcap"
    png.write_bytes(cv2.imencode(".png", np.zeros((4, 4), np.uint8))[1].tobytes())
    check_ingest("image-named-mcap", png, frames, fresh, expect="error", match="not an MCAP")
    magic = tmp_path / "magic.mcap"
    magic.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    check_ingest("magic-then-garbage", magic, frames, fresh, expect="error")
    only = tmp_path / "magiconly.mcap"
    only.write_bytes(b"\x89MCAP0\r\n")
    check_ingest("magic-only", only, frames, fresh, expect="error")


def test_undeclared_channel(frames, fresh, tmp_path):
    path = DM.write_undeclared_channel(tmp_path / "undeclared.mcap", frames)
    check_ingest(
        "message-on-undeclared-channel",
        path,
        frames,
        fresh,
        expect="damage-or-error",
        match="unknown channel",
    )


# --------------------------------------------------------------------------- bad messages


def _frame_msgs(msgs, topic):
    return [m for m in msgs if m.topic == topic]


def _case_wrong_fields(msgs, frames):
    defs = {"sensor_msgs/msg/Image": "int32 foo\nstring bar\n"}
    out = [m for m in msgs if m.topic != F.COLOUR]
    out += [
        DM.Msg(F.COLOUR, "sensor_msgs/msg/Image", {"foo": 1, "bar": "x"}, m.log_time)
        for m in _frame_msgs(msgs, F.COLOUR)
    ]
    # depth shares the schema name: both image topics carry the wrong fields
    out = [
        DM.Msg(m.topic, m.schema, {"foo": 1, "bar": "x"}, m.log_time)
        if m.schema == "sensor_msgs/msg/Image"
        else m
        for m in out
    ]
    return out, {"msgdefs": defs}


def _edit(topic, index, **changes):
    def case(msgs, frames):
        msgs = copy.deepcopy(msgs)
        target = _frame_msgs(msgs, topic)[index]
        for k, v in changes.items():
            target.fields[k] = v(target.fields) if callable(v) else v
        return msgs, {}

    return case


def _duplicate(msgs, frames):
    msgs = list(msgs)
    dup = copy.deepcopy(_frame_msgs(msgs, F.COLOUR)[2])
    dup.log_time += 1
    msgs.append(dup)
    return msgs, {}


def _reverse(msgs, frames):
    return list(reversed(msgs)), {}


def _drop(topic):
    return lambda msgs, frames: ([m for m in msgs if m.topic != topic], {})


def _zero_calibration(msgs, frames):
    msgs = copy.deepcopy(msgs)
    for m in _frame_msgs(msgs, F.INFO):
        m.fields["k"] = [0.0] * 9
    return msgs, {}


def _other_size_calibration(msgs, frames):
    msgs = copy.deepcopy(msgs)
    m = _frame_msgs(msgs, F.INFO)[1]
    m.fields["width"], m.fields["height"] = 640, 480
    return msgs, {}


def _nan_depth(msgs, frames):
    msgs = copy.deepcopy(msgs)
    for m, f in zip(_frame_msgs(msgs, F.DEPTH), frames, strict=True):
        data, step = DM.nan_depth(f.depth_mm)
        m.fields.update(encoding="32FC1", data=data, step=step)
    return msgs, {}


def _far_depth(msgs, frames):
    msgs = copy.deepcopy(msgs)
    for m in _frame_msgs(msgs, F.DEPTH):
        m.fields["header"]["stamp"]["sec"] += 5
    return msgs, {}


def _meta(value):
    return lambda msgs, frames: (msgs, {"metadata": value})


def _huge_png(msgs, frames):
    out = []
    for m in msgs:
        if m.topic == F.COLOUR:
            f = {"header": m.fields["header"], "format": "png"}
            f["data"] = DM.png_claiming(100_000, 100_000)
            if m is not _frame_msgs(msgs, F.COLOUR)[1]:
                f["data"] = _png_of(m)
            out.append(DM.Msg(F.COMPRESSED, "sensor_msgs/msg/CompressedImage", f, m.log_time))
        else:
            out.append(m)
    return out, {}


def _png_of(m):
    h, w = m.fields["height"], m.fields["width"]
    rgb = np.frombuffer(m.fields["data"], np.uint8).reshape(h, w, 3)
    return F.compressed_payload(rgb, "png")


def _garbage_jpeg(msgs, frames):
    out = []
    for _i, m in enumerate(msgs):
        if m.topic == F.COLOUR:
            data = (
                _png_of(m) if m is not _frame_msgs(msgs, F.COLOUR)[0] else b"\xff\xd8\xff\xe0 junk"
            )
            f = {
                "header": m.fields["header"],
                "format": "jpeg" if not data.startswith(b"\x89") else "png",
                "data": data,
            }
            out.append(DM.Msg(F.COMPRESSED, "sensor_msgs/msg/CompressedImage", f, m.log_time))
        else:
            out.append(m)
    return out, {}


def _garbage_cdr(msgs, frames):
    return msgs, {"garbage_cdr": 3}


def _zero_depth_fix(mm):
    out = mm.copy()
    out.reshape(-1)[:5] = 0
    return out


N = FRAMES

# (kind, case, expect, match, level, frames written)
CASES = [
    (
        "schema-right-name-wrong-fields",
        _case_wrong_fields,
        "error",
        r"none of its 6 message\(s\) decodes as an image",
        None,
        None,
    ),
    (
        "unparseable-schema-text",
        lambda m, f: (
            m,
            {"schema_text": {"sensor_msgs/msg/CameraInfo": "this is not ros2msg ::: {"}},
        ),
        "error",
        r"the schema does not load",
        None,
        None,
    ),
    (
        "schema-text-other-fields-same-name",
        lambda m, f: (m, {"schema_text": {"sensor_msgs/msg/Image": "int32 foo\nstring bar\n"}}),
        "error",
        r"topic /camera/color/image_raw",
        None,
        None,
    ),
    (
        "colour-data-shorter-than-height-step",
        _edit(F.COLOUR, 1, data=lambda f: f["data"][:-7]),
        "skip",
        r"needs \d+ bytes, the message has",
        "frame",
        N - 1,
    ),
    (
        "depth-data-shorter-than-height-step",
        _edit(F.DEPTH, 2, data=lambda f: f["data"][: len(f["data"]) // 2]),
        "skip",
        r"image size mismatch",
        "frame",
        N - 1,
    ),
    (
        "row-step-shorter-than-width",
        _edit(F.COLOUR, 0, step=10),
        "skip",
        r"row step 10 is shorter",
        "frame",
        N - 1,
    ),
    (
        "wrong-colour-encoding-string",
        _edit(F.COLOUR, 3, encoding="yuv422"),
        "skip",
        r"unknown colour encoding 'yuv422'",
        "frame",
        N - 1,
    ),
    (
        "empty-depth-encoding-string",
        _edit(F.DEPTH, 4, encoding=""),
        "skip",
        r"unknown depth encoding ''",
        "frame",
        N - 1,
    ),
    (
        "zero-sized-image",
        _edit(F.COLOUR, 2, width=0, height=0, step=0, data=b""),
        "skip",
        r"image size 0x0 is empty",
        "frame",
        N - 1,
    ),
    (
        "depth-colour-size-mismatch",
        _edit(F.DEPTH, 1, width=16, step=32, data=lambda f: f["data"][: 16 * 2 * 24]),
        "skip",
        r"colour is 32x24 but depth is 16x24",
        "frame",
        N - 1,
    ),
    (
        "raw-header-claims-100000x100000",
        _edit(F.COLOUR, 5, width=100_000, height=100_000, step=300_000),
        "skip",
        r"100000x100000 .* more than the limit",
        "frame",
        N - 1,
    ),
    (
        "compressed-header-claims-100000x100000",
        _huge_png,
        "skip",
        r"100000x100000 .* more than the limit",
        "frame",
        N - 1,
    ),
    (
        "compressed-colour-does-not-decode",
        _garbage_jpeg,
        "skip",
        r"does not decode",
        "frame",
        N - 1,
    ),
    ("undecodable-cdr-bytes", _garbage_cdr, "skip", r"does not decode", "frame", N - 1),
    ("nan-inf-negative-depth", _nan_depth, "clean", None, None, N),
    ("duplicate-stamps", _duplicate, "skip", r"duplicate stamp", "frame", N),
    ("non-monotonic-stamps", _reverse, "clean", None, None, N),
    ("calibration-absent", _drop(F.INFO), "error", r"missing stream\(s\): calibration", None, None),
    (
        "calibration-all-zero",
        _zero_calibration,
        "error",
        r"unusable intrinsics|no usable message",
        None,
        None,
    ),
    (
        "calibration-for-another-size",
        _other_size_calibration,
        "skip",
        r"calibration is for 640x480",
        "frame",
        N - 1,
    ),
    ("depth-absent", _drop(F.DEPTH), "error", r"missing stream\(s\): depth", None, None),
    ("no-colour-depth-pairs", _far_depth, "error", r"none paired within", None, None),
    ("metadata-missing", _meta(None), "error", r"no cultivar", None, None),
    (
        "metadata-empty-trip",
        _meta({"cultivar": "ducati", "trip": " "}),
        "error",
        r"no trip",
        None,
        None,
    ),
    (
        "metadata-trip-dot-dot",
        _meta({**DM.META, "trip": "../../../etc"}),
        "error",
        r"is not a valid name",
        None,
        None,
    ),
    (
        "metadata-absolute-cultivar",
        _meta({**DM.META, "cultivar": "/tmp/evil"}),
        "error",
        r"is not a valid name",
        None,
        None,
    ),
    (
        "metadata-trip-newline",
        _meta({**DM.META, "trip": "t1\nx"}),
        "error",
        r"is not a valid name",
        None,
        None,
    ),
]


def _write_case(tmp_path, kind, case, frames):
    msgs, extra = case(DM.ros2_messages(frames), frames)
    meta = extra.get("metadata", DM.META) if "metadata" in extra else DM.META
    path = tmp_path / f"{kind}.mcap"
    if extra.get("garbage_cdr") is not None or extra.get("schema_text"):
        _write_with_garbage(path, msgs, extra.get("garbage_cdr"), extra.get("schema_text", {}))
        return path
    return DM.write_ros2(path, msgs, meta, extra.get("msgdefs"))


def _write_with_garbage(path, msgs, index, schema_text):
    """Valid messages, except colour message `index`, whose bytes are not CDR at all; schemas
    registered with the text `schema_text` gives (the messages serialised as the real ones)."""
    from mcap.writer import Writer
    from mcap_ros2._dynamic import serialize_dynamic

    from peduncle.recording.msgdefs import MSGDEFS

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="tests")
        w.add_metadata("field_trip", DM.META)
        sids, cids, enc = {}, {}, {}
        n = 0
        for m in msgs:
            if m.schema not in sids:
                text = schema_text.get(m.schema, MSGDEFS[m.schema])
                sids[m.schema] = w.register_schema(m.schema, "ros2msg", text.encode())
                enc[m.schema] = serialize_dynamic(m.schema, MSGDEFS[m.schema])[m.schema]
            if m.topic not in cids:
                cids[m.topic] = w.register_channel(m.topic, "cdr", sids[m.schema])
            data = enc[m.schema](m.fields)
            if m.topic == F.COLOUR:
                if n == index:
                    data = b"\x00\x01" + b"\xff" * 40
                n += 1
            w.add_message(cids[m.topic], log_time=m.log_time, data=data, publish_time=m.log_time)
        w.finish()


@pytest.mark.parametrize("kind,case,expect,match,level,n", CASES, ids=[c[0] for c in CASES])
def test_bad_messages(kind, case, expect, match, level, n, frames, fresh, tmp_path):
    path = _write_case(tmp_path, kind, case, frames)
    fix = _zero_depth_fix if kind == "nan-inf-negative-depth" else None
    r = check_ingest(
        kind,
        path,
        frames,
        fresh,
        expect=expect,
        match=match,
        level=level,
        n_frames=n,
        depth_fix=fix,
    )
    if kind == "nan-inf-negative-depth":
        s = r["summary"]
        assert s.nonfinite_depth_px == 3 * N and s.out_of_range_depth_px == 2 * N, s
    if kind == "raw-header-claims-100000x100000" or kind == "duplicate-stamps":
        assert all(e["stamp_ns"] is not None for e in r["errors"]), r["errors"]


def test_unknown_message_encoding(frames, fresh, tmp_path):
    path = DM.write_cbor(tmp_path / "cbor.mcap")
    check_ingest(
        "unknown-message-encoding",
        path,
        frames,
        fresh,
        expect="error",
        match="message encoding 'cbor'",
    )


def test_any_cultivar_unless_an_allow_list_is_configured(frames, fresh, tmp_path):
    path = DM.write_ros2(
        tmp_path / "hab.mcap", DM.ros2_messages(frames), {**DM.META, "cultivar": "habanero"}
    )
    # the default: any cultivar a team names is valid (not only the simulator's)
    r = check_ingest("control:any-cultivar", path, frames, fresh, expect="clean", n_frames=N)
    assert {row["cultivar"] for row in r["rows"]} == {"habanero"}
    opts = IngestOptions(ingest=IngestConfig(cultivars=("ducati",)))
    check_ingest(
        "metadata-cultivar-not-in-allow-list",
        path,
        frames,
        fresh,
        expect="error",
        match=r"unknown cultivar 'habanero'",
        opts=opts,
    )
    opts = IngestOptions(ingest=IngestConfig(cultivars=("ducati", "habanero")))
    check_ingest(
        "control:configured-cultivar", path, frames, fresh, expect="clean", n_frames=N, opts=opts
    )


@pytest.mark.parametrize("date", ["2026-13-45", "yesterday", "02/03/2026", "2026-3-2"])
def test_a_metadata_date_that_is_no_date_is_refused_unless_given(date, frames, fresh, tmp_path):
    # once: stored as it was in every frame's date column (the --date option was checked)
    meta = {**DM.META, "date": date}
    path = DM.write_ros2(tmp_path / "dated.mcap", DM.ros2_messages(frames), meta)
    r = check_ingest(
        f"metadata-date-{date}",
        path,
        frames,
        fresh,
        expect="error",
        match=rf"dated.mcap: the 'field_trip' metadata's date '{re.escape(date)}' is not a date "
        "written YYYY-MM-DD; give --date",
    )
    assert r["errors"] and all("dated.mcap" in e["file"] for e in r["errors"])
    # the command line's date wins over the metadata's, as for every trip fact
    opts = IngestOptions(date="2026-03-02")
    r = check_ingest(
        "control:metadata-date-overridden",
        path,
        frames,
        fresh,
        expect="clean",
        n_frames=N,
        opts=opts,
    )
    assert {row["date"] for row in r["rows"]} == {"2026-03-02"}


# --------------------------------------------------------------------------- annotations


def _annotated(tmp_path, frames, write_mask):
    path = DM.write_ros2(tmp_path / "ann.mcap", DM.ros2_messages(frames), DM.META)
    d = tmp_path / "annotations" / "ann"
    d.mkdir(parents=True)
    for i, f in enumerate(frames):
        target = d / f"{f.stamp_ns}.png"
        if i == 1:
            write_mask(target)
        else:
            cv2.imwrite(str(target), np.full((24, 32), 2, np.uint8))
    return path, IngestOptions(annotations=str(tmp_path / "annotations"))


ANNOTATION_CASES = [
    (
        "annotation-wrong-size",
        lambda p: cv2.imwrite(str(p), np.ones((12, 16), np.uint8)),
        r"is 16x12, the frame 32x24",
    ),
    (
        "annotation-values-outside-0-1-2",
        lambda p: cv2.imwrite(str(p), np.full((24, 32), 7, np.uint8)),
        r"values \[7\] besides 0/1/2",
    ),
    ("annotation-not-a-png", lambda p: p.write_bytes(b"GIF89a not a mask"), r"not a PNG"),
    (
        "annotation-colour-png",
        lambda p: cv2.imwrite(str(p), np.ones((24, 32, 3), np.uint8)),
        r"single-channel",
    ),
    (
        "annotation-header-claims-100000x100000",
        lambda p: p.write_bytes(DM.png_claiming(100_000, 100_000)),
        r"is 100000x100000",
    ),
    (
        "annotation-truncated-png",
        lambda p: p.write_bytes(
            cv2.imencode(".png", np.ones((24, 32), np.uint8))[1].tobytes()[:40]
        ),
        r"not a readable image",
    ),
]


@pytest.mark.parametrize(
    "kind,write_mask,match", ANNOTATION_CASES, ids=[c[0] for c in ANNOTATION_CASES]
)
def test_bad_annotations(kind, write_mask, match, frames, fresh, tmp_path):
    path, opts = _annotated(tmp_path, frames, write_mask)
    r = check_ingest(
        kind, path, frames, fresh, expect="skip", match=match, level="labels", n_frames=N, opts=opts
    )
    assert r["summary"].labelled == N - 1
    labels = {row["stamp_ns"]: row["labels"] for row in r["rows"]}
    assert labels[frames[1].stamp_ns] is None


# --------------------------------------------------------------------------- bad inbox entries


def test_entries_that_are_no_recording_file_fail_alone_and_never_block(tmp_path):
    """A FIFO (it blocked the reader for ever), a dangling link and a folder named like a
    recording are each one failed recording; the good recording beside them is ingested, and
    the field trip's plan hashes none of them."""
    import os
    import threading

    from peduncle import fieldtrip
    from peduncle.ingest.recordings import ingest_paths
    from peduncle.storage import Storage

    inbox = tmp_path / "trip" / "recordings"
    F.write(inbox / "good.mcap", F.make_frames(2))
    os.mkfifo(inbox / "pipe.mcap")
    (inbox / "gone.mcap").symlink_to(tmp_path / "nowhere.mcap")
    (inbox / "folder.mcap").mkdir()
    done = []

    def run():
        done.append(ingest_paths([inbox], Storage(str(tmp_path / "st"))))
        (trip,) = fieldtrip.find_trips(str(tmp_path / "trip"), None)
        done.append(fieldtrip.content_hashes(trip.recordings))

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(60)
    assert len(done) == 2, "a FIFO blocked ingest or the plan"
    summaries, hashes = done
    status = {s.file.rsplit("/", 1)[-1]: (s.status, s.error or "") for s in summaries}
    assert status["good.mcap"][0] == "ok"
    assert "not a regular file" in status["pipe.mcap"][1]
    assert "dangling symbolic link" in status["gone.mcap"][1]
    assert "not a rosbag2 recording" in status["folder.mcap"][1]
    assert sum(h == fieldtrip.UNREADABLE for h in hashes.values()) == 3


def test_a_foxglove_timestamp_beyond_int64_skips_that_frame(fresh, tmp_path):
    # once an OverflowError when the stamp reached the frames dataset. Frames 2 s apart, and the
    # seconds of frame 1's messages rewritten in place (same width: 9999999999 s is past 2262)
    frames = F.make_frames(FRAMES, seed=21, period_ns=2_000_000_000)
    spec = F.Spec(family="json", use_chunking=False, compression=CompressionType.NONE)
    path = F.write(tmp_path / "overflow.mcap", frames, spec)
    sec = str(frames[1].stamp_ns // 10**9).encode()
    data = path.read_bytes()
    assert len(sec) == 10 and data.count(b'"sec": ' + sec) >= 2
    path.write_bytes(data.replace(b'"sec": ' + sec, b'"sec": 9999999999'))
    check_ingest(
        "json-timestamp-overflows-int64",
        path,
        [f for i, f in enumerate(frames) if i != 1],
        fresh,
        expect="skip",
        match="out of range",
        level="frame",
        n_frames=N - 1,
    )


def test_a_file_name_that_is_not_utf8_fails_alone_and_is_recorded(frames, tmp_path, capsys):
    # once: the CLI stopped on "surrogates not allowed" and the Prefect flow on its parameters
    import os

    from flows.field_trip import refuse_unnamed
    from peduncle import fieldtrip
    from peduncle.cli import main
    from peduncle.storage import Storage

    inbox = tmp_path / "trip" / "recordings"
    inbox.mkdir(parents=True)
    DM.write_ros2(inbox / "good.mcap", DM.ros2_messages(frames), DM.META)
    bad = os.fsdecode(bytes(inbox) + b"/\xff\xfebad.mcap")
    DM.write_ros2(Path(bad), DM.ros2_messages(frames[:2]), DM.META)
    shown = str(inbox) + "/\\xff\\xfebad.mcap"
    store = tmp_path / "store"
    assert main(["ingest", str(inbox), "--storage", str(store)]) == 1  # one failed
    said = capsys.readouterr()
    assert "rename the file" in said.out + said.err
    storage = Storage(str(store))
    assert {r["recording"] for r in storage.read("frames").to_pylist()} == {"good"}
    [row] = storage.read("ingest_errors").to_pylist()
    assert row["file"] == shown and "not valid UTF-8" in row["reason"]
    # the field-trip flow: planned without it (no parameter can carry it), then recorded
    (trip,) = fieldtrip.find_trips(str(tmp_path / "trip"), None)
    plan = fieldtrip.plan_trip(Storage(str(tmp_path / "store2")), trip)
    assert [Path(f).name for f in plan.recordings] == ["good.mcap"]
    assert list(plan.unnamed) == [shown]
    assert "rename the file" in refuse_unnamed.fn(str(tmp_path / "store2"), plan.unnamed)[0]
    errors = Storage(str(tmp_path / "store2")).read("ingest_errors").to_pylist()
    assert [e["file"] for e in errors] == [shown]
    record("file-name-not-utf8", outcome="error")


def test_recordings_discovery_passes_over_nothing(tmp_path):
    """Sweep 8, P4: an upper-case suffix, a linked subfolder, a rosbag2 folder a killed recorder
    left without metadata.yaml and a ROS 1 bag still .bag.active were passed over without a word.
    Now each is listed once (a link back to a parent does not loop): the good ones ingested, the
    others failed with their reason and an ingest_errors row."""
    from peduncle.ingest.recordings import find_recordings, ingest_paths
    from peduncle.storage import Storage

    inbox = tmp_path / "trip" / "recordings"
    F.write(inbox / "good.mcap", F.make_frames(2, seed=1))
    F.write(inbox / "DUCATI_RUN.MCAP", F.make_frames(2, seed=2))
    F.write(tmp_path / "elsewhere" / "more" / "far.mcap", F.make_frames(2, seed=3))
    (inbox / "more").symlink_to(tmp_path / "elsewhere" / "more", target_is_directory=True)
    (inbox / "loop").symlink_to(inbox, target_is_directory=True)  # a cycle
    (inbox / "killed").mkdir()
    (inbox / "killed" / "killed_0.db3").write_bytes(b"SQLite format 3\x00" + b"\0" * 100)
    (inbox / "old.bag.active").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    names = ["DUCATI_RUN.MCAP", "good.mcap", "killed", "more/far.mcap", "old.bag.active"]
    assert find_recordings(inbox) == [inbox / n for n in names]
    storage = Storage(str(tmp_path / "st"))
    summaries = ingest_paths([inbox], storage)
    status = {s.file.removeprefix(f"{inbox}/"): (s.status, s.error or "") for s in summaries}
    assert sorted(status) == names
    assert all(status[n][0] == "ok" for n in ("DUCATI_RUN.MCAP", "good.mcap", "more/far.mcap"))
    assert status["killed"][0] == "failed"
    assert re.search(
        "storage files .*killed_0.db3.* no metadata.yaml.*reindex", status["killed"][1]
    )
    assert status["old.bag.active"][0] == "failed"
    assert "old.bag.active: a ROS 1 bag its recorder has not closed" in status["old.bag.active"][1]
    rows = storage.read("ingest_errors").to_pylist()
    assert sorted(Path(r["file"]).name for r in rows) == ["killed", "old.bag.active"]
    assert storage.read("frames", columns=["recording"]).num_rows == 6
    record("discovery-case-links-unclosed", files=5, outcome="error")


def test_a_second_colour_topic_is_said_not_ingested(frames, tmp_path):
    """Sweep 8: a raw and a compressed colour topic: the raw one was read and the other's
    messages were not mentioned."""
    from peduncle.ingest.recordings import ingest_recording
    from peduncle.storage import Storage

    msgs = DM.ros2_messages(frames)
    for m in [m for m in msgs if m.topic == F.COLOUR]:
        f = {"header": m.fields["header"], "format": "png", "data": _png_of(m)}
        msgs.append(DM.Msg(F.COMPRESSED, "sensor_msgs/msg/CompressedImage", f, m.log_time))
    path = DM.write_ros2(tmp_path / "two.mcap", msgs, metadata=F.Spec().metadata)
    s = ingest_recording(path, Storage(str(tmp_path / "s")), IngestOptions())
    assert s.frames == len(frames) and s.topics["colour"] == F.COLOUR
    assert any(f"{F.COMPRESSED} not ingested: {F.COLOUR} was read" in n for n in s.notes), s.notes


def test_a_topic_none_of_whose_messages_reads_names_the_first_reason(frames, tmp_path):
    """Sweep 12: header stamps below 0 on every image gave "none of its messages decodes as an
    image ... see the frame rows of ingest_errors", and ingest_errors had none: the reason
    (the stamp out of range) was never shown."""
    from dataclasses import replace

    from peduncle.ingest.recordings import ingest_recording
    from peduncle.recording.reader import RecordingError
    from peduncle.storage import Storage

    shifted = [replace(f, stamp_ns=-f.stamp_ns, depth_stamp_ns=-f.depth_stamp_ns) for f in frames]
    msgs = DM.ros2_messages(shifted)
    for m in msgs:  # log times stay valid: only the header stamps are out of range
        m.log_time = abs(m.log_time)
    path = DM.write_ros2(tmp_path / "neg.mcap", msgs, metadata=F.Spec().metadata)
    with pytest.raises(RecordingError, match=r"the first: timestamp -\d+ s \d+ ns is out of range"):
        ingest_recording(path, Storage(str(tmp_path / "s")), IngestOptions())
