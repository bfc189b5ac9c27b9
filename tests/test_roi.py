import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from peduncle.config import RoiConfig
from peduncle.roi import Box, mask_box, roi_from_pepper_box


def test_roi_is_pepper_box_shifted_up_by_half_its_height():
    pepper = Box(100, 200, 180, 300)  # 80 x 100
    roi = roi_from_pepper_box(pepper, 640, 480)
    assert roi == Box(100, 150, 180, 250)
    assert (roi.width, roi.height) == (pepper.width, pepper.height)


def test_roi_is_clipped_to_the_image():
    roi = roi_from_pepper_box(Box(600, 20, 660, 100), 640, 480)
    assert roi == Box(600, 0, 640, 60)
    assert roi_from_pepper_box(Box(10, -500, 20, -400), 640, 480).empty


def test_roi_scale():
    roi = roi_from_pepper_box(Box(100, 200, 180, 300), 640, 480, RoiConfig(scale=1.5))
    assert (roi.width, roi.height) == (120, 150)


@given(st.integers(-700, 700), st.integers(-500, 500), st.integers(0, 800), st.integers(0, 600))
def test_roi_always_inside_image(x0, y0, w, h):
    roi = roi_from_pepper_box(Box(x0, y0, x0 + w, y0 + h), 640, 480)
    assert 0 <= roi.x0 <= roi.x1 <= 640 and 0 <= roi.y0 <= roi.y1 <= 480


def test_mask_box():
    m = np.zeros((10, 12), bool)
    assert mask_box(m) is None
    m[2:5, 3:9] = True
    assert mask_box(m) == Box(3, 2, 9, 5)
