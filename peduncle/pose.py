"""Cutting pose from the filtered peduncle cluster, and the robot's old heuristic pose.

Tool frame (camera coordinates, a right-handed rotation whose columns are the tool's axes):
x = the peduncle axis (the principal direction of the cluster, pointing up and away from the
fruit), z = the approach direction (from the camera towards the cut point, made perpendicular to
the axis), y = z x x. The blade lies in the tool's y-z plane, so it cuts across the peduncle.

`in_frame` carries a pose into another frame (the robot's world / base frame, through the frame's
world <- camera transform from /tf) so the arm can be sent there without knowing the camera.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .geometry import quaternion_from_matrix


class TransformError(ValueError):
    """A stored transform that is not a rigid transform."""


class Pose(NamedTuple):
    position: np.ndarray  # (3,) metres, in the frame it was computed in (the camera's)
    axis: np.ndarray  # (3,) unit peduncle axis
    rotation: np.ndarray  # (3, 3) tool frame: its axes as columns, in the same frame
    quaternion: np.ndarray  # (x, y, z, w)


def tool_frame(position: np.ndarray, axis: np.ndarray) -> Pose:
    x = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    approach = np.asarray(position, np.float64) / max(np.linalg.norm(position), 1e-9)
    z = approach - np.dot(approach, x) * x
    if np.linalg.norm(z) < 1e-6:  # looking along the peduncle: any perpendicular
        z = np.cross(x, [1.0, 0.0, 0.0] if abs(x[0]) < 0.9 else [0.0, 1.0, 0.0])
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    rot = np.stack([x, y, z], axis=1)
    return Pose(np.asarray(position, np.float64), x, rot, quaternion_from_matrix(rot))


def principal_axis(points: np.ndarray) -> np.ndarray:
    centred = np.asarray(points, np.float64) - np.mean(points, axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    return vecs[:, -1]


def cutting_pose(
    cluster: np.ndarray, up: np.ndarray, fruit_centre: np.ndarray | None = None
) -> Pose | None:
    """Pose at the cluster's centroid, across its principal axis; None for fewer than 2 points."""
    pts = np.asarray(cluster, np.float64)
    if len(pts) < 2:
        return None
    centroid = pts.mean(axis=0)
    axis = principal_axis(pts)
    # orient upward; for a peduncle lying flat, away from the fruit
    along_up = float(np.dot(axis, up))
    if abs(along_up) < 0.2 and fruit_centre is not None:
        away = float(np.dot(axis, centroid - np.asarray(fruit_centre)))
        if away < 0:
            axis = -axis
    elif along_up < 0:
        axis = -axis
    return tool_frame(centroid, axis)


def heuristic_pose(pepper_top_centre: np.ndarray, up: np.ndarray, height_m: float) -> Pose:
    """The robot's earlier rule: the peduncle is straight above the centre of the pepper's top
    face; cut `height_m` above it, vertically."""
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    return tool_frame(np.asarray(pepper_top_centre, np.float64) + height_m * up, up)


def in_frame(pose: Pose, rotation: np.ndarray, translation: np.ndarray) -> Pose:
    """`pose` expressed in a parent frame, given parent <- pose frame as a rotation (3, 3) and a
    translation (3,): position R p + t, axis R a, tool frame R T (still a rotation)."""
    r = np.asarray(rotation, np.float64).reshape(3, 3)
    t = np.asarray(translation, np.float64).reshape(3)
    rot = r @ pose.rotation
    return Pose(r @ pose.position + t, r @ pose.axis, rot, quaternion_from_matrix(rot))


class WorldTransform(NamedTuple):
    """A frame's world <- camera transform as ingest stored it."""

    world_frame: str
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)


def world_transform(frame: dict | None) -> WorldTransform | None:
    """The world <- camera transform of a `frames` row; None when the recording had none (or
    the frame is gone). A stored one that is not a rigid transform is a TransformError naming the
    frame and the field: a pose through it would be silently wrong."""
    if frame is None or frame.get("world_from_camera_rotation") is None:
        return None
    where = f"frames row of {frame.get('recording')} at stamp {frame.get('stamp_ns')}"
    rot, trans = frame["world_from_camera_rotation"], frame.get("world_from_camera_translation")
    if len(rot) != 9:
        raise TransformError(f"{where}: world_from_camera_rotation has {len(rot)} values, not 9")
    if trans is None or len(trans) != 3:
        n = "no" if trans is None else len(trans)
        raise TransformError(f"{where}: world_from_camera_translation has {n} values, not 3")
    if not frame.get("world_frame"):
        raise TransformError(f"{where}: a world_from_camera transform but no world_frame")
    r = np.asarray(rot, np.float64).reshape(3, 3)
    if not (np.allclose(r.T @ r, np.eye(3), atol=1e-6) and np.linalg.det(r) > 0):
        raise TransformError(f"{where}: world_from_camera_rotation is not a rotation matrix")
    return WorldTransform(frame["world_frame"], r, np.asarray(trans, np.float64))
