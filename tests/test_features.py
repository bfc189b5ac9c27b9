import numpy as np
import open3d as o3d

from peduncle.config import CameraConfig, FeatureConfig
from peduncle.features import FPFH_BINS, context_box, normals_and_fpfh, point_features, roi_features
from peduncle.geometry import Intrinsics, backproject
from peduncle.roi import Box
from peduncle.sim.generate import simulate_frame


def test_fpfh_matches_open3d_and_normals_face_the_camera():
    rng = np.random.default_rng(0)
    xyz = np.column_stack(
        [rng.uniform(-0.05, 0.05, 3000), rng.uniform(-0.05, 0.05, 3000), np.full(3000, 0.4)]
    )
    xyz[:, 2] += 0.02 * np.sin(xyz[:, 0] * 60)
    normals, fpfh = normals_and_fpfh(xyz)
    assert normals.shape == (3000, 3) and fpfh.shape == (3000, FPFH_BINS)
    assert np.all(np.sum(normals * xyz, axis=1) < 0)  # towards the camera at the origin
    cfg = FeatureConfig()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    pcd.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius_m, max_nn=cfg.normal_max_nn)
    )
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    ref = o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.fpfh_radius_m, max_nn=cfg.fpfh_max_nn)
    )
    assert np.allclose(fpfh, np.asarray(ref.data).T, atol=1e-4)
    assert normals_and_fpfh(np.zeros((0, 3)))[1].shape == (0, FPFH_BINS)


def test_roi_features_use_the_scene_around_the_roi():
    frame = simulate_frame(np.random.default_rng(8), "ducati", "cleveland")
    k = CameraConfig()
    intr = Intrinsics(k.fx, k.fy, k.cx, k.cy)
    depth_m = frame.rendered.depth_mm / 1000.0
    roi = Box(260, 150, 380, 260)
    normals, fpfh = roi_features(depth_m, roi, intr)
    pts, pix = backproject(depth_m, intr)
    inside = (
        (pix[:, 0] >= roi.y0) & (pix[:, 0] < roi.y1) & (pix[:, 1] >= roi.x0) & (pix[:, 1] < roi.x1)
    )
    assert len(fpfh) == inside.sum()
    # as if computed over the whole frame, also on the RoI's edge (float rounding of the crop's
    # back-projection flips a few neighbourhoods, so compare by mean L1 over rows summing to 300)
    _, full = normals_and_fpfh(pts)
    _, alone = normals_and_fpfh(pts[inside])
    rows, cols = pix[inside, 0], pix[inside, 1]
    edge = (rows < roi.y0 + 8) | (rows >= roi.y1 - 8) | (cols < roi.x0 + 8) | (cols >= roi.x1 - 8)
    context_l1 = np.abs(fpfh - full[inside]).sum(axis=1)
    alone_l1 = np.abs(alone - full[inside]).sum(axis=1)
    assert context_l1.mean() < 3 and context_l1[edge].mean() < 3
    assert alone_l1[edge].mean() > 10 * context_l1[edge].mean()  # the RoI alone is not enough
    ctx = context_box(roi, depth_m, intr)
    assert ctx.x0 < roi.x0 and ctx.x1 > roi.x1


def test_point_features_are_36_dims():
    f = point_features(np.full((4, 3), 255, np.uint8), np.ones((4, 33), np.float32))
    assert f.shape == (4, 36) and np.allclose(f[:, :3], 1.0)
