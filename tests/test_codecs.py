"""The dataset codecs against the reference decoders (libpng through OpenCV, and Pillow)."""

import io

import cv2
import numpy as np
import pytest
from PIL import Image

from peduncle.codecs import CodecError, decode_colour, decode_png, encode_png

CASES = [
    ((480, 640, 3), np.uint8),
    ((480, 640), np.uint16),
    ((480, 640), np.uint8),
    ((7, 3), np.uint8),
    ((1, 1, 3), np.uint16),
    ((5, 1), np.uint16),
]


@pytest.mark.parametrize(("shape", "dtype"), CASES)
def test_png_round_trips_through_libpng(shape, dtype):
    img = np.random.default_rng(0).integers(0, np.iinfo(dtype).max + 1, shape, dtype=dtype)
    back = cv2.imdecode(np.frombuffer(encode_png(img), np.uint8), cv2.IMREAD_UNCHANGED)
    assert back.dtype == dtype
    assert np.array_equal(back.reshape(shape), img)


def test_png_colour_is_bgr_in_rgb_out_like_opencv():
    bgr = np.random.default_rng(1).integers(0, 256, (31, 17, 3), dtype=np.uint8)
    ours = np.asarray(Image.open(io.BytesIO(encode_png(bgr))))
    ok, ref = cv2.imencode(".png", bgr)
    assert ok
    assert np.array_equal(ours, np.asarray(Image.open(io.BytesIO(ref.tobytes()))))
    assert np.array_equal(decode_colour(encode_png(bgr)), bgr[..., ::-1])


def test_png_16_bit_depth_reads_the_same_in_pillow():
    depth = np.random.default_rng(2).integers(0, 65536, (9, 13), dtype=np.uint16)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(encode_png(depth)))), depth)
    assert np.array_equal(decode_png(encode_png(depth), np.uint16, "depth"), depth)


def test_png_of_a_view_is_of_its_pixels():
    img = np.random.default_rng(3).integers(0, 256, (40, 60, 3), dtype=np.uint8)[5:30, ::3]
    assert np.array_equal(decode_colour(encode_png(img)), img[..., ::-1])


def test_png_of_other_layouts_goes_through_libpng():
    mask = np.random.default_rng(4).integers(0, 2, (20, 20)).astype(bool).astype(np.uint8)
    bgra = np.zeros((4, 4, 4), np.uint8)
    assert np.array_equal(decode_png(encode_png(mask), np.uint8, "mask"), mask)
    back = cv2.imdecode(np.frombuffer(encode_png(bgra), np.uint8), cv2.IMREAD_UNCHANGED)
    assert back.shape == (4, 4, 4)


def test_png_decode_names_the_frame():
    with pytest.raises(CodecError, match="rec @ 5 depth"):
        decode_png(b"not a png", np.uint16, "rec @ 5 depth")
