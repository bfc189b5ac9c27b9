"""Looking at results: one MCAP per trip and model that Foxglove opens, and PLY files per RoI.

Topics (Foxglove schemas, protobuf), every message stamped (and logged) at the frame's colour
stamp (images, whose stamp is 0, one second apart in name order), in the camera's frame id as recorded (`frames.frame_id`; `camera_color_optical_frame`
when the frame has none):

- `/camera/color/compressed` (`foxglove.CompressedImage`): the frame's colour as recorded;
- `/camera/color/calibration` (`foxglove.CameraCalibration`): the frame's stored calibration
  (K, P = [K | 0], D and its model as recorded), so the Image panel can draw 3D topics and the
  3D panel the camera; absent for frames without intrinsics;
- `/tf` (`foxglove.FrameTransform`): world <- camera per frame, from the transform ingest stored,
  so the 3D panel shows the scene in the world frame (upright); absent without one;
- `/peduncle/annotations` (`foxglove.ImageAnnotations`): per RoI its box (orange: the target
  pepper's, blue: others') and a label, the final cluster's outline (the convex hull of its
  points' pixels, green) and the cutting pose's arrow projected into the image (green; grey for
  the old heuristic's);
- `/peduncle/points` (`foxglove.PointCloud`): the final clusters, camera frame;
- `/peduncle/pose` (`foxglove.SceneUpdate`): an arrow along the detected peduncle axis at the
  cutting pose, and a grey one for the old heuristic, camera frame.

A metadata record `peduncle_export` names the trip, the model and the version(s) whose
detections these are (`export_metadata`).

Image coordinates follow Foxglove (origin at the top-left corner of the top-left pixel, so a
pixel's centre is at +0.5); projection is the pinhole model the points were back-projected with
(`geometry.backproject`, no distortion), so an arrow's foot lands on the cluster's own pixels.

Written recording by recording and frame by frame: colour images are streamed from `frames` one
row group (16 frames) at a time, points a recording at a time (build writes them as one row
group) keeping only the final clusters, so memory does not grow with the trip. The layout for these
topics (an Image panel with the annotations, a 3D panel in the world frame) is `layout_path()`.
"""

from __future__ import annotations

from collections.abc import Iterator
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.fs as pafs
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CircleAnnotation_pb2 import CircleAnnotation
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose as FgPose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.writer import Writer

from .datasets import CAMERA_COLUMNS, DETECTIONS, FRAMES, POINTS, POSE_COLUMNS, ROIS
from .detect import part_key
from .geometry import Intrinsics, quaternion_from_matrix
from .hashing import sha256_text
from .pose import tool_frame, world_transform
from .report.tables import versions_cell
from .storage import DatasetError, Storage

FRAME_ID = "camera_color_optical_frame"  # for frames that recorded none
LAYOUT = "foxglove_layout.json"

IMAGE_TOPIC = "/camera/color/compressed"
CALIBRATION_TOPIC = "/camera/color/calibration"
TF_TOPIC = "/tf"
ANNOTATIONS_TOPIC = "/peduncle/annotations"
POINTS_TOPIC = "/peduncle/points"
POSE_TOPIC = "/peduncle/pose"

ARROW_M = 0.04  # the 3D arrow's length (shaft 0.03 + head 0.01); the 2D one is its projection
POSE_COLOUR = Color(r=0.1, g=0.9, b=0.2, a=1.0)
HEURISTIC_COLOUR = Color(r=0.6, g=0.6, b=0.6, a=0.8)
TARGET_COLOUR = Color(r=1.0, g=0.6, b=0.0, a=1.0)
OTHER_COLOUR = Color(r=0.2, g=0.6, b=1.0, a=1.0)
CLUSTER_FILL = Color(r=0.1, g=0.9, b=0.2, a=0.3)
LABEL_BACKGROUND = Color(r=0.0, g=0.0, b=0.0, a=0.6)

# what the export needs of each dataset (no scores, counts, features or crops)
_DETECTION_COLUMNS = [
    "stamp_ns",
    "pepper_index",
    "is_target",
    "cluster_size",
    "point_stage",
    "pose_position",
    "pose_axis",
    "heuristic_position",
    "heuristic_axis",
]
_FRAME_COLUMNS = [
    "recording",
    "stamp_ns",
    "frame_id",
    *CAMERA_COLUMNS,
    *POSE_COLUMNS,
]
Cluster = tuple[np.ndarray, np.ndarray]  # a final cluster: xyz (camera frame), pixels (row, col)
_BATCH_ROWS = 16  # rows decoded at a time within a row group


def layout_path() -> Path:
    """The Foxglove layout for the export's topics (import it in Foxglove: Layouts > Import)."""
    return Path(str(resources.files("peduncle.data") / LAYOUT))


def _stamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _arrow_pose(position, axis) -> FgPose:
    """Foxglove arrows point along their +x: the tool frame's x is the peduncle axis."""
    q = tool_frame(np.asarray(position), np.asarray(axis)).quaternion
    return FgPose(
        position=Vector3(x=position[0], y=position[1], z=position[2]),
        orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def point_cloud(xyz: np.ndarray, ns: int, frame_id: str = FRAME_ID) -> PointCloud:
    fields = [
        PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32)
        for i, n in enumerate("xyz")
    ]
    return PointCloud(
        timestamp=_stamp(ns),
        frame_id=frame_id,
        pose=FgPose(orientation=Quaternion(w=1.0)),
        point_stride=12,
        fields=fields,
        data=np.asarray(xyz, "<f4").tobytes(),
    )


def camera_calibration(frame: dict, frame_id: str) -> CameraCalibration | None:
    """The frame's stored calibration; None without intrinsics (colour-only images)."""
    if not all(frame.get(c) for c in ("fx", "fy")):
        return None
    fx, fy, cx, cy = (float(frame[c]) for c in ("fx", "fy", "cx", "cy"))
    return CameraCalibration(
        timestamp=_stamp(frame["stamp_ns"]),
        frame_id=frame_id,
        width=frame["width"],
        height=frame["height"],
        distortion_model=frame.get("distortion_model") or "",
        D=list(frame.get("distortion") or []),
        K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


def frame_transform(frame: dict, frame_id: str) -> FrameTransform | None:
    """World <- camera of the frame as ingest stored it; None when the recording had none."""
    world = world_transform(frame)
    if world is None:
        return None
    t, q = world.translation, quaternion_from_matrix(world.rotation)
    return FrameTransform(
        timestamp=_stamp(frame["stamp_ns"]),
        parent_frame_id=world.world_frame,
        child_frame_id=frame_id,
        translation=Vector3(x=t[0], y=t[1], z=t[2]),
        rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def project(xyz: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Image coordinates (n, 2) of camera-frame points in Foxglove's convention (pixel centres
    at +0.5); NaN for points at or behind the camera."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    z = xyz[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.column_stack([k.fx * xyz[:, 0] / z + k.cx, k.fy * xyz[:, 1] / z + k.cy]) + 0.5
    uv[z <= 0] = np.nan
    return uv


def _p2(uv) -> Point2:
    return Point2(x=float(uv[0]), y=float(uv[1]))


def arrow_segments(position, axis, k: Intrinsics) -> list[Point2] | None:
    """A LINE_LIST of the pose's 3D arrow projected: shaft, then the head's two strokes; None
    when an end is behind the camera."""
    base = np.asarray(position, np.float64)
    base_uv, tip_uv = project(np.stack([base, base + ARROW_M * np.asarray(axis)]), k)
    if not (np.all(np.isfinite(base_uv)) and np.all(np.isfinite(tip_uv))):
        return None
    d = tip_uv - base_uv
    n = float(np.linalg.norm(d))
    if n < 1e-6:  # the axis points at the camera: only the foot (a circle) shows it
        return None
    back, head = -d / n, max(0.25 * n, 4.0)
    segs = [base_uv, tip_uv]
    for a in (np.radians(25), -np.radians(25)):
        c, s = np.cos(a), np.sin(a)
        segs += [
            tip_uv,
            tip_uv + head * np.array([c * back[0] - s * back[1], s * back[0] + c * back[1]]),
        ]
    return [_p2(p) for p in segs]


def cluster_outline(pixel_rc: np.ndarray) -> list[Point2]:
    """The convex hull of the cluster's pixels (row, col), as a closed polygon through the
    pixels' centres."""
    cols_rows = np.ascontiguousarray(np.asarray(pixel_rc, np.float32)[:, ::-1])
    hull = cv2.convexHull(cols_rows).reshape(-1, 2)
    return [_p2(p + 0.5) for p in hull]


def image_annotations(
    ns: int,
    dets: list[dict],
    boxes: dict[int, dict],
    clusters: dict[int, Cluster],
    k: Intrinsics | None,
) -> ImageAnnotations:
    """One frame's overlay: RoI boxes with labels, clusters' outlines, projected pose arrows."""
    ts = _stamp(ns)
    points, circles, texts = [], [], []
    for d in sorted(dets, key=lambda d: d["pepper_index"]):
        i = d["pepper_index"]
        colour = TARGET_COLOUR if d["is_target"] else OTHER_COLOUR
        box = boxes.get(i)
        if box is not None:  # half-open pixel box: its edges are pixel borders
            x0, y0, x1, y1 = (float(box[c]) for c in ("x0", "y0", "x1", "y1"))
            corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
            points.append(
                PointsAnnotation(
                    timestamp=ts,
                    type=PointsAnnotation.LINE_LOOP,
                    points=[_p2(c) for c in corners],
                    outline_color=colour,
                    thickness=2.0,
                )
            )
            found = f"{d['cluster_size']} pts" if d["pose_position"] is not None else "no pose"
            texts.append(
                TextAnnotation(
                    timestamp=ts,
                    position=Point2(x=x0 + 2.0, y=y0 - 4.0 if y0 >= 18 else y0 + 16.0),
                    text=f"{i}{' target' if d['is_target'] else ''}: {found}",
                    font_size=14.0,
                    text_color=colour,
                    background_color=LABEL_BACKGROUND,
                )
            )
        cluster = clusters.get(i)
        if cluster is not None and len(cluster[1]):
            points.append(
                PointsAnnotation(
                    timestamp=ts,
                    type=PointsAnnotation.LINE_LOOP,
                    points=cluster_outline(cluster[1]),
                    outline_color=POSE_COLOUR,
                    fill_color=CLUSTER_FILL,
                    thickness=1.0,
                )
            )
        if k is None:
            continue
        for prefix, c in (("heuristic", HEURISTIC_COLOUR), ("pose", POSE_COLOUR)):
            if d[f"{prefix}_position"] is None:
                continue
            foot = project(d[f"{prefix}_position"], k)[0]
            if not np.all(np.isfinite(foot)):
                continue
            circles.append(
                CircleAnnotation(
                    timestamp=ts, position=_p2(foot), diameter=6.0, thickness=2.0, outline_color=c
                )
            )
            segs = arrow_segments(d[f"{prefix}_position"], d[f"{prefix}_axis"], k)
            if segs:
                points.append(
                    PointsAnnotation(
                        timestamp=ts,
                        type=PointsAnnotation.LINE_LIST,
                        points=segs,
                        outline_color=c,
                        thickness=2.0,
                    )
                )
    return ImageAnnotations(timestamp=ts, circles=circles, points=points, texts=texts)


def scene_update(ns: int, dets: list[dict], frame_id: str) -> SceneUpdate:
    entities = []
    for d in dets:
        for prefix, colour in (("pose", POSE_COLOUR), ("heuristic", HEURISTIC_COLOUR)):
            if d[f"{prefix}_position"] is not None:
                arrow = ArrowPrimitive(
                    pose=_arrow_pose(d[f"{prefix}_position"], d[f"{prefix}_axis"]),
                    shaft_length=0.03,
                    shaft_diameter=0.003,
                    head_length=0.01,
                    head_diameter=0.008,
                    color=colour,
                )
                entities.append(
                    SceneEntity(
                        timestamp=_stamp(ns),
                        frame_id=frame_id,
                        id=f"{prefix}-{d['pepper_index']}",
                        arrows=[arrow],
                    )
                )
    return SceneUpdate(entities=entities)


def mcap_path(storage: Storage, trip: str, model: str) -> str:
    """Where a trip's MCAP of one model's detections goes: ``exports/<trip>/<model>.mcap``."""
    return storage.export_path(trip, f"{model}.mcap")


def ply_folder(storage: Storage, trip: str, model: str) -> str:
    """Where a trip's PLY files of one model's clusters go: ``exports/<trip>/<model>-ply/``."""
    return storage.export_path(trip, f"{model}-ply")


def _stream(
    storage: Storage, name: str, columns: list[str], key: str, rows, what: str
) -> Iterator[dict]:
    """Rows of a dataset's part `key` one Parquet row group at a time (ingest writes 16 frames
    to a group), `rows` the rows (file columns). A scanner
    over a whole part would pre-buffer every row group of it, or with pre-buffering off still
    hold several (measured: a 256 MiB part of 8 groups peaked at 352 and 128 MiB, one group at a
    time at 64)."""
    opts = ds.ParquetFragmentScanOptions(pre_buffer=False, page_checksum_verification=True)
    try:
        for fragment in storage.dataset(name, storage.key_files(name, key)).get_fragments():
            for group in fragment.split_by_row_group(rows):  # statistics skip groups
                for batch in group.to_batches(
                    columns=columns,
                    filter=rows,
                    batch_size=_BATCH_ROWS,
                    batch_readahead=0,
                    fragment_scan_options=opts,
                ):
                    yield from batch.to_pylist()
    except (pa.ArrowException, OSError) as exc:
        raise DatasetError(f"dataset {name}: reading {what}: {exc}") from exc


def _clusters(
    storage: Storage, key: str, rec: str, dets: list[dict]
) -> dict[int, dict[int, Cluster]]:
    """Per stamp and pepper the final cluster of a recording's detections."""
    stages = {(d["stamp_ns"], d["pepper_index"]): d["point_stage"] for d in dets}
    out = {}
    cols = ["stamp_ns", "pepper_index", "xyz", "pixel_row", "pixel_col"]
    rows = pc.field("recording_sha256") == key
    for p in _stream(storage, POINTS, cols, key, rows, f"points of {rec}"):
        k = (p["stamp_ns"], p["pepper_index"])
        if stages.get(k) is None:
            continue
        keep = np.asarray(stages[k]) == 5
        if 3 * len(keep) != len(p["xyz"]):
            raise ValueError(
                f"detections of {rec} at stamp {k[0]} pepper {k[1]}: point_stage has "
                f"{len(keep)} values but the points row has {len(p['xyz']) // 3} points"
            )
        xyz = np.asarray(p["xyz"], np.float32).reshape(-1, 3)[keep]
        rc = np.column_stack([np.asarray(p["pixel_row"]), np.asarray(p["pixel_col"])])[keep]
        out.setdefault(k[0], {})[k[1]] = (xyz, rc)
    return out


def _export_recording(
    storage: Storage, writer: Writer, model: str, key: str, rec: str, offset_ns: int = 0
) -> int:
    """Write one recording's frames with detections, each at its stamp + `offset_ns`; returns
    how many."""
    # each part read alone (by filter, every part's footer would be opened for each recording)
    dets = storage.read_key(DETECTIONS, part_key(key, model), _DETECTION_COLUMNS).to_pylist()
    boxes: dict[int, dict[int, dict]] = {}
    for r in storage.read_key(ROIS, key, ["stamp_ns", "pepper_index", "roi_box"]).to_pylist():
        boxes.setdefault(r["stamp_ns"], {})[r["pepper_index"]] = r["roi_box"]
    clusters = _clusters(storage, key, rec, dets)
    by_frame: dict[int, list[dict]] = {}
    for d in dets:
        d.pop("point_stage")  # the clusters hold what the export needs of it
        by_frame.setdefault(d["stamp_ns"], []).append(d)
    stamps = sorted(by_frame)
    meta = {f["stamp_ns"]: f for f in storage.read_key(FRAMES, key, _FRAME_COLUMNS).to_pylist()}
    images = _stream(
        storage,
        FRAMES,
        ["stamp_ns", "colour", "colour_format"],
        key,
        pc.field("stamp_ns").isin([ns for ns in stamps if ns in meta]),
        f"colour images of {rec}",
    )
    pending: dict[int, dict] = {}  # images read ahead (only if a part is not in stamp order)
    for ns in stamps:
        frame = meta.get(ns)
        while frame is not None and ns not in pending:
            row = next(images, None)
            if row is None:
                break
            pending[row["stamp_ns"]] = row
        image = pending.pop(ns, None)
        write_frame(
            writer,
            ns + offset_ns,
            by_frame[ns],
            frame,
            image,
            boxes.get(ns, {}),
            clusters.get(ns, {}),
        )
    return len(stamps)


def write_frame(
    writer: Writer,
    ns: int,
    dets: list[dict],
    frame: dict | None,
    image: dict | None,
    boxes: dict[int, dict],
    clusters: dict[int, Cluster],
) -> None:
    """All topics of one frame, at its colour stamp; `boxes` and `clusters` by pepper index."""
    frame_id = (frame or {}).get("frame_id") or FRAME_ID

    def write(topic: str, message) -> None:
        writer.write_message(topic, message, log_time=ns, publish_time=ns)

    if frame is not None:
        calibration = camera_calibration(frame, frame_id)
        if calibration is not None:
            write(CALIBRATION_TOPIC, calibration)
        transform = frame_transform(frame, frame_id)
        if transform is not None:
            write(TF_TOPIC, transform)
    if image is not None:
        write(
            IMAGE_TOPIC,
            CompressedImage(
                timestamp=_stamp(ns),
                frame_id=frame_id,
                data=image["colour"],
                format=image["colour_format"],
            ),
        )
        k = None
        if frame is not None and all(frame.get(c) for c in ("fx", "fy")):
            k = Intrinsics(frame["fx"], frame["fy"], frame["cx"], frame["cy"])
        write(ANNOTATIONS_TOPIC, image_annotations(ns, dets, boxes, clusters, k))
    xyz = (
        np.concatenate([c[0] for c in clusters.values()])
        if clusters
        else np.zeros((0, 3), np.float32)
    )
    write(POINTS_TOPIC, point_cloud(xyz, ns, frame_id))
    write(POSE_TOPIC, scene_update(ns, dets, frame_id))


def remove_exports(storage: Storage, trip: str) -> list[str]:
    """Delete every file under ``exports/<trip>/`` (a trip retired: its recordings are in other
    trips now); the files removed."""
    removed, folders = [], [storage.export_path(trip)]
    while folders:
        for info in storage.list_dir(folders.pop()):
            if info.type == pafs.FileType.Directory:
                folders.append(info.path)
            elif info.type == pafs.FileType.File:
                storage.delete_file(info.path)
                removed.append(storage.location(info.path))
    return sorted(removed)


# the MCAP metadata record saying what an export shows: which detections of which model version
EXPORT_METADATA = "peduncle_export"


def export_metadata(trip: str, model: str, detections: list[dict]) -> dict[str, str]:
    """trip, model, model_version (its versions, "v1: ducati; v2: mercuno" when the trip's
    cultivars were detected with several, after `run reprocess-cultivar`)."""
    by: dict[str, set[str]] = {}
    for d in detections:
        by.setdefault(d["model_version"], set()).add(d["cultivar"])
    versions = (
        next(iter(by))
        if len(by) == 1
        else versions_cell({v: sorted(c) for v, c in sorted(by.items())})
    )
    return {"trip": trip, "model": model, "model_version": versions}


def export_trip(storage: Storage, trip: str, model: str) -> tuple[str, int]:
    """Write the detections of `model` on `trip` as an MCAP (`mcap_path`); returns where it is
    (as `Storage.location` names it) and the frames written."""
    sel = (pc.field("trip") == trip) & (pc.field("model") == model)
    index = storage.read(
        DETECTIONS,
        columns=["recording", "recording_sha256", "stamp_ns", "cultivar", "model_version"],
        filter=sel,
    ).to_pylist()
    if not index:
        raise ValueError(
            f"no detections of model {model} on trip {trip} in {storage.location(storage.base)}"
        )
    first: dict[str, tuple[int, str]] = {}
    for r in index:  # recordings in time order, so the MCAP is (nearly) in log-time order
        key = r["recording_sha256"]
        first[key] = min(
            first.get(key, (r["stamp_ns"], r["recording"])), (r["stamp_ns"], r["recording"])
        )
    n = slot = 0
    with storage.atomic_write(mcap_path(storage, trip, model)) as fh:
        writer = Writer(fh)
        writer.add_metadata(EXPORT_METADATA, export_metadata(trip, model, index))
        for key, (stamp, rec) in sorted(first.items(), key=lambda kv: kv[1]):
            offset = 0
            if stamp == 0:  # an image: at 0 every one, Foxglove showed them all at once
                offset, slot = slot * 1_000_000_000, slot + 1
            n += _export_recording(storage, writer, model, key, rec, offset)
        writer.finish()
    return storage.location(mcap_path(storage, trip, model)), n


def ply_bytes(xyz: np.ndarray) -> bytes:
    """A binary little-endian PLY of points (for any point-cloud viewer)."""
    xyz = np.asarray(xyz, "<f4").reshape(-1, 3)
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(xyz)}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    ).encode()
    return header + xyz.tobytes()


PLY_NAME_CHARS = 100  # of the recording's name in a PLY's: file names stop at 255 bytes


def ply_name(recording: str, stamp_ns: int, pepper_index: int) -> str:
    """``<recording>_<stamp_ns>_<pepper index>.ply``, a long name cut and made unique by a hash."""
    if len(recording.encode()) > PLY_NAME_CHARS:
        cut = recording.encode()[: PLY_NAME_CHARS - 13].decode(errors="ignore")
        recording = f"{cut}-{sha256_text(recording, 12)}"
    return f"{recording}_{stamp_ns}_{pepper_index}.ply"


def export_ply(storage: Storage, trip: str, model: str) -> tuple[str, int]:
    """One PLY of the final cluster per RoI with one (in `ply_folder`); returns where they are
    and the files written."""
    sel = (pc.field("trip") == trip) & (pc.field("model") == model)
    dets = storage.read(
        DETECTIONS, columns=["recording", "stamp_ns", "pepper_index", "point_stage"], filter=sel
    ).to_pylist()
    points = {
        (p["recording"], p["stamp_ns"], p["pepper_index"]): p["xyz"]
        for p in storage.read(
            POINTS,
            columns=["recording", "stamp_ns", "pepper_index", "xyz"],
            filter=pc.field("trip") == trip,
        ).to_pylist()
    }
    directory = ply_folder(storage, trip, model)
    written = set()
    for d in dets:
        key = (d["recording"], d["stamp_ns"], d["pepper_index"])
        if d["point_stage"] is None or key not in points:
            continue
        xyz = np.asarray(points[key], np.float32).reshape(-1, 3)[np.asarray(d["point_stage"]) == 5]
        if len(xyz):
            storage.write_bytes(f"{directory}/{ply_name(*key)}", ply_bytes(xyz))
            written.add(ply_name(*key))
    for info in storage.list_dir(directory):  # clusters the detections no longer have
        if info.base_name.endswith(".ply") and info.base_name not in written:
            storage.delete_file(f"{directory}/{info.base_name}")
    return storage.location(directory), len(written)


def detected_trips(storage: Storage, model: str) -> list[str]:
    """The trips with detections of `model` (a model name, without ``@version``), sorted."""
    dets = storage.read(DETECTIONS, columns=["trip"], filter=pc.field("model") == model)
    return sorted(set(dets.column(0).to_pylist()))
