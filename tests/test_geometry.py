import numpy as np
import open3d as o3d
import pytest

from peduncle.config import CameraConfig, PeduncleBoxConfig
from peduncle.geometry import (
    Intrinsics,
    backproject,
    fruit_top,
    horizontal_axes,
    peduncle_box,
    up_direction,
)
from peduncle.sim.generate import simulate_frame


def test_backproject_matches_open3d():
    frame = simulate_frame(np.random.default_rng(8), "ducati", "cleveland")
    k = CameraConfig()
    depth = frame.rendered.depth_mm
    pts, pix = backproject(depth / 1000.0, Intrinsics(k.fx, k.fy, k.cx, k.cy))
    intr = o3d.camera.PinholeCameraIntrinsic(k.width, k.height, k.fx, k.fy, k.cx, k.cy)
    ref = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(depth), intr, depth_scale=1000.0, depth_trunc=100.0
    )
    ref_pts = np.asarray(ref.points)
    assert len(pts) == len(ref_pts) == int((depth > 0).sum())
    # Open3D walks the image row by row, as np.nonzero does
    assert np.allclose(pts, ref_pts, atol=1e-6)
    assert np.array_equal(depth[pix[:, 0], pix[:, 1]] > 0, np.ones(len(pix), bool))


def test_backproject_skips_missing_and_masked():
    depth = np.array([[0.5, 0.0], [np.nan, 1.0]])
    pts, pix = backproject(depth, Intrinsics(1.0, 1.0, 0.0, 0.0))
    assert pix.tolist() == [[0, 0], [1, 1]]
    assert np.allclose(pts[1], [1.0, 1.0, 1.0])
    pts, pix = backproject(
        depth, Intrinsics(1.0, 1.0, 0.0, 0.0), mask=np.array([[False, True], [True, True]])
    )
    assert pix.tolist() == [[1, 1]]


def test_up_direction():
    assert np.allclose(up_direction(), [0, -1, 0])
    # camera looking along world +y, level: optical x = world x, y = -z, z = +y
    r = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    assert np.allclose(up_direction(r), [0, -1, 0])
    # rolled by 90 degrees about the optical axis: up is now the camera's -x
    r_roll = r @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert np.allclose(up_direction(r_roll), [-1, 0, 0])


def test_peduncle_box_of_a_pepper_seen_from_one_side():
    # the visible front half of a sphere of radius 4 cm centred 0.4 m in front of the camera
    rng = np.random.default_rng(0)
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] < 0]  # facing the camera
    pts = np.array([0.0, 0.0, 0.4]) + 0.04 * d
    box = peduncle_box(pts, up_direction(), PeduncleBoxConfig(h_offset_m=0.05))
    # width 8 cm, seen depth 4 cm: l_p = 8 cm in both horizontal axes
    assert np.allclose(np.sort(box.half_extents), [0.04, 0.04, 0.05], atol=2e-3)
    top = pts[:, 1].min()  # the highest point (camera y points down)
    assert np.isclose(box.centre[1], top, atol=1e-9)
    assert box.contains(np.array([[0.0, top - 0.049, 0.4]]))[0]  # just under 5 cm above the top
    assert not box.contains(np.array([[0.0, top - 0.051, 0.4]]))[0]
    assert box.contains(np.array([[0.0, top + 0.049, 0.4]]))[0]  # h_offset below the top too
    assert not box.contains(np.array([[0.05, top - 0.01, 0.4]]))[0]  # beside, outside l_p / 2


def test_horizontal_axes_are_orthonormal_with_up_last():
    for up in ([0, -1, 0], [0.3, -0.9, 0.1], [1, 0, 0]):
        a = horizontal_axes(np.array(up, float))
        assert np.allclose(a @ a.T, np.eye(3), atol=1e-9)
        assert np.allclose(a[2], np.array(up) / np.linalg.norm(up))


def test_peduncle_box_needs_points():
    with pytest.raises(ValueError, match="no pepper points"):
        peduncle_box(np.zeros((0, 3)), up_direction())


def test_fruit_top_is_behind_the_visible_surface():
    # the camera (origin, looking down +z, up = -y) sees the front half of a 40 mm fruit
    r, centre = 0.04, np.array([0.0, 0.0, 0.4])
    rng = np.random.default_rng(0)
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    front = centre + r * d[d[:, 2] < 0]  # the hemisphere facing the camera
    up = np.array([0.0, -1.0, 0.0])
    box = peduncle_box(front, up)
    true_top = centre + r * up
    visible = np.linalg.norm(fruit_top(box, 0.0) - true_top)
    pushed = np.linalg.norm(fruit_top(box, 0.5) - true_top)
    assert visible > 0.015 and pushed < 0.003  # half a radius in front; then at the top
