"""Walk 2 of a recording's ingest, per frame: a planned ``Job`` with its two messages -> one
frames row.

Runs on the encoder threads (OpenCV releases the GIL): colour to PNG (compressed colour keeps its
bytes), depth to 16-bit PNG (mm), the frame's annotation mask checked and kept. A frame that does
not encode is a problem and no row; a bad mask is a problem and a row without labels.
"""

from __future__ import annotations

import os
import stat

import cv2
import numpy as np

from ..codecs import CodecError, encode_png
from ..hashing import colour_phash, colour_sha256, pixels_sha256
from ..recording import decode as D
from .plan import Job
from .problems import Problem


def _mask(path: str, width: int, height: int) -> bytes:
    """The PNG bytes of the annotation mask at `path`, once checked against its frame.

    Only a regular file (or a link to one) is read: a FIFO would block the ingest for good
    waiting for a writer, a device could be endless; both are refused from `os.stat`, unopened.
    """
    if not stat.S_ISREG(os.stat(path).st_mode):  # OSError (a dangling link): a labels problem
        raise D.FrameError(f"annotation {path} is not a regular file")
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # swapped for a FIFO since: no hang
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise D.FrameError(f"annotation {path} is not a regular file")
        data = fh.read()
    claimed = D.encoded_size(data)
    if claimed is None or data[:8] != b"\x89PNG\r\n\x1a\n":
        raise D.FrameError(f"annotation {path} is not a PNG image")
    if claimed != (width, height):  # before decoding: a mask is never larger than its frame
        raise D.FrameError(
            f"annotation {path} is {claimed[0]}x{claimed[1]}, the frame {width}x{height}"
        )
    mask = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise D.FrameError(f"annotation {path} is not a readable image")
    if mask.ndim != 2 or mask.dtype != np.uint8:
        raise D.FrameError(f"annotation {path} is not a single-channel 8-bit mask")
    if mask.shape != (height, width):
        raise D.FrameError(
            f"annotation {path} is {mask.shape[1]}x{mask.shape[0]}, the frame {width}x{height}"
        )
    bad = np.setdiff1d(np.unique(mask), [0, 1, 2])
    if bad.size:
        raise D.FrameError(f"annotation {path} has values {bad.tolist()[:5]} besides 0/1/2")
    return data


def encode_frame(job: Job, level: int, max_pixels: int) -> tuple[dict | None, list[Problem]]:
    """Pixels -> one frames row (or None) and the problems met; drops the job's pixels."""
    try:
        return _encode_pixels(job, level, max_pixels)
    finally:
        job.colour = job.depth = None  # the plan keeps its jobs: not their images


def _encode_pixels(job: Job, level: int, max_pixels: int) -> tuple[dict | None, list[Problem]]:
    problems: list[Problem] = []
    try:
        c = job.colour
        if c.compressed:
            fmt, arr = D.compressed_array(c, max_pixels)
            height, width = arr.shape[:2]
            colour_bytes = c.data
            cal = job.calibration
            if cal.width and cal.height and (cal.width, cal.height) != (width, height):
                raise D.FrameError(
                    f"calibration is for {cal.width}x{cal.height} but colour is {width}x{height}"
                )
        else:
            arr = D.colour_array(c, max_pixels)
            height, width = arr.shape[:2]
            colour_bytes, fmt = encode_png(arr, level), "png"
        if (job.depth.width, job.depth.height) != (width, height):
            raise D.FrameError(
                f"colour is {width}x{height} but depth is {job.depth.width}x{job.depth.height}"
            )
        depth, nonfinite, out_of_range = D.depth_mm_counted(job.depth, max_pixels)
        depth_bytes = encode_png(depth, level)
    except (D.FrameError, CodecError) as exc:  # CodecError: the PNG encode failed
        return None, [Problem("frame", str(exc), job.colour_topic, job.stamp_ns)]
    labels = None
    if job.labels_path:
        try:
            labels = _mask(job.labels_path, width, height)
        except (D.FrameError, OSError) as exc:
            problems.append(Problem("labels", str(exc), None, job.stamp_ns))
    cal, pose = job.calibration, job.pose
    row = {
        "stamp_ns": job.stamp_ns,
        "depth_stamp_ns": job.depth_stamp_ns,
        "frame_id": job.frame_id or None,
        "width": width,
        "height": height,
        "fx": cal.fx,
        "fy": cal.fy,
        "cx": cal.cx,
        "cy": cal.cy,
        "distortion_model": cal.distortion_model or None,
        "distortion": list(cal.distortion),
        "colour": colour_bytes,
        "colour_format": fmt,
        "depth": depth_bytes,
        "depth_nonfinite_px": nonfinite,
        "pixels_sha256": pixels_sha256(colour_bytes, depth_bytes),
        "colour_sha256": colour_sha256(arr),
        "colour_phash": colour_phash(arr),
        "labels": labels,
        "pepper_boxes": None,
        "world_frame": pose.world_frame if pose else None,
        "world_from_camera_rotation": pose.rotation.reshape(-1).tolist() if pose else None,
        "world_from_camera_translation": pose.translation.tolist() if pose else None,
        "_out_of_range": out_of_range,  # for the summary; not a column
    }
    return row, problems
