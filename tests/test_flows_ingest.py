"""The ingest flow under Prefect (one test server for the session)."""

import pytest

from peduncle.storage import Storage
from tests.recording import factory as F


@pytest.fixture
def trip(tmp_path):
    F.write(tmp_path / "in" / "a.mcap", F.make_frames(2, seed=1))
    F.write(tmp_path / "in" / "b.mcap", F.make_frames(3, seed=2), F.Spec(family="protobuf"))
    (tmp_path / "in" / "c.mcap").write_bytes(b"not mcap")
    return tmp_path


def test_flow_maps_over_recordings_and_reports_failures(trip, prefect_harness):
    from peduncle_flows.ingest import ingest_flow

    store = str(trip / "st")
    summaries = ingest_flow([str(trip / "in")], storage=store, site="giru")
    by = {s["recording"]: s for s in summaries}
    assert by["a"]["status"] == by["b"]["status"] == "ok"
    assert (by["a"]["frames"], by["b"]["frames"]) == (2, 3)
    assert by["c"]["status"] == "failed" and "not an MCAP file" in by["c"]["error"]
    t = Storage(store).read("frames")
    assert t.num_rows == 5 and set(t.column("site").to_pylist()) == {"giru"}
    # a rerun replaces, never duplicates
    ingest_flow([str(trip / "in")], storage=store, site="giru")
    assert Storage(store).read("frames").num_rows == 5


def test_facts_if_missing_reach_the_recordings_that_name_none(tmp_path, prefect_harness):
    # `run field-trip --cultivar` for ROS 1 bags: their cultivar, the others keep their own
    from peduncle_flows.ingest import ingest_flow

    F.write(tmp_path / "in" / "bare.mcap", F.make_frames(2, seed=1), F.Spec(metadata=None))
    F.write(tmp_path / "in" / "named.mcap", F.make_frames(2, seed=2))
    out = ingest_flow(
        [str(tmp_path / "in")],
        storage=str(tmp_path / "st"),
        trip="t1",
        facts_if_missing={"cultivar": "sven", "site": "giru"},
    )
    assert {s["recording"]: s["cultivar"] for s in out} == {"bare": "sven", "named": "ducati"}
    # sweep 13, U4: stored without a date, unsaid (the report listed no date)
    notes = {s["recording"]: " ".join(s["notes"]) for s in out}
    assert "names no date (a ROS 1 bag names none): stored without; give --date" in notes["bare"]
    assert "names no" not in notes["named"]
    frames = Storage(str(tmp_path / "st")).read("frames", columns=["recording", "site", "date"])
    assert {(r["recording"], r["site"], r["date"]) for r in frames.to_pylist()} == {
        ("bare", "giru", None),
        ("named", "giru", "2026-03-02"),  # its metadata names no site either
    }


def test_retry_condition_only_for_io_errors():
    from prefect.states import Completed, Failed

    from peduncle_flows.runners import retry_io

    assert retry_io(None, None, Failed(data=OSError("share gone"))) is True
    assert retry_io(None, None, Failed(data=TimeoutError("slow store"))) is True
    assert retry_io(None, None, Failed(data=ValueError("bad recording"))) is False
    # the input itself is wrong: a retry meets it again
    assert retry_io(None, None, Failed(data=FileNotFoundError("typo'd inbox"))) is False
    assert retry_io(None, None, Failed(data=PermissionError("read-only"))) is False
    assert retry_io(None, None, Completed(data=1)) is False


def test_the_package_never_imports_prefect():
    import subprocess
    import sys

    code = (
        "import sys, peduncle.ingest.recordings, peduncle.ingest.images, peduncle.cli, "
        "peduncle.storage, peduncle.annotations; "
        "sys.exit('prefect' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_masks_of_frames_skipped_as_damaged_are_warned_of(tmp_path, prefect_harness, monkeypatch):
    """Sweep 10, R9 in the ingest flow: the mask of a frame skipped as damaged is named, with
    its frame, not called one that matches no frame."""
    import cv2
    import numpy as np

    import peduncle_flows.ingest as FI
    from tests.reliability import damage as DM

    frames = F.make_frames(3, seed=7)
    msgs = DM.ros2_messages(frames)
    colour = [m for m in msgs if m.topic == F.COLOUR]
    colour[1].fields["data"] = colour[1].fields["data"][:-7]
    DM.write_ros2(tmp_path / "in" / "run1.mcap", msgs, DM.META)
    folder = tmp_path / "ann" / "run1"
    folder.mkdir(parents=True)
    for f in frames:
        cv2.imwrite(str(folder / f"{f.stamp_ns}.png"), np.zeros((24, 32), np.uint8))
    said: list[str] = []

    class Logger:  # the run's logger, as the flow sees it
        def warning(self, fmt: str, *args: object) -> None:
            said.append(fmt % args)

        info = warning

    monkeypatch.setattr(FI, "get_run_logger", Logger)
    [s] = FI.ingest_flow(
        [str(tmp_path / "in")], storage=str(tmp_path / "st"), annotations=str(tmp_path / "ann")
    )
    assert (s["frames"], s["annotations_skipped"], s["annotations_unmatched"]) == (2, 1, 0)
    mask = folder / f"{frames[1].stamp_ns}.png"
    warned = [w for w in said if "annotation mask(s) not used" in w]
    assert len(warned) == 1 and f"{mask} (frame {frames[1].stamp_ns})" in warned[0], said
    assert not any("match no frame" in w for w in said)
