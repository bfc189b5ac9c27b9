"""Looking at results: one MCAP per trip and model that Foxglove opens, and PLY files per RoI.

Topics (Foxglove schemas, protobuf): `/camera/color/compressed` (the frame's colour as recorded),
`/peduncle/points` (`foxglove.PointCloud` of the final cluster, camera frame), `/peduncle/pose`
(`foxglove.SceneUpdate`: an arrow along the detected peduncle axis at the cutting pose, and a
grey one for the old heuristic), all stamped with the frame's colour stamp, frame id
`camera_color_optical_frame`.
"""

from __future__ import annotations

import numpy as np
import pyarrow.compute as pc
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose as FgPose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.writer import Writer

from .datasets import DETECTIONS, FRAMES, POINTS
from .pose import tool_frame
from .storage import Storage

FRAME_ID = "camera_color_optical_frame"


def _stamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _arrow_pose(position, axis) -> FgPose:
    """Foxglove arrows point along their +x: the tool frame's x is the peduncle axis."""
    q = tool_frame(np.asarray(position), np.asarray(axis)).quaternion
    return FgPose(
        position=Vector3(x=position[0], y=position[1], z=position[2]),
        orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def point_cloud(xyz: np.ndarray, ns: int) -> PointCloud:
    fields = [
        PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32)
        for i, n in enumerate("xyz")
    ]
    return PointCloud(
        timestamp=_stamp(ns),
        frame_id=FRAME_ID,
        pose=FgPose(orientation=Quaternion(w=1.0)),
        point_stride=12,
        fields=fields,
        data=np.asarray(xyz, "<f4").tobytes(),
    )


def mcap_path(storage: Storage, trip: str, model: str) -> str:
    """Where a trip's MCAP of one model's detections goes: ``exports/<trip>/<model>.mcap``."""
    return storage.export_path(trip, f"{model}.mcap")


def ply_folder(storage: Storage, trip: str, model: str) -> str:
    """Where a trip's PLY files of one model's clusters go: ``exports/<trip>/<model>-ply/``."""
    return storage.export_path(trip, f"{model}-ply")


def export_trip(storage: Storage, trip: str, model: str) -> tuple[str, int]:
    """Write the detections of `model` on `trip` as an MCAP (`mcap_path`); returns where it is
    (as `Storage.location` names it) and the frames written."""
    sel = (pc.field("trip") == trip) & (pc.field("model") == model)
    dets = storage.read(DETECTIONS, filter=sel).to_pylist()
    if not dets:
        raise ValueError(
            f"no detections of model {model} on trip {trip} in {storage.location(storage.base)}"
        )
    frames = {
        (f["recording"], f["stamp_ns"]): f
        for f in storage.read(
            FRAMES,
            columns=["recording", "stamp_ns", "colour", "colour_format"],
            filter=pc.field("trip") == trip,
        ).to_pylist()
    }
    points = {
        (p["recording"], p["stamp_ns"], p["pepper_index"]): p
        for p in storage.read(
            POINTS,
            columns=["recording", "stamp_ns", "pepper_index", "xyz"],
            filter=pc.field("trip") == trip,
        ).to_pylist()
    }
    by_frame: dict[tuple[str, int], list[dict]] = {}
    for d in dets:
        by_frame.setdefault((d["recording"], d["stamp_ns"]), []).append(d)
    with storage.atomic_write(mcap_path(storage, trip, model)) as fh:
        writer = Writer(fh)
        for (rec, ns), ds in sorted(by_frame.items(), key=lambda kv: kv[0][1]):
            frame = frames.get((rec, ns))
            if frame is not None:
                writer.write_message(
                    "/camera/color/compressed",
                    CompressedImage(
                        timestamp=_stamp(ns),
                        frame_id=FRAME_ID,
                        data=frame["colour"],
                        format=frame["colour_format"],
                    ),
                    log_time=ns,
                    publish_time=ns,
                )
            cluster, entities = [], []
            for d in ds:
                p = points.get((rec, ns, d["pepper_index"]))
                if p is not None and d["point_stage"] is not None:
                    xyz = np.asarray(p["xyz"], np.float32).reshape(-1, 3)
                    cluster.append(xyz[np.asarray(d["point_stage"]) == 5])
                for prefix, colour in (
                    ("pose", Color(r=0.1, g=0.9, b=0.2, a=1.0)),
                    ("heuristic", Color(r=0.6, g=0.6, b=0.6, a=0.8)),
                ):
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
                                frame_id=FRAME_ID,
                                id=f"{prefix}-{d['pepper_index']}",
                                arrows=[arrow],
                            )
                        )
            xyz = np.concatenate(cluster) if cluster else np.zeros((0, 3), np.float32)
            writer.write_message(
                "/peduncle/points", point_cloud(xyz, ns), log_time=ns, publish_time=ns
            )
            writer.write_message(
                "/peduncle/pose", SceneUpdate(entities=entities), log_time=ns, publish_time=ns
            )
        writer.finish()
    return storage.location(mcap_path(storage, trip, model)), len(by_frame)


def ply_bytes(xyz: np.ndarray) -> bytes:
    """A binary little-endian PLY of points (for any point-cloud viewer)."""
    xyz = np.asarray(xyz, "<f4").reshape(-1, 3)
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(xyz)}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    ).encode()
    return header + xyz.tobytes()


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
    n = 0
    for d in dets:
        key = (d["recording"], d["stamp_ns"], d["pepper_index"])
        if d["point_stage"] is None or key not in points:
            continue
        xyz = np.asarray(points[key], np.float32).reshape(-1, 3)[np.asarray(d["point_stage"]) == 5]
        if len(xyz):
            storage.write_bytes(f"{directory}/{key[0]}_{key[1]}_{key[2]}.ply", ply_bytes(xyz))
            n += 1
    return storage.location(directory), n


def detected_trips(storage: Storage, model: str) -> list[str]:
    """The trips with detections of `model` (a model name, without ``@version``), sorted."""
    dets = storage.read(DETECTIONS, columns=["trip"], filter=pc.field("model") == model)
    return sorted(set(dets.column(0).to_pylist()))
