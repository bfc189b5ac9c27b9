"""Cutting pose from the filtered peduncle cluster, and the robot's old heuristic pose.

Tool frame (camera coordinates, a right-handed rotation whose columns are the tool's axes):
x = the peduncle axis (the principal direction of the cluster, pointing up and away from the
fruit), z = the approach direction (from the camera towards the cut point, made perpendicular to
the axis), y = z x x. The blade lies in the tool's y-z plane, so it cuts across the peduncle.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .geometry import quaternion_from_matrix


class Pose(NamedTuple):
    position: np.ndarray  # (3,) metres, camera frame
    axis: np.ndarray  # (3,) unit peduncle axis
    rotation: np.ndarray  # (3, 3) tool frame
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
