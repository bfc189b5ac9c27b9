"""Simulated frames: determinism, geometry of the labels, the annotator's mask rule."""

import cv2
import numpy as np
import pytest

from peduncle.config import AnnotationConfig, CameraConfig
from peduncle.sim import meshes as M
from peduncle.sim.generate import simulate_frame, simulate_recording


@pytest.fixture(scope="module")
def frames():
    return [
        simulate_frame(np.random.default_rng(s), cv, site)
        for s, cv, site in [
            (1, "ducati", "cleveland"),
            (2, "mercuno", "giru"),
            (3, "ducati", "giru"),
        ]
    ]


def backproject(
    depth_m: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: CameraConfig
) -> np.ndarray:
    z = depth_m[rows, cols]
    return np.column_stack([(cols - k.cx) / k.fx * z, (rows - k.cy) / k.fy * z, z])


def test_same_seed_same_bytes():
    a = simulate_frame(np.random.default_rng(42), "mercuno", "cleveland")
    b = simulate_frame(np.random.default_rng(42), "mercuno", "cleveland")
    for name in ("colour", "depth_mm", "parts", "instances"):
        assert getattr(a.rendered, name).tobytes() == getattr(b.rendered, name).tobytes(), name
    assert a.annotation.tobytes() == b.annotation.tobytes()
    c = simulate_frame(np.random.default_rng(43), "mercuno", "cleveland")
    assert a.rendered.colour.tobytes() != c.rendered.colour.tobytes()


def test_recording_is_reproducible_and_frames_differ():
    a = [f.rendered.colour for f in simulate_recording(5, "ducati", "giru", 0, 2)]
    b = [f.rendered.colour for f in simulate_recording(5, "ducati", "giru", 0, 2)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], a[1])


def test_frame_format(frames):
    k = CameraConfig()
    for f in frames:
        r = f.rendered
        assert r.colour.shape == (k.height, k.width, 3) and r.colour.dtype == np.uint8
        assert r.depth_mm.shape == (k.height, k.width) and r.depth_mm.dtype == np.uint16
        assert set(np.unique(f.annotation)) <= {0, 1, 2}
        assert set(np.unique(r.parts)) <= set(M.PART_NAMES)


def test_camera_is_close_to_the_target_fruit(frames):
    for f in frames:
        assert 0.25 <= np.linalg.norm(f.scene.camera.position - f.scene.fruit_centre) <= 0.6
        # the fruit is in front of the camera, near the image centre
        centre = f.ground_truth()["fruit_centre"]
        assert centre[2] > 0.2 and abs(centre[0] / centre[2]) < 0.3


def test_target_peduncle_starts_at_fruit_top(frames):
    for f in frames:
        s = f.scene
        start = s.peduncle_centreline[0]
        assert np.linalg.norm(start - s.fruit_top) < s.peduncle_radius + 0.005
        # and it leaves the fruit upward, away from the fruit centre
        assert s.peduncle_centreline[-1][2] > s.fruit_top[2]


def test_leaf_stalks_start_where_the_peduncle_ends(frames):
    """The node the target hangs from carries petioles: clutter right at the peduncle."""
    for f in frames:
        mesh, node = f.scene.mesh, f.scene.peduncle_centreline[-1]
        leaf = mesh["vertices"][mesh["triangles"][mesh["part"] == M.LEAF].ravel()]  # per face
        assert np.min(np.linalg.norm(leaf - node, axis=1)) < 0.006


def test_labelled_depth_lies_on_surface_within_noise(frames):
    """Away from depth steps the sensor's depth is the surface's, smoothed over the matching
    window, plus noise (at steps the matcher fattens and blends: tests/sim/test_render.py)."""
    win = np.ones((CameraConfig().depth_window_px,) * 2, np.uint8)
    for f in frames:
        r = f.rendered
        ok = r.depth_mm > 0
        assert ok.mean() > 0.2
        assert np.all(r.true_depth[ok] > 0)  # no depth where nothing was hit
        z = r.true_depth
        spread = cv2.dilate(z, win) - cv2.erode(np.where(z > 0, z, 1e9).astype(np.float32), win)
        smooth = ok & (spread < 0.03 * z)
        err = np.abs(r.depth_mm[smooth] / 1000.0 - z[smooth])
        # 5 sigma, half a millimetre of quantisation, and the window's own depth range
        bound = 5 * r.depth_sigma[smooth] + 0.0006 + spread[smooth]
        assert smooth.sum() > 0.25 * ok.sum()  # dense canopy: many windows hold a step
        assert np.mean(err <= bound) > 0.999


def test_peduncle_pixels_lie_on_the_true_peduncle(frames):
    k = CameraConfig()
    for f in frames:
        gt = f.ground_truth()
        rows, cols = np.nonzero(f.annotation == 1)
        if len(rows) == 0:
            continue
        pts = backproject(f.rendered.true_depth, rows, cols, k)
        centre = np.asarray(gt["peduncle_centreline"])
        # densify the centreline and measure each point's distance to it
        t = np.linspace(0, 1, 8)[:, None, None]
        dense = (centre[:-1][None] * (1 - t) + centre[1:][None] * t).reshape(-1, 3)
        d = np.min(np.linalg.norm(pts[:, None, :] - dense[None, :, :], axis=2), axis=1)
        assert np.quantile(d, 0.99) < 1.5 * gt["peduncle_radius_m"] + 0.002


def test_target_fruit_pixels_lie_on_the_fruit(frames):
    k = CameraConfig()
    for f in frames:
        rows, cols = np.nonzero(f.rendered.instances == f.scene.target_fruit)
        pts = backproject(f.rendered.true_depth, rows, cols, k)
        centre = np.asarray(f.ground_truth()["fruit_centre"])
        assert np.max(np.linalg.norm(pts - centre, axis=1)) < 0.09
        x0, y0, x1, y1 = f.target_box
        assert (
            cols.min() == x0 and cols.max() == x1 - 1 and rows.min() == y0 and rows.max() == y1 - 1
        )


def test_annotation_rule(frames):
    margin = AnnotationConfig().peduncle_margin_px
    for f in frames:
        parts, inst, ann = f.rendered.parts, f.rendered.instances, f.annotation
        target = inst == f.scene.target_peduncle
        assert np.array_equal(ann == 1, target)
        other = (parts == M.PEDUNCLE) & ~target
        assert np.all(ann[other] == 0)  # other peduncles are unlabelled
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1,) * 2)
        near = cv2.dilate((parts == M.PEDUNCLE).astype(np.uint8), kernel).astype(bool)
        assert np.all(ann[near & ~target] == 0)  # a ring around every peduncle is unlabelled
        assert np.all(ann[~near] == 2)  # everything else is surely not a peduncle


def test_peduncle_is_not_separable_by_colour(frames):
    """The target peduncle's green overlaps the leaves' and stems' (hue in degrees)."""
    hues = {M.PEDUNCLE: [], M.LEAF: [], M.STEM: []}
    for f in frames:
        hsv = cv2.cvtColor(f.rendered.colour, cv2.COLOR_RGB2HSV_FULL)
        for part in hues:
            sel = (f.annotation == 1) if part == M.PEDUNCLE else (f.rendered.parts == part)
            hues[part].append(hsv[..., 0][sel].astype(float) * 360 / 256)
    ped = np.concatenate(hues[M.PEDUNCLE])
    lo, hi = np.quantile(ped, [0.1, 0.9])
    for part in (M.LEAF, M.STEM):
        h = np.concatenate(hues[part])
        assert np.mean((h >= lo) & (h <= hi)) > 0.3, M.PART_NAMES[part]
