"""Write a simulated field trip: ROS 2 MCAP recordings, annotation masks, ground truth.

Layout of the output directory::

    recordings/<stem>.mcap                 ROS 2 (CDR) messages, zstd chunks, `field_trip` metadata
    annotations/<stem>/<stamp_ns>.png      uint8 annotation masks (0 unlabelled, 1 peduncle, 2 not)
    ground_truth/<stem>.parquet            one row per frame (see docs/simulator.md)
    trip.json                              what was simulated, with which seed

The recordings hold only what the standard messages define: colour (`sensor_msgs/msg/Image`
rgb8, or `sensor_msgs/msg/CompressedImage` jpeg), depth registered to colour (16UC1, mm),
`sensor_msgs/msg/CameraInfo`, and the camera pose on `/tf` (`tf2_msgs/msg/TFMessage`).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap_ros2.writer import Writer as Ros2Writer

from ..config import AnnotationConfig, CameraConfig
from ..geometry import quaternion_from_matrix
from ..recording.msgdefs import MSGDEFS
from . import params as P
from .appearance import VIEWS, parse_appearance
from .generate import SimFrame, recording_rng, simulate_recording, view_camera
from .structure import parse_structure

COLOUR_TOPIC = "/camera/color/image_raw"
COLOUR_COMPRESSED_TOPIC = "/camera/color/image_raw/compressed"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
INFO_TOPIC = "/camera/color/camera_info"
TF_TOPIC = "/tf"
OPTICAL_FRAME = "camera_color_optical_frame"
WORLD_FRAME = "world"
ROBOT = "harvey"


@dataclass(frozen=True)
class TripSpec:
    cultivars: tuple[str, ...] = ("ducati", "mercuno")
    sites: tuple[str, ...] = ("cleveland",)
    recordings: int = 2  # per cultivar
    frames_per_recording: int = 5
    seed: int = 0
    date: str = "2026-03-02"
    trip: str | None = None  # defaults to the date
    colour: str = "raw"  # raw | jpeg
    jpeg_quality: int = 90
    view: str = "closeup"  # closeup | wide (sim/wide.py)
    appearance: str = "auto"  # sim/appearance.py: auto, none, real, all or a comma list
    structure: str = "none"  # sim/structure.py: none, fork, calyx, fork,calyx or all (opt-in)

    def __post_init__(self) -> None:
        for c in self.cultivars:
            P.cultivar(c)
        for s in self.sites:
            P.site(s)
        if self.recordings < 1 or self.frames_per_recording < 1:
            raise ValueError("recordings and frames_per_recording must be >= 1")
        if self.colour not in ("raw", "jpeg"):
            raise ValueError(f"colour must be 'raw' or 'jpeg', got {self.colour!r}")
        if self.view not in VIEWS:
            raise ValueError(f"view must be one of {', '.join(VIEWS)}, got {self.view!r}")
        parse_appearance(self.appearance, self.view)  # raises on an unknown effect
        parse_structure(self.structure)  # raises on an unknown part
        datetime.strptime(self.date, "%Y-%m-%d")

    @property
    def is_default_view(self) -> bool:
        """Close-ups with their default look: what trips were before views existed."""
        return self.view == "closeup" and self.appearance == "auto"

    @property
    def is_default_plant(self) -> bool:
        """Neither the node's fork nor the 3D calyx: the plant trips had before they existed."""
        return parse_structure(self.structure).plain

    def metadata(self) -> dict[str, str]:
        """What a recording's `field_trip` metadata adds to the trip facts: view and appearance,
        and the plant's structure, each only where not the default."""
        extra = {}
        if not self.is_default_view:
            look = parse_appearance(self.appearance, self.view)
            extra.update(view=self.view, appearance=look.describe())
        if not self.is_default_plant:
            extra["structure"] = parse_structure(self.structure).describe()
        return extra

    def as_dict(self) -> dict:
        """The spec as trip.json holds it (view and appearance, and structure, only where not
        the default, so a default close-up trip's trip.json is as before)."""
        d = asdict(self)
        if self.is_default_view:
            del d["view"], d["appearance"]
        else:
            d["appearance"] = parse_appearance(self.appearance, self.view).describe()
        if self.is_default_plant:
            del d["structure"]
        else:
            d["structure"] = parse_structure(self.structure).describe()
        return d

    @property
    def trip_name(self) -> str:
        return self.trip or self.date


@dataclass
class TripSummary:
    out: str
    recordings: list[str] = field(default_factory=list)
    frames: int = 0


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _header(ns: int) -> dict:
    return {"stamp": _stamp(ns), "frame_id": OPTICAL_FRAME}


def camera_info_msg(k: CameraConfig, ns: int) -> dict:
    return {
        "header": _header(ns),
        "height": k.height,
        "width": k.width,
        "distortion_model": "plumb_bob",
        "d": [0.0] * 5,
        "k": list(k.k),
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def image_msg(array: np.ndarray, encoding: str, ns: int) -> dict:
    h, w = array.shape[:2]
    data = np.ascontiguousarray(array)
    if data.dtype == np.uint16:
        data = data.astype("<u2")  # is_bigendian = 0
    return {
        "header": _header(ns),
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": data.strides[0],
        "data": data.tobytes(),
    }


def tf_msg(rotation: np.ndarray, position: np.ndarray, ns: int) -> dict:
    qx, qy, qz, qw = quaternion_from_matrix(rotation)
    return {
        "transforms": [
            {
                "header": {"stamp": _stamp(ns), "frame_id": WORLD_FRAME},
                "child_frame_id": OPTICAL_FRAME,
                "transform": {
                    "translation": dict(zip("xyz", map(float, position), strict=True)),
                    "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
                },
            }
        ]
    }


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it into place only if the block succeeds."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def png_bytes(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def recording_stem(cultivar: str, site: str, spec: TripSpec, index: int) -> str:
    return f"{cultivar}_{site}_{spec.trip_name}_r{index:02d}"


def _trip_start_ns(spec: TripSpec, recording: int) -> int:
    day = datetime.strptime(spec.date, "%Y-%m-%d").replace(hour=8, tzinfo=UTC)
    return int(day.timestamp()) * 1_000_000_000 + recording * 15 * 60 * 1_000_000_000


def write_recording(
    out: Path,
    cultivar: str,
    site: str,
    index: int,
    spec: TripSpec,
    camera: CameraConfig = CameraConfig(),
    annotation: AnnotationConfig = AnnotationConfig(),
    on_frame: Callable[[SimFrame], None] | None = None,
) -> tuple[str, int]:
    """Simulate and write one recording with its annotations and ground truth; returns (stem, frames)."""
    stem = recording_stem(cultivar, site, spec, index)
    camera = view_camera(spec.view, camera)
    look = parse_appearance(spec.appearance, spec.view)
    timing = recording_rng(spec.seed, cultivar, site, 1000 + index)  # stamps: separate stream
    ns = _trip_start_ns(spec, index) + int(timing.integers(0, 60_000_000_000))
    gt_rows = []
    mcap_path = out / "recordings" / f"{stem}.mcap"
    with atomic_path(mcap_path) as tmp, open(tmp, "wb") as fh:
        writer = Ros2Writer(fh)
        schemas = {name: writer.register_msgdef(name, text) for name, text in MSGDEFS.items()}
        writer.add_metadata(
            "field_trip",
            {
                "cultivar": cultivar,
                "site": site,
                "date": spec.date,
                "trip": spec.trip_name,
                "robot": ROBOT,
                "recording": stem,
                "source": "peduncle synthetic greenhouse",
                "seed": str(spec.seed),
                **spec.metadata(),
            },
        )
        for frame in simulate_recording(
            spec.seed,
            cultivar,
            site,
            index,
            spec.frames_per_recording,
            camera,
            annotation,
            spec.view,
            look,
            spec.structure,
        ):
            ns += int(timing.uniform(0.25, 0.4) * 1e9)  # a camera at ~3 Hz
            depth_ns = ns + int(timing.integers(0, 3_000_000))  # depth is stamped a few ms apart
            latency = int(timing.integers(4_000_000, 15_000_000))
            r = frame.rendered
            if spec.colour == "jpeg":
                ok, buf = cv2.imencode(
                    ".jpg",
                    cv2.cvtColor(r.colour, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, spec.jpeg_quality],
                )
                msg = {"header": _header(ns), "format": "jpeg", "data": buf.tobytes()}
                writer.write_message(
                    COLOUR_COMPRESSED_TOPIC,
                    schemas["sensor_msgs/msg/CompressedImage"],
                    msg,
                    ns + latency,
                )
            else:
                writer.write_message(
                    COLOUR_TOPIC,
                    schemas["sensor_msgs/msg/Image"],
                    image_msg(r.colour, "rgb8", ns),
                    ns + latency,
                )
            writer.write_message(
                DEPTH_TOPIC,
                schemas["sensor_msgs/msg/Image"],
                image_msg(r.depth_mm, "16UC1", depth_ns),
                depth_ns + latency + 1_000_000,
            )
            writer.write_message(
                INFO_TOPIC,
                schemas["sensor_msgs/msg/CameraInfo"],
                camera_info_msg(camera, ns),
                ns + latency,
            )
            cam = frame.scene.camera
            writer.write_message(
                TF_TOPIC,
                schemas["tf2_msgs/msg/TFMessage"],
                tf_msg(cam.rotation, cam.position, ns),
                ns + latency,
            )

            ann_path = out / "annotations" / stem / f"{ns}.png"
            with atomic_path(ann_path) as tmp_png:
                tmp_png.write_bytes(png_bytes(frame.annotation))
            gt = frame.ground_truth()
            gt.update(
                recording=stem,
                stamp_ns=ns,
                cultivar=cultivar,
                site=site,
                parts_png=png_bytes(r.parts),
                instances_png=png_bytes(r.instances),
            )
            gt_rows.append(gt)
            if on_frame:
                on_frame(frame)
        writer.finish()
    with atomic_path(out / "ground_truth" / f"{stem}.parquet") as tmp:
        pq.write_table(pa.Table.from_pylist(gt_rows), tmp)
    return stem, len(gt_rows)


TRIP_PARTS = ("recordings", "annotations", "ground_truth")  # what write_trip writes, and trip.json


def _check_out(out: Path, spec: TripSpec, overwrite: bool) -> None:
    held = [out / d for d in TRIP_PARTS if (out / d).is_dir() and any((out / d).iterdir())]
    meta = out / "trip.json"
    if meta.is_file():
        try:
            wanted = json.loads(json.dumps(spec.as_dict()))  # tuples as trip.json holds them
            same = json.loads(meta.read_text()).get("spec") == wanted
        except (OSError, ValueError):
            same = False
    else:
        same = not held
    if same:
        return
    if not overwrite:
        raise ValueError(
            f"{out} already holds another simulated trip ({meta if meta.is_file() else held[0]}): "
            "its files would stay beside the new ones; give an empty folder, or --overwrite"
        )
    for d in held:
        shutil.rmtree(d)
    meta.unlink(missing_ok=True)


def write_trip(
    out: str | Path,
    spec: TripSpec,
    camera: CameraConfig = CameraConfig(),
    annotation: AnnotationConfig = AnnotationConfig(),
    on_frame: Callable[[SimFrame], None] | None = None,
    overwrite: bool = False,
) -> TripSummary:
    """Simulate every recording of a trip: `spec.recordings` per cultivar, sites taken in turn.

    `out` must be empty, missing, or hold the same trip (the same spec: its files are written
    again, byte for byte); a folder holding another trip is refused (its recordings would stay
    beside the new ones, and an inbox run would ingest both) unless `overwrite` empties the
    simulator's folders first."""
    out = Path(out)
    _check_out(out, spec, overwrite)
    camera = view_camera(spec.view, camera)
    summary = TripSummary(out=str(out))
    for cultivar in spec.cultivars:
        for i in range(spec.recordings):
            site = spec.sites[i % len(spec.sites)]
            stem, n = write_recording(out, cultivar, site, i, spec, camera, annotation, on_frame)
            summary.recordings.append(stem)
            summary.frames += n
    with atomic_path(out / "trip.json") as tmp:
        tmp.write_text(
            json.dumps(
                {"spec": spec.as_dict(), "camera": asdict(camera), **asdict(summary)}, indent=2
            )
        )
    return summary
