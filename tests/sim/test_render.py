import numpy as np
import pytest

from peduncle.config import CameraConfig
from peduncle.sim.render import FATTEN_FRACTION, STEREO_BASELINE_M, block_match

FB = 615.0 * STEREO_BASELINE_M


def tube_before_wall(radius_px: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """A 10 mm thick tube 0.3 m away in front of a wall at 0.45 m (rows are identical)."""
    z = np.full((40, 80), 0.45, np.float32)
    x = np.arange(80) - 40
    inside = np.abs(x) <= radius_px
    profile = np.sqrt(np.clip(1 - (x / radius_px) ** 2, 0, 1))
    z[:, inside] = (0.3 - 0.005 * profile)[inside]
    return z, inside


def test_a_plane_keeps_its_depth():
    z = np.full((30, 30), 0.4, np.float32)
    assert np.allclose(block_match(z, FB, 11, np.random.default_rng(0)), 0.4)


def test_nothing_hit_stays_without_depth():
    z = np.full((30, 30), 0.4, np.float32)
    z[:, :10] = 0
    out = block_match(z, FB, 11, np.random.default_rng(0))
    assert np.all(out[:, :10] == 0) and np.allclose(out[:, 12:], 0.4)


def test_the_window_flattens_a_thin_tube_and_fattens_it():
    z, inside = tube_before_wall()
    out = block_match(z, FB, 11, np.random.default_rng(0))[20]
    row = z[20]
    # the round profile (5 mm deep) loses much of its relief
    assert np.ptp(out[inside]) < 0.7 * np.ptp(row[inside])
    # the near tube spreads over the wall beside it, by less than half the window
    fattened = (out < 0.35) & ~inside
    assert 0 < fattened.sum() <= 2 * 5
    # far from the tube the wall is untouched
    assert np.allclose(out[:20], 0.45) and np.allclose(out[-20:], 0.45)


def test_a_wider_window_fattens_more():
    z, inside = tube_before_wall()
    rng = np.random.default_rng(0)
    widths = [((block_match(z, FB, w, rng)[20] < 0.35) & ~inside).sum() for w in (5, 11, 21)]
    assert widths[0] <= widths[1] <= widths[2] and widths[2] > widths[0]
    assert 0 < FATTEN_FRACTION < 0.5  # the near surface wins before it fills half the window


def test_the_window_must_be_odd():
    with pytest.raises(ValueError, match="depth_window_px"):
        CameraConfig(depth_window_px=4)
    assert CameraConfig(depth_window_px=1).depth_window_px == 1
