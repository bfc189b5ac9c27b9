import math

import cv2
import numpy as np
import pytest

from peduncle.recording import decode as D
from tests.recording.factory import colour_payload, depth_payload, expected_colour


def _img(arr_bytes, encoding, w, h, step=0, bigendian=False):
    return D.ImageMsg(0, "cam", False, encoding, w, h, step, bigendian, arr_bytes)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_colour_encodings_give_bgr_or_grey(encoding):
    rgb = np.random.default_rng(1).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    data, step = colour_payload(rgb, encoding)
    out = D.colour_array(_img(data, encoding, 7, 5, step))
    assert np.array_equal(out, expected_colour(rgb, encoding))


def test_row_padding_is_dropped():
    rgb = np.random.default_rng(2).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    padded = np.zeros((4, 5 * 3 + 3), np.uint8)
    padded[:, :15] = rgb.reshape(4, 15)
    out = D.colour_array(_img(padded.tobytes(), "rgb8", 5, 4, step=18))
    assert np.array_equal(out, rgb[:, :, ::-1])


def test_depth_16uc1_little_and_big_endian():
    mm = np.arange(12, dtype=np.uint16).reshape(3, 4) * 100
    little, _ = D.depth_mm(_img(mm.astype("<u2").tobytes(), "16UC1", 4, 3))
    big, _ = D.depth_mm(_img(mm.astype(">u2").tobytes(), "16UC1", 4, 3, bigendian=True))
    assert np.array_equal(little, mm) and np.array_equal(big, mm)


def test_depth_32fc1_metres_to_mm_with_nonfinite_counted():
    mm = np.array([[0, 1234, 65535], [0, 500, 0]], np.uint16)
    data, step = depth_payload(mm, "32FC1")  # the three zeros become nan, inf, nan
    out, nonfinite = D.depth_mm(_img(data, "32FC1", 3, 2, step))
    assert nonfinite == 3
    assert np.array_equal(out, np.where(mm == 65535, 0, mm))  # 65.535 m is beyond storing
    neg = np.array([[-1.0, 70.0, 65.534]], "<f4")  # negative, beyond 65.535 m -> missing
    out, _, out_of_range = D.depth_mm_counted(_img(neg.tobytes(), "32FC1", 3, 1))
    assert out.tolist() == [[0, 0, 65534]] and out_of_range == 2


def test_depth_16uc1_saturated_is_missing_and_counted():
    # a saturated sensor writes 65535 for "too far": a point 65.5 m away would enter the counts
    mm = np.array([[0, 1234, 65535], [65535, 65534, 7]], np.uint16)
    for bigendian in (False, True):
        data = mm.astype(">u2" if bigendian else "<u2").tobytes()
        out, nonfinite, out_of_range = D.depth_mm_counted(
            _img(data, "16UC1", 3, 2, bigendian=bigendian)
        )
        assert out.tolist() == [[0, 1234, 0], [0, 65534, 7]]
        assert (nonfinite, out_of_range) == (0, 2)


def test_size_mismatch_and_unknown_encoding_are_frame_errors():
    with pytest.raises(D.FrameError, match="needs 60 bytes, the message has 59"):
        D.colour_array(_img(b"\0" * 59, "rgb8", 5, 4))
    with pytest.raises(D.FrameError, match="unknown colour encoding 'yuv422'"):
        D.colour_array(_img(b"\0" * 40, "yuv422", 5, 4))
    with pytest.raises(D.FrameError, match="empty"):
        D.depth_mm(_img(b"", "16UC1", 0, 0))
    with pytest.raises(D.FrameError, match="shorter"):
        D.depth_mm(_img(b"\0" * 12, "16UC1", 4, 3, step=4))


def test_image_kind_and_compressed_format():
    assert D.image_kind(_img(b"", "16UC1", 1, 1)) == "depth"
    assert D.image_kind(_img(b"", "bgra8", 1, 1)) == "colour"
    assert D.image_kind(_img(b"", "yuv422", 1, 1)) == "unknown"
    ok, png = cv2.imencode(".png", np.zeros((3, 4, 3), np.uint8))
    img = D.ImageMsg(0, "", True, "", data=png.tobytes())  # no format string: sniffed
    assert D.decode_compressed(img) == ("png", 4, 3)
    assert D.compressed_format(D.ImageMsg(0, "", True, "rgb8; jpeg compressed bgr8")) == "jpeg"
    with pytest.raises(D.FrameError, match="does not decode"):
        D.decode_compressed(D.ImageMsg(0, "", True, "jpeg", data=b"\xff\xd8\xff garbage"))
    with pytest.raises(D.FrameError, match="unknown compressed image format"):
        D.compressed_format(D.ImageMsg(0, "", True, "webp", data=b"RIFF"))


def test_stamps_of_every_family():
    assert D.stamp_ns({"sec": 2, "nanosec": 5}) == 2_000_000_005
    assert D.stamp_ns({"sec": 2, "nsec": 5}) == 2_000_000_005

    class Pb:
        seconds, nanos = 3, 7

    assert D.stamp_ns(Pb()) == 3_000_000_007


def test_calibration_from_ros_and_foxglove_fields():
    ros = {
        "header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "c"},
        "width": 64,
        "height": 48,
        "k": [10.0, 0, 31.5, 0, 11.0, 23.5, 0, 0, 1],
        "d": [0.1] * 5,
        "distortion_model": "plumb_bob",
    }
    fox = {
        "timestamp": {"sec": 1, "nsec": 0},
        "width": 64,
        "height": 48,
        "K": [10.0, 0, 31.5, 0, 11.0, 23.5, 0, 0, 1],
        "D": [],
        "distortion_model": "",
    }
    for msg in (ros, fox):
        c = D.calibration(msg)
        assert (c.fx, c.fy, c.cx, c.cy, c.width, c.stamp_ns) == (10, 11, 31.5, 23.5, 64, 10**9)
    with pytest.raises(D.FrameError, match="not 9"):
        D.calibration({**ros, "k": [1.0] * 4})
    with pytest.raises(D.FrameError, match="unusable"):
        D.calibration({**ros, "k": [0.0] * 9})


def test_quaternion_matrix_is_a_rotation():
    q = (math.sin(0.3), 0.0, 0.0, math.cos(0.3))  # 0.6 rad about x
    r = D.quaternion_matrix(q)
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1)
    assert np.allclose(r[1:, 1:], [[math.cos(0.6), -math.sin(0.6)], [math.sin(0.6), math.cos(0.6)]])
    with pytest.raises(D.FrameError):
        D.quaternion_matrix((0.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("sec", [10**12, -1, 2**63 // 10**9 + 1])
def test_a_timestamp_beyond_int64_nanoseconds_is_a_frame_error(sec):
    with pytest.raises(D.FrameError, match="out of range"):
        D.stamp_ns({"sec": sec, "nsec": 0})
    assert D.stamp_ns({"sec": 1_700_000_000, "nsec": 5}) == 1_700_000_000_000_000_005
