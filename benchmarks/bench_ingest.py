"""Ingest speed: 640x480 raw RGB + 16UC1 depth (zstd chunks) end to end into Parquet.

Beside it, in the same run and on the same recording, the time to merely read and decode the
messages (the MCAP walk with the ROS 2 decoder, pixels to numpy): the floor ingest sits on.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from .common import Record, timed

FRAMES_FULL = 120
FRAMES_QUICK = 24


def write_bench_recording(path: Path, frames: int, seed: int = 5) -> int:
    """A recording of `frames` simulated 640x480 frames (a few scenes repeated) at 30 Hz."""
    from mcap_ros2.writer import Writer

    from peduncle.config import CameraConfig
    from peduncle.recording.msgdefs import MSGDEFS
    from peduncle.sim.generate import simulate_recording
    from peduncle.sim.trip import camera_info_msg, image_msg

    cam = CameraConfig()
    scenes = [
        (f.rendered.colour, f.rendered.depth_mm)
        for f in simulate_recording(seed, "ducati", "cleveland", 0, 3)
    ]
    ns = 1_700_000_000_000_000_000
    with open(path, "wb") as fh:
        w = Writer(fh)  # zstd chunks, 1 MiB: the ROS 2 writer's defaults
        s = {k: w.register_msgdef(k, v) for k, v in MSGDEFS.items()}
        w.add_metadata(
            "field_trip",
            {"cultivar": "ducati", "site": "cleveland", "trip": "bench", "date": "2026-03-02"},
        )
        for i in range(frames):
            colour, depth = scenes[i % len(scenes)]
            t = ns + i * 33_333_333
            w.write_message(
                "/camera/color/camera_info",
                s["sensor_msgs/msg/CameraInfo"],
                camera_info_msg(cam, t),
                t,
            )
            w.write_message(
                "/camera/color/image_raw",
                s["sensor_msgs/msg/Image"],
                image_msg(colour, "rgb8", t),
                t,
            )
            w.write_message(
                "/camera/aligned_depth_to_color/image_raw",
                s["sensor_msgs/msg/Image"],
                image_msg(depth, "16UC1", t + 2_000_000),
                t + 2_000_000,
            )
        w.finish()
    return path.stat().st_size


def read_and_decode(path: Path) -> int:
    """The floor: walk the file, decode every image message, view its pixels as arrays."""
    from peduncle.recording import decode as D
    from peduncle.recording.reader import Decoders, Scan, walk

    decoders = Decoders()
    n = 0
    for channel, schema, message in walk(str(path), Scan(str(path))):
        if channel.schema_name != "sensor_msgs/msg/Image":
            continue
        img = D.image_msg(decoders.decoder(channel, schema)(message.data), compressed=False)
        arr = D.colour_array(img) if D.image_kind(img) == "colour" else D.depth_mm(img)[0]
        n += int(arr.shape[0] > 0)
    return n


def run(quick: bool = False) -> list[Record]:
    from peduncle.ingest.recordings import IngestOptions, ingest_recording
    from peduncle.storage import Storage

    frames = FRAMES_QUICK if quick else FRAMES_FULL
    repeats = 2 if quick else 3
    work = Path(tempfile.mkdtemp(prefix="bench-ingest-"))
    try:
        rec = work / "bench.mcap"
        # written by a child process: the timed process holds only what an ingest run holds
        subprocess.run(
            [
                sys.executable,
                "-c",
                "import sys; from peduncle_benchmarks.bench_ingest import "
                "write_bench_recording as w; w(__import__('pathlib').Path(sys.argv[1]), "
                "int(sys.argv[2]))",
                str(rec),
                str(frames),
            ],
            check=True,
            cwd=Path(__file__).resolve().parent.parent,
        )
        size = rec.stat().st_size
        raw_mb = frames * 640 * 480 * 5 / 1e6  # rgb8 + 16UC1 pixels
        storage = Storage(str(work / "storage"))
        summary = {}

        def ingest() -> None:
            summary["s"] = ingest_recording(rec, storage, IngestOptions())

        t_ingest, spread_ingest = timed(ingest, repeats=repeats)
        t_read, spread_read = timed(lambda: read_and_decode(rec), repeats=repeats)
        assert summary["s"].frames == frames, summary["s"]
        parquet_mb = sum(p.stat().st_size for p in (work / "storage").rglob("*.parquet")) / 1e6
        notes = {
            "frames": frames,
            "file_mb": size / 1e6,
            "pixels_mb": raw_mb,
            "parquet_mb": parquet_mb,
            "target_frames_per_s": 50,
            "mb_per_s_is": "recording file MB per second",
            "threads": IngestOptions().threads,
        }
        return [
            Record(
                "ingest.frames_per_s",
                frames / t_ingest,
                "frames/s",
                baseline=frames / t_read,
                baseline_name="read+decode frames/s",
                spread=spread_ingest,
                runs=repeats,
                notes=notes,
            ),
            Record(
                "ingest.mb_per_s",
                size / 1e6 / t_ingest,
                "MB/s",
                baseline=size / 1e6 / t_read,
                baseline_name="read+decode MB/s",
                spread=spread_ingest,
                runs=repeats,
                notes={"read_decode_spread": spread_read, **notes},
            ),
        ]
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    for r in run(quick=True):
        print(r)
