import pytest

from peduncle.recording.reader import RecordingError, Scan, walk
from tests.recording import factory as F


def _messages(path, topics=None):
    scan = Scan(str(path))
    msgs = list(walk(str(path), scan, topics))
    return scan, msgs


def test_walk_reads_everything_with_metadata(tmp_path):
    path = F.write(tmp_path / "a.mcap", F.make_frames(4))
    scan, msgs = _messages(path)
    assert scan.damage is None and scan.messages_lost == 0
    assert len(msgs) == 4 * 4  # colour, depth, info, tf per frame
    assert scan.metadata["field_trip"]["cultivar"] == "ducati"
    assert {c.topic for c in scan.channels.values()} >= {F.COLOUR, F.DEPTH, F.INFO, F.TF}
    _, only = _messages(path, {F.DEPTH})
    assert len(only) == 4 and all(c.topic == F.DEPTH for c, _, _ in only)


def test_not_mcap_and_empty_file(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"PK\x03\x04 a zip file")
    with pytest.raises(RecordingError, match="x.mcap: not an MCAP file"):
        _messages(tmp_path / "x.mcap")
    (tmp_path / "e.mcap").write_bytes(b"")
    with pytest.raises(RecordingError, match="e.mcap: empty file"):
        _messages(tmp_path / "e.mcap")


def test_truncated_file_keeps_what_came_before(tmp_path):
    path = F.write(tmp_path / "t.mcap", F.make_frames(12), F.Spec(chunk_size=4096))
    whole = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: int(len(whole) * 0.6)])
    scan, msgs = _messages(cut)
    assert scan.damage is not None and "truncated" in scan.damage.describe()
    assert 0 < len(msgs) < 48
    assert scan.messages_lost is None  # the summary went with the end of the file
    assert scan.damage.offset <= int(len(whole) * 0.6)


def test_corrupt_chunk_in_the_middle_is_skipped_and_counted(tmp_path):
    path = F.write(tmp_path / "c.mcap", F.make_frames(12), F.Spec(chunk_size=4096))
    data = bytearray(path.read_bytes())
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        chunks = sorted(
            make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    victim = chunks[len(chunks) // 2]
    mid = victim.chunk_start_offset + victim.chunk_length // 2
    data[mid : mid + 16] = b"\xde\xad\xbe\xef" * 4
    path.write_bytes(bytes(data))
    scan, msgs = _messages(path)
    assert scan.damage is not None
    assert scan.damage.resumed_chunks >= 1  # later chunks are read again from the index
    assert scan.messages_lost and scan.messages_lost > 0
    assert len(msgs) + scan.messages_lost == 48
