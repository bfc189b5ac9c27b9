import numpy as np

from peduncle.sim import meshes as M


def test_tube_vertices_at_radius_from_centreline():
    t = np.linspace(0, np.pi, 20)
    centre = np.column_stack([np.cos(t) * 0.05, np.sin(t) * 0.05, t * 0.01])
    verts, tris = M.tube(centre, 0.004, sides=10)
    assert verts.shape == (200, 3) and tris.max() < len(verts)
    d = np.linalg.norm(verts.reshape(20, 10, 3) - centre[:, None, :], axis=2)
    assert np.allclose(d, 0.004)


def test_fruit_dimensions():
    shape = M.FruitShape(
        radius=0.04,
        height=0.09,
        lobes=4,
        lobe_depth=0.0,
        blockiness=3.0,
        taper=0.0,
        phase=0.0,
        dimple=0.006,
    )
    verts, tris, polar = M.fruit(shape)
    assert np.isclose(np.linalg.norm(verts[:, :2], axis=1).max(), 0.04, rtol=5e-3)
    assert np.isclose(verts[:, 2].min(), -0.045, atol=1e-4)
    assert np.isclose(M.fruit_top(shape)[2], 0.045 - 0.006)
    assert polar.min() == 0.0 and np.isclose(polar.max(), np.pi)


def test_bezier_and_arc_length():
    line = M.bezier(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], float), 31)
    assert np.isclose(M.arc_length(line)[-1], 3.0)


def test_vertex_normals_of_a_quad_face_up():
    verts, tris = M.quad(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float))
    assert np.allclose(M.vertex_normals(verts, tris), [0, 0, 1])


def test_rotation_from_z():
    axis = np.array([1.0, 2.0, 3.0]) / np.sqrt(14)
    r = M.rotation_from_z(axis, spin=0.7)
    assert np.allclose(r @ [0, 0, 1], axis) and np.allclose(r.T @ r, np.eye(3))
