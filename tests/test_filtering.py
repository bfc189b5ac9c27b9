"""The 5-step filter on hand-made clouds: a cylinder 'peduncle' on a sphere 'pepper'."""

import numpy as np
import pytest

from peduncle.config import FilterConfig
from peduncle.filtering import euclidean_clusters, filter_curve, filter_peduncle
from peduncle.geometry import peduncle_box, up_direction
from peduncle.metrics import Counts

UP = up_direction()  # camera -y


def sphere(centre, r, n, rng):
    d = rng.normal(size=(n, 3))
    return np.asarray(centre) + r * d / np.linalg.norm(d, axis=1, keepdims=True)


def cylinder(bottom, length, r, n, rng, axis=UP):
    t = rng.uniform(0, length, n)
    a = rng.uniform(0, 2 * np.pi, n)
    e1 = np.cross(axis, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    return (
        np.asarray(bottom)
        + t[:, None] * axis
        + r * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)
    )


@pytest.fixture
def scene():
    rng = np.random.default_rng(0)
    fruit_c = np.array([0.0, 0.0, 0.40])
    pepper = sphere(fruit_c, 0.04, 6000, rng)
    top = fruit_c + 0.04 * UP
    ped = cylinder(top, 0.04, 0.004, 1500, rng)
    leaf = sphere(fruit_c + np.array([0.15, -0.06, 0.0]), 0.01, 400, rng)  # a distant leaf cluster
    xyz = np.concatenate([pepper, ped, leaf]).astype(np.float32)
    is_pepper = np.r_[np.ones(6000, bool), np.zeros(1900, bool)]
    labels = np.r_[np.full(6000, 2), np.ones(1500, int), np.full(400, 2)]
    scores = np.r_[
        np.full(6000, 0.9), np.full(1500, 0.8), np.full(400, 0.95)
    ]  # all look peduncle-ish
    box = peduncle_box(pepper[pepper[:, 2] < 0.40], UP)  # the camera sees the front half
    return xyz, scores, is_pepper, box, labels


def test_each_step(scene):
    xyz, scores, is_pepper, box, labels = scene
    r = filter_peduncle(xyz, scores, is_pepper, box, FilterConfig(threshold=0.5))
    c = r.counts
    assert c["threshold"] == c["depth"] == 7900
    assert c["not_pepper"] == 1900  # step 3 removes the pepper points
    assert c["in_box"] == 1500  # step 4 removes the distant leaf
    assert c["cluster"] == 1500 and np.all(labels[r.cluster] == 1)


def test_largest_cluster_wins_and_bounds_apply(scene):
    xyz, scores, is_pepper, box, labels = scene
    rng = np.random.default_rng(1)
    # a second, smaller clump inside the box
    extra = sphere(box.centre + 0.02 * box.axes[0] - 0.01 * UP, 0.003, 50, rng).astype(np.float32)
    xyz2 = np.concatenate([xyz, extra])
    s2 = np.r_[scores, np.full(50, 0.9)]
    p2 = np.r_[is_pepper, np.zeros(50, bool)]
    r = filter_peduncle(xyz2, s2, p2, box)
    assert len(r.cluster) == 1500
    # with max 1000 points the peduncle cluster is too big: the small clump is kept instead
    r = filter_peduncle(xyz2, s2, p2, box, FilterConfig(max_cluster_points=1000))
    assert len(r.cluster) == 50 and r.cluster.min() >= len(xyz)
    # with min 100 the clump is too small; with both, nothing survives
    r = filter_peduncle(
        xyz2, s2, p2, box, FilterConfig(min_cluster_points=100, max_cluster_points=1000)
    )
    assert len(r.cluster) == 0 and not r.kept["cluster"].any()


def test_fewer_than_min_points_gives_nothing():
    xyz = np.array(
        [[0, 0, 0.4], [0.001, 0, 0.4], [0.002, 0, 0.4], [0.003 - 1e-4, 0, 0.4]], np.float32
    )
    box = peduncle_box(np.array([[0, 0.05, 0.4], [0.01, 0.05, 0.4]]), UP)
    r = filter_peduncle(xyz, np.ones(4), np.zeros(4, bool), box)
    assert r.counts["in_box"] == 4 and len(r.cluster) == 0  # 4 < 5 points


def test_empty_inputs():
    r = filter_peduncle(np.zeros((0, 3), np.float32), np.zeros(0), np.zeros(0, bool), None)
    assert all(v == 0 for v in r.counts.values())
    c = filter_curve(
        np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool), None, np.zeros(0), np.linspace(0, 1, 5)
    )
    assert c.filtered == [Counts(0, 0, 0)] * 5


def test_no_box_keeps_nothing_after_step_3(scene):
    xyz, scores, is_pepper, _, _ = scene
    r = filter_peduncle(xyz, scores, is_pepper, None)
    assert r.counts["not_pepper"] == 1900 and r.counts["in_box"] == 0


def test_points_without_depth_stop_at_step_2(scene):
    xyz, scores, is_pepper, box, _ = scene
    has_depth = np.ones(len(xyz), bool)
    has_depth[6000:6500] = False
    r = filter_peduncle(xyz, scores, is_pepper, box, has_depth=has_depth)
    assert r.counts["threshold"] - r.counts["depth"] == 500 and r.counts["cluster"] == 1000


def test_curve_matches_the_single_threshold_filter_at_every_threshold():
    """The spanning-forest shortcut gives the same clusters as Open3D's DBSCAN per threshold."""
    rng = np.random.default_rng(3)
    xyz = np.concatenate(
        [
            cylinder([0, 0, 0.4], 0.05, 0.004, 800, rng),
            sphere([0.01, -0.02, 0.4], 0.006, 300, rng),
            rng.uniform([-0.03, -0.06, 0.37], [0.03, 0.0, 0.43], (400, 3)),
        ]
    ).astype(np.float32)
    scores = rng.uniform(0, 1, len(xyz))
    labels = rng.integers(0, 3, len(xyz))
    is_pepper = rng.random(len(xyz)) < 0.1
    box = peduncle_box(np.array([[-0.02, 0.01, 0.4], [0.02, 0.03, 0.42]]), UP)
    grid = np.linspace(0, 1, 50)
    cfg = FilterConfig()
    curve = filter_curve(xyz, scores, is_pepper, box, labels, grid, cfg)
    for i, t in enumerate(grid):
        r = filter_peduncle(xyz, scores, is_pepper, box, cfg, threshold=t)
        members = r.cluster
        tp = int((labels[members] == 1).sum())
        assert curve.filtered[i] == Counts(
            tp, int((labels[members] == 2).sum()), int((labels == 1).sum()) - tp
        ), t
        assert curve.cluster_sizes[i] == len(members)
        above = scores >= t
        assert curve.raw[i] == Counts(
            int((above & (labels == 1)).sum()),
            int((above & (labels == 2)).sum()),
            int((~above & (labels == 1)).sum()),
        )


def test_euclidean_clusters_tolerance():
    xyz = np.array([[0, 0, 0], [0.0025, 0, 0], [0.0100, 0, 0]], float)
    labels = euclidean_clusters(xyz, 0.003)
    assert labels[0] == labels[1] != labels[2]


@pytest.mark.parametrize(("min_points", "max_points"), [(5, 25_000), (1, 40), (30, 120), (1, 1)])
def test_curve_keeps_the_size_bounds_and_tie_breaks_of_the_filter(min_points, max_points):
    """Clusters of equal sizes (ties go to the first point's cluster) and bounds that rule the
    largest out, against Open3D's DBSCAN at every threshold."""
    rng = np.random.default_rng(min_points + max_points)
    blobs = [sphere([0.012 * i, 0.02, 0.41], 0.003, 60, rng) for i in range(4)]
    xyz = np.concatenate([*blobs, rng.uniform([-0.02, 0.0, 0.39], [0.05, 0.04, 0.43], (200, 3))])
    xyz = xyz.astype(np.float32)
    scores = np.round(rng.uniform(0, 1, len(xyz)), 1)  # many equal scores: ties at thresholds
    labels = rng.integers(0, 3, len(xyz))
    is_pepper = np.zeros(len(xyz), bool)
    box = peduncle_box(np.array([[0.0, 0.04, 0.41], [0.04, 0.05, 0.42]]), UP)
    grid = np.union1d(np.linspace(0, 1, 50), np.round(np.linspace(0, 1, 11), 1))
    cfg = FilterConfig(min_cluster_points=min_points, max_cluster_points=max_points)
    curve = filter_curve(xyz, scores, is_pepper, box, labels, grid, cfg)
    for i, t in enumerate(grid):
        members = filter_peduncle(xyz, scores, is_pepper, box, cfg, threshold=t).cluster
        tp = int((labels[members] == 1).sum())
        want = Counts(tp, int((labels[members] == 2).sum()), int((labels == 1).sum()) - tp)
        assert curve.filtered[i] == want, t
        assert curve.cluster_sizes[i] == len(members), t
