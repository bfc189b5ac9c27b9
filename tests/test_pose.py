import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from peduncle.geometry import quaternion_from_matrix, up_direction
from peduncle.pose import (
    TransformError,
    cutting_pose,
    heuristic_pose,
    in_frame,
    tool_frame,
    world_transform,
)

UP = up_direction()


def test_straight_peduncle_axis_within_2_degrees():
    rng = np.random.default_rng(0)
    axis = np.array([0.3, -0.9, 0.2])
    axis /= np.linalg.norm(axis)
    t = rng.uniform(0, 0.05, 2000)
    e1 = np.cross(axis, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    a = rng.uniform(0, 2 * np.pi, 2000)
    start = np.array([0.0, 0.0, 0.4])
    pts = start + t[:, None] * axis + 0.004 * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)
    pts += rng.normal(0, 0.0005, pts.shape)
    pose = cutting_pose(pts, UP)
    angle = np.degrees(np.arccos(np.clip(np.dot(pose.axis, axis), -1, 1)))
    assert angle < 2.0
    assert np.allclose(pose.position, pts.mean(axis=0))
    r = pose.rotation
    assert np.allclose(r.T @ r, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(r), 1.0)
    assert np.allclose(r[:, 0], pose.axis)
    # the quaternion is the same rotation
    assert np.allclose(quaternion_from_matrix(r), pose.quaternion)
    # flipping the input order does not flip the axis: it points up
    assert np.dot(cutting_pose(pts[::-1], UP).axis, UP) > 0


def test_flat_peduncle_points_away_from_fruit():
    pts = np.column_stack([np.linspace(0.0, 0.04, 50), np.zeros(50), np.full(50, 0.4)])
    pose = cutting_pose(pts, UP, fruit_centre=np.array([-0.03, 0.0, 0.4]))
    assert pose.axis[0] > 0.99


def test_no_pose_from_nothing():
    assert cutting_pose(np.zeros((0, 3)), UP) is None
    assert cutting_pose(np.zeros((1, 3)), UP) is None


def test_heuristic_is_vertical_above_the_top():
    p = heuristic_pose(np.array([0.0, 0.01, 0.4]), UP, 0.02)
    assert np.allclose(p.position, [0.0, -0.01, 0.4]) and np.allclose(p.axis, UP)


def test_quaternion_of_known_rotations():
    assert np.allclose(quaternion_from_matrix(np.eye(3)), [0, 0, 0, 1])
    rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # 90 degrees about z
    assert np.allclose(quaternion_from_matrix(rz), [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    rx180 = np.diag([1.0, -1, -1])
    assert np.allclose(np.abs(quaternion_from_matrix(rx180)), [1, 0, 0, 0])


def _canonical(q):
    q = np.asarray(q, np.float64)
    return q if q[3] >= 0 else -q


def test_a_known_transform_takes_a_camera_pose_to_the_world():
    # an optical frame looking along world +x, 1 m up: camera x (right) = world -y, y (down) =
    # world -z, z (forward) = world +x
    r = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    t = np.array([0.1, 0.2, 1.0])
    cam = tool_frame(np.array([0.0, 0.0, 0.5]), np.array([0.0, -1.0, 0.0]))  # straight up
    world = in_frame(cam, r, t)
    assert np.allclose(world.position, [0.6, 0.2, 1.0])
    assert np.allclose(world.axis, [0.0, 0.0, 1.0])
    # the approach (tool z) was the camera's forward: world +x
    assert np.allclose(world.rotation[:, 2], [1.0, 0.0, 0.0])


def test_world_pose_matches_scipy():
    rng = np.random.default_rng(4)
    for _ in range(20):
        r = Rotation.random(random_state=rng)
        t = rng.normal(0, 1, 3)
        cam = tool_frame(rng.uniform([-0.2, -0.2, 0.2], [0.2, 0.2, 0.8]), rng.normal(0, 1, 3))
        world = in_frame(cam, r.as_matrix(), t)
        assert np.allclose(world.position, r.apply(cam.position) + t)
        assert np.allclose(world.axis, r.apply(cam.axis))
        expected = (r * Rotation.from_quat(cam.quaternion)).as_quat()
        assert np.allclose(_canonical(world.quaternion), _canonical(expected), atol=1e-9)
        assert world.quaternion[3] >= 0  # stored with w >= 0, like the camera-frame one
        assert np.allclose(world.rotation[:, 0], world.axis)


def test_world_transform_of_a_frames_row():
    r = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    row = {
        "recording": "rec",
        "stamp_ns": 7,
        "world_frame": "base_link",
        "world_from_camera_rotation": r.reshape(-1).tolist(),
        "world_from_camera_translation": [1.0, 2.0, 3.0],
    }
    w = world_transform(row)
    assert w.world_frame == "base_link" and np.allclose(w.rotation, r)
    assert np.allclose(w.translation, [1, 2, 3])
    assert world_transform({**row, "world_from_camera_rotation": None}) is None
    assert world_transform(None) is None
    with pytest.raises(TransformError, match="rec at stamp 7: world_from_camera_rotation has 4"):
        world_transform({**row, "world_from_camera_rotation": [1.0, 0, 0, 1]})
    with pytest.raises(TransformError, match="world_from_camera_translation has no values"):
        world_transform({**row, "world_from_camera_translation": None})
    with pytest.raises(TransformError, match="not a rotation"):
        world_transform({**row, "world_from_camera_rotation": (2 * r).reshape(-1).tolist()})
    with pytest.raises(TransformError, match="no world_frame"):
        world_transform({**row, "world_frame": None})
