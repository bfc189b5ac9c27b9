"""Per-point features of PFH-SVM: HSV colour (3) + the 33-bin fast point feature histogram (FPFH).

Normals and FPFH are computed with Open3D over the scene's points *around* the RoI (the RoI
grown by the FPFH radius as seen at the RoI's depth), so that points on the RoI's edge have their
whole neighbourhood; only the RoI's points' features are kept.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from .config import FeatureConfig
from .geometry import Intrinsics, backproject
from .roi import Box

FPFH_BINS = 33


def normals_and_fpfh(
    xyz: np.ndarray, cfg: FeatureConfig = FeatureConfig(), indices: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Normals (N, 3), oriented towards the camera at the origin, and FPFH (float32) of the
    points `indices` (default: all), their neighbourhoods searched over every point of `xyz`."""
    n_out = len(xyz) if indices is None else len(indices)
    if len(xyz) == 0 or n_out == 0:
        return np.zeros((n_out, 3), np.float32), np.zeros((n_out, FPFH_BINS), np.float32)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, dtype=np.float64)))
    pcd.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius_m, max_nn=cfg.normal_max_nn)
    )
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.fpfh_radius_m, max_nn=cfg.fpfh_max_nn)
    if indices is None:
        fpfh = o3d.pipelines.registration.compute_fpfh_feature(pcd, search)
        normals = np.asarray(pcd.normals, dtype=np.float32)
    else:
        fpfh = o3d.pipelines.registration.compute_fpfh_feature(
            pcd, search, np.asarray(indices).tolist()
        )
        normals = np.asarray(pcd.normals, dtype=np.float32)[indices]
    return normals, np.asarray(fpfh.data, dtype=np.float32).T.copy()


def context_box(
    roi: Box, depth_m: np.ndarray, k: Intrinsics, cfg: FeatureConfig = FeatureConfig()
) -> Box:
    """The RoI grown by the reach of a point's FPFH (its neighbours' neighbourhoods too, and
    their normals), in pixels at the nearest depths in the RoI."""
    d = depth_m[roi.slices()]
    valid = d[d > 0]
    z = float(np.quantile(valid, 0.02)) if valid.size else 1.0
    reach = 2 * cfg.fpfh_radius_m + cfg.normal_radius_m
    margin = int(np.ceil(reach * max(k.fx, k.fy) / max(z - reach, 0.05)))
    h, w = depth_m.shape
    return Box(
        max(roi.x0 - margin, 0),
        max(roi.y0 - margin, 0),
        min(roi.x1 + margin, w),
        min(roi.y1 + margin, h),
    )


def roi_features(
    depth_m: np.ndarray, roi: Box, k: Intrinsics, cfg: FeatureConfig = FeatureConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """Normals and FPFH of the RoI's valid-depth points, in `backproject` order over the RoI."""
    # float32, as build computes them: from float64 depth (a PNG / 1000.0) half the points of
    # one RoI in six got other features, so features recomputed in training missed the cache
    depth_m = np.asarray(depth_m, np.float32)
    ctx = context_box(roi, depth_m, k, cfg)
    shifted = Intrinsics(k.fx, k.fy, k.cx - ctx.x0, k.cy - ctx.y0)
    xyz, pix = backproject(depth_m[ctx.slices()], shifted)
    rows, cols = pix[:, 0] + ctx.y0, pix[:, 1] + ctx.x0
    inside = (rows >= roi.y0) & (rows < roi.y1) & (cols >= roi.x0) & (cols < roi.x1)
    # both orders are row-major over the image, so the RoI's points come out in its own order
    return normals_and_fpfh(xyz, cfg, np.flatnonzero(inside))


def point_features(hsv: np.ndarray, fpfh: np.ndarray) -> np.ndarray:
    """The 36-dim feature of each point: HSV scaled to 0..1, then the 33 FPFH bins (0..100)."""
    return np.concatenate(
        [np.asarray(hsv, np.float32) / 255.0, np.asarray(fpfh, np.float32)], axis=1
    )
