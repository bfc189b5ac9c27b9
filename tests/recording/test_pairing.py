import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from peduncle.recording.decode import Calibration, Transform
from peduncle.recording.pairing import CalibrationLookup, TransformTree, pair_by_stamp

MS = 1_000_000


def test_pairs_nearest_within_tolerance_unordered_input():
    colour = [300 * MS, 100 * MS, 200 * MS]
    depth = [201 * MS, 99 * MS, 330 * MS]  # the last is 30 ms away: too far
    p = pair_by_stamp(colour, depth, 20 * MS)
    assert p.pairs == [(1, 1), (2, 0)]
    assert p.unpaired_colour == [0] and p.unpaired_depth == [2]


def test_dropped_message_does_not_shift_the_rest():
    colour = [i * 33 * MS for i in range(10)]
    depth = [c + 2 * MS for i, c in enumerate(colour) if i != 4]  # depth 4 dropped
    p = pair_by_stamp(colour, depth, 20 * MS)
    assert len(p.pairs) == 9 and p.unpaired_colour == [4] and not p.unpaired_depth
    assert all(abs(colour[c] - depth[d]) == 2 * MS for c, d in p.pairs)


def test_closest_pair_wins_a_contested_depth():
    p = pair_by_stamp([100 * MS, 110 * MS], [109 * MS], 20 * MS)
    assert p.pairs == [(1, 0)] and p.unpaired_colour == [0]


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 40), seed=st.integers(0, 10_000), drop=st.floats(0, 0.5))
def test_jittered_stamps_with_drops(n, seed, drop):
    rng = np.random.default_rng(seed)
    period = 33 * MS
    colour = [int(i * period + rng.integers(-3 * MS, 3 * MS)) for i in range(n)]
    keep = rng.random(n) >= drop
    depth = [int(c + rng.integers(-5 * MS, 5 * MS)) for c, k in zip(colour, keep, strict=True) if k]
    order = rng.permutation(len(depth))
    depth_shuffled = [depth[i] for i in order]
    p = pair_by_stamp(colour, depth_shuffled, 15 * MS)
    # every kept depth pairs with its own colour, every dropped one leaves its colour unpaired
    assert len(p.pairs) == len(depth)
    assert len(p.unpaired_colour) == n - len(depth) and not p.unpaired_depth
    for ci, di in p.pairs:
        assert abs(colour[ci] - depth_shuffled[di]) <= 10 * MS
    assert len({c for c, _ in p.pairs}) == len(p.pairs) == len({d for _, d in p.pairs})


def _cal(ns, fx):
    return Calibration(ns, 64, 48, fx, fx, 32, 24, "", ())


def test_nearest_preceding_calibration():
    lookup = CalibrationLookup([_cal(300, 3.0), _cal(100, 1.0), _cal(200, 2.0)])
    assert lookup.at(250) == (_cal(200, 2.0), True)
    assert lookup.at(200)[0].fx == 2.0
    assert lookup.at(50) == (_cal(100, 1.0), False)  # nothing before: the first, flagged
    assert CalibrationLookup([]).at(5) == (None, False)


def test_transform_chain_composes_to_the_root():
    q90z = (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4))
    ident = (0.0, 0.0, 0.0, 1.0)
    tree = TransformTree(
        [
            Transform(0, "world", "base", (1.0, 0.0, 0.0), q90z),  # static: one message
            Transform(100, "base", "cam", (0.0, 1.0, 0.0), ident),
            Transform(200, "base", "cam", (0.0, 2.0, 0.0), ident),
        ]
    )
    pose = tree.pose("cam", 190)  # cam at y = 1.9 in base, interpolated
    assert pose.world_frame == "world"
    assert np.allclose(pose.translation, [1.0 - 1.9, 0.0, 0.0])  # base rotated 90 deg about z
    assert np.allclose(pose.rotation @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(tree.pose("cam", 120).translation, [1.0 - 1.2, 0.0, 0.0])
    assert np.allclose(tree.pose("cam", 50).translation, [0.0, 0.0, 0.0])  # before: the first
    assert np.allclose(tree.pose("cam", 900).translation, [-1.0, 0.0, 0.0])  # after: the last
    assert tree.pose("elsewhere", 0) is None


def test_transforms_are_interpolated_between_messages():
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_euler("zyx", [[10, -20, 5], [100, 30, -40]], degrees=True)
    q = rots.as_quat()  # x, y, z, w as /tf
    tree = TransformTree(
        [
            Transform(1_000, "world", "cam", (0.0, 0.0, 0.0), tuple(q[0])),
            Transform(3_000, "world", "cam", (2.0, -4.0, 1.0), tuple(-q[1])),  # -q: same rotation
        ]
    )
    for ns in (1_000, 1_500, 2_000, 2_999, 3_000):
        f = (ns - 1_000) / 2_000
        pose = tree.pose("cam", ns)
        expected = Slerp([0, 1], rots)([f])[0].as_matrix()
        assert np.allclose(pose.rotation, expected, atol=1e-9)
        assert np.allclose(pose.translation, [2.0 * f, -4.0 * f, 1.0 * f])
