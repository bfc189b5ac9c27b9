"""Camera geometry: back-projection, the world's up direction, the 3D peduncle box."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .config import PeduncleBoxConfig

CAMERA_UP = np.array([0.0, -1.0, 0.0])  # optical frame: y points down


class Intrinsics(NamedTuple):
    fx: float
    fy: float
    cx: float
    cy: float


def backproject(
    depth_m: np.ndarray, k: Intrinsics, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """3D points (float32, camera frame, metres) of the valid-depth pixels, and their (row, col).

    Pixel (row v, column u) with depth z maps to ((u - cx) z / fx, (v - cy) z / fy, z), the
    pinhole model Open3D's `create_from_depth_image` uses. Depth <= 0 or not finite is missing.
    """
    depth_m = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(depth_m) & (depth_m > 0)
    if mask is not None:
        valid &= mask
    rows, cols = np.nonzero(valid)
    z = depth_m[rows, cols]
    pts = np.column_stack([(cols - k.cx) * z / k.fx, (rows - k.cy) * z / k.fy, z]).astype(
        np.float32
    )
    return pts, np.column_stack([rows, cols]).astype(np.int32)


def up_direction(camera_rotation_world: np.ndarray | None = None) -> np.ndarray:
    """The world's up in the camera frame: from the camera's orientation when known, else -y."""
    if camera_rotation_world is None:
        return CAMERA_UP.copy()
    r = np.asarray(camera_rotation_world, dtype=np.float64)
    up = r.T @ np.array([0.0, 0.0, 1.0])
    return up / np.linalg.norm(up)


class Box3D(NamedTuple):
    """An oriented box: centre, axes (rows: two horizontal axes, then up) and half extents."""

    centre: np.ndarray
    axes: np.ndarray
    half_extents: np.ndarray

    def contains(self, points: np.ndarray) -> np.ndarray:
        local = (np.asarray(points, dtype=np.float64) - self.centre) @ self.axes.T
        return np.all(np.abs(local) <= self.half_extents, axis=1)


def horizontal_axes(up: np.ndarray) -> np.ndarray:
    """Axes (rows) of a frame whose third axis is `up`: first the camera's x made horizontal
    (the visible width), second the horizontal viewing direction (the depth the camera sees)."""
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    x = np.array([1.0, 0.0, 0.0]) - up[0] * up
    if np.linalg.norm(x) < 1e-6:  # looking straight up or down: any horizontal axis
        x = np.array([0.0, 0.0, 1.0]) - up[2] * up
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(up, x), up])


def peduncle_box(
    pepper_points: np.ndarray, up: np.ndarray, cfg: PeduncleBoxConfig = PeduncleBoxConfig()
) -> Box3D:
    """The study's 3D peduncle box above a detected pepper.

    From the pepper points' extents (width w_sp and length l_sp horizontally, height h_sp along
    up): horizontally l_p = max(w_sp, l_sp) in both axes, centred on the pepper (the camera sees
    one side only; the fruit is taken as roughly symmetric); vertically from max_h - h_offset to
    max_h + h_offset, max_h being the top of the pepper points.
    """
    pts = np.asarray(pepper_points, dtype=np.float64)
    if len(pts) == 0:
        raise ValueError("peduncle_box: no pepper points")
    axes = horizontal_axes(up)
    local = pts @ axes.T
    lo, hi = local.min(axis=0), local.max(axis=0)
    l_p = max(hi[0] - lo[0], hi[1] - lo[1])
    centre_local = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2]])
    half = np.array([l_p / 2, l_p / 2, cfg.h_offset_m])
    return Box3D(centre_local @ axes, axes, half)


def fruit_top(box: Box3D, push_radii: float) -> np.ndarray:
    """Where the top of the fruit is, from its peduncle box: the box's centre (the top of the
    visible pepper points, centred on them) pushed back along the horizontal view direction by
    `push_radii` fruit radii (half the box's horizontal extent), because the camera sees only the
    fruit's front surface."""
    return box.centre + push_radii * box.half_extents[0] * box.axes[1]


def quaternion_from_matrix(r: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of a rotation matrix (Shepperd's method, stable for any rotation)."""
    r = np.asarray(r, dtype=np.float64)
    t = np.trace(r)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q
