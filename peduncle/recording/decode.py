"""Decoded camera messages -> plain values and arrays, whatever the message family.

The decoders (``mcap-ros2-support`` for ROS 2 CDR, ``mcap-protobuf-support`` for protobuf,
``json`` for JSON channels, ``rosbags`` for rosbag2 and ROS 1 bags) turn bytes into message
objects; this module reads the fields the ingest needs from any of them: ROS 2 / ROS 1
``sensor_msgs`` (attribute access; rosbags gives arrays as numpy), Foxglove protobuf
(``timestamp.seconds/nanos``) and Foxglove JSON (dicts, ``timestamp.sec/nsec``, base64 data).

Depth compressed by ROS image_transport's ``compressed_depth_image_transport`` (format
``"16UC1; compressedDepth png"``) becomes a raw depth image whose pixels are unpacked when read.
"""

from __future__ import annotations

import base64
import math
import struct
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

# schema name -> what it carries
IMAGE_SCHEMAS = {"sensor_msgs/msg/Image", "sensor_msgs/Image", "foxglove.RawImage"}
COMPRESSED_SCHEMAS = {
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/CompressedImage",
    "foxglove.CompressedImage",
}
CALIBRATION_SCHEMAS = {
    "sensor_msgs/msg/CameraInfo",
    "sensor_msgs/CameraInfo",
    "foxglove.CameraCalibration",
}
TRANSFORM_SCHEMAS = {
    "tf2_msgs/msg/TFMessage",
    "tf2_msgs/TFMessage",
    "foxglove.FrameTransform",
    "foxglove.FrameTransforms",
}

# raw colour encodings: channels, and the cv2 conversion to the BGR (or grey) order PNG wants
COLOUR_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "rgb8": (3, cv2.COLOR_RGB2BGR),
    "bgr8": (3, None),
    "rgba8": (4, cv2.COLOR_RGBA2BGR),
    "bgra8": (4, cv2.COLOR_BGRA2BGR),
    "mono8": (1, None),
}
# depth encodings: bytes per pixel
DEPTH_ENCODINGS = {"16UC1": 2, "mono16": 2, "32FC1": 4}
MAX_DEPTH_MM = 65535
# images claiming more pixels are refused before anything is allocated (ingest.max_image_pixels)
MAX_IMAGE_PIXELS = 50_000_000


class FrameError(ValueError):
    """One message or frame cannot be used; the reason says why."""


def schema_role(schema_name: str | None) -> str | None:
    if schema_name in IMAGE_SCHEMAS:
        return "image"
    if schema_name in COMPRESSED_SCHEMAS:
        return "compressed"
    if schema_name in CALIBRATION_SCHEMAS:
        return "calibration"
    if schema_name in TRANSFORM_SCHEMAS:
        return "transform"
    return None


def _get(msg: Any, name: str, default: Any = None) -> Any:
    if isinstance(msg, dict):
        return msg.get(name, default)
    return getattr(msg, name, default)


MAX_STAMP_NS = 2**63  # int64 nanoseconds: until the year 2262


def stamp_ns(t: Any) -> int:
    """A time from ROS 2 (sec/nanosec), protobuf Timestamp (seconds/nanos) or Foxglove JSON
    (sec/nsec)."""
    if t is None:
        raise FrameError("message has no timestamp")
    for s, n in (("sec", "nanosec"), ("seconds", "nanos"), ("sec", "nsec")):
        sec = _get(t, s)
        if sec is not None:
            nsec = _get(t, n)
            if nsec is None and n != "nsec":
                continue
            ns = int(sec) * 1_000_000_000 + int(nsec or 0)
            if not 0 <= ns < MAX_STAMP_NS:  # the datasets store stamps as int64 nanoseconds
                raise FrameError(f"timestamp {sec} s {nsec or 0} ns is out of range")
            return ns
    raise FrameError(f"unreadable timestamp {t!r}")


def _header_stamp(msg: Any) -> tuple[int, str]:
    header = _get(msg, "header")
    if header is not None:  # ROS 2
        return stamp_ns(_get(header, "stamp")), str(_get(header, "frame_id", "") or "")
    return stamp_ns(_get(msg, "timestamp")), str(_get(msg, "frame_id", "") or "")


def _bytes(data: Any) -> bytes:
    if isinstance(data, str):  # Foxglove JSON: base64
        try:
            return base64.b64decode(data, validate=True)
        except (ValueError, TypeError) as exc:
            raise FrameError(f"image data is not valid base64: {exc}") from exc
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data) if not isinstance(data, bytes) else data
    if isinstance(data, np.ndarray):  # rosbags: uint8[] fields
        return data.tobytes()
    if isinstance(data, list):
        return bytes(data)
    if data is None:
        return b""
    raise FrameError(f"image data of unexpected type {type(data).__name__}")


@dataclass
class ImageMsg:
    """A raw or compressed image message, not yet converted."""

    stamp_ns: int
    frame_id: str
    compressed: bool
    encoding: str  # raw: the pixel encoding; compressed: the format string
    width: int = 0
    height: int = 0
    step: int = 0
    bigendian: bool = False
    data: bytes = b""
    # "compressedDepth png": `data` is ROS compressed_depth_image_transport's payload (a header
    # and a PNG), `encoding` the depth encoding it unpacks to; `quantisation` its header's two
    # inverse-depth parameters (used for 32FC1)
    packing: str = ""
    quantisation: tuple[float, float] = (0.0, 0.0)

    @property
    def label(self) -> str:
        if self.compressed:
            return f"{self.encoding or '?'} compressed image"
        if self.packing:
            return f"{self.width}x{self.height} {self.encoding} ({self.packing})"
        return f"{self.width}x{self.height} {self.encoding}"


def image_msg(msg: Any, compressed: bool) -> ImageMsg:
    stamp, frame_id = _header_stamp(msg)
    data = _bytes(_get(msg, "data"))
    if compressed:
        fmt = str(_get(msg, "format", "") or "")
        if is_compressed_depth(fmt):
            packed = compressed_depth_msg(stamp, frame_id, fmt, data)
            if packed is not None:
                return packed
        return ImageMsg(stamp, frame_id, True, fmt, data=data)
    return ImageMsg(
        stamp,
        frame_id,
        False,
        str(_get(msg, "encoding", "") or ""),
        width=int(_get(msg, "width", 0) or 0),
        height=int(_get(msg, "height", 0) or 0),
        step=int(_get(msg, "step", 0) or 0),
        bigendian=bool(_get(msg, "is_bigendian", 0) or 0),
        data=data,
    )


def image_kind(img: ImageMsg) -> str:
    """'colour' or 'depth' (or 'unknown') from an image's encoding or format."""
    if img.compressed:
        fmt = img.encoding.lower()
        return "depth" if "depth" in fmt else "colour"
    if img.encoding in COLOUR_ENCODINGS:
        return "colour"
    if img.encoding in DEPTH_ENCODINGS:
        return "depth"
    return "unknown"


def check_size(width: int, height: int, max_pixels: int = MAX_IMAGE_PIXELS) -> None:
    """FrameError for an empty image or one claiming more than `max_pixels` pixels."""
    if width <= 0 or height <= 0:
        raise FrameError(f"image size {width}x{height} is empty")
    if width * height > max_pixels:
        raise FrameError(
            f"image claims {width}x{height} = {width * height} pixels, more than the limit of "
            f"{max_pixels} (ingest.max_image_pixels): refused"
        )


def check_raw(img: ImageMsg, kind: str, max_pixels: int = MAX_IMAGE_PIXELS) -> None:
    """Structural checks of a raw image: known encoding, sizes consistent with the data.
    Packed (compressedDepth) depth is unpacked here, so that a broken one fails in walk 1."""
    if img.packing:
        unpack_depth(img, max_pixels)
        return
    table = COLOUR_ENCODINGS if kind == "colour" else DEPTH_ENCODINGS
    if img.encoding not in table:
        raise FrameError(
            f"unknown {kind} encoding {img.encoding!r} (supported: {', '.join(table)})"
        )
    bpp = table[img.encoding][0] if kind == "colour" else table[img.encoding]
    check_size(img.width, img.height, max_pixels)
    step = img.step or img.width * bpp
    if step < img.width * bpp:
        raise FrameError(
            f"row step {step} is shorter than {img.width} px x {bpp} bytes ({img.encoding})"
        )
    need = step * img.height
    if len(img.data) != need:
        raise FrameError(
            f"image size mismatch: {img.width}x{img.height} {img.encoding} with "
            f"step {step} needs {need} bytes, the message has {len(img.data)}"
        )


def _rows(img: ImageMsg, bpp: int, dtype: str) -> np.ndarray:
    step = img.step or img.width * bpp
    buf = np.frombuffer(img.data, np.uint8).reshape(img.height, step)[:, : img.width * bpp]
    return buf.view(dtype) if dtype != "u1" else buf


def colour_array(img: ImageMsg, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Raw colour -> uint8 array in the channel order cv2 encodes (BGR, or grey)."""
    check_raw(img, "colour", max_pixels)
    channels, conversion = COLOUR_ENCODINGS[img.encoding]
    arr = _rows(img, channels, "u1").reshape(img.height, img.width, channels)
    if channels == 1:
        return arr[:, :, 0]
    if conversion is None:
        return arr
    return cv2.cvtColor(arr, conversion)


def depth_mm(img: ImageMsg, max_pixels: int = MAX_IMAGE_PIXELS) -> tuple[np.ndarray, int]:
    """Raw depth -> (uint16 millimetres, 0 = missing; number of NaN/inf pixels set to 0)."""
    mm, nonfinite, _ = depth_mm_counted(img, max_pixels)
    return mm, nonfinite


def depth_mm_counted(
    img: ImageMsg, max_pixels: int = MAX_IMAGE_PIXELS
) -> tuple[np.ndarray, int, int]:
    """depth_mm, and the number of out-of-range pixels set to 0 = missing (negative, or at or
    beyond 65.535 m: 16UC1's 65535 is a saturated sensor's "too far", never a distance), so
    that no changed pixel goes uncounted."""
    if img.packing:
        arr = unpack_depth(img, max_pixels)
        if img.encoding in ("16UC1", "mono16"):
            return _saturated_missing(arr)
        return _metres_to_mm(_inverse_depth_metres(arr, img.quantisation))
    check_raw(img, "depth", max_pixels)
    order = ">" if img.bigendian else "<"
    if img.encoding in ("16UC1", "mono16"):
        arr = _rows(img, 2, f"{order}u2").reshape(img.height, img.width)
        return _saturated_missing(np.array(arr, dtype=np.uint16))
    return _metres_to_mm(_rows(img, 4, f"{order}f4").reshape(img.height, img.width))


def _saturated_missing(mm: np.ndarray) -> tuple[np.ndarray, int, int]:
    saturated = mm == MAX_DEPTH_MM
    mm[saturated] = 0
    return mm, 0, int(np.count_nonzero(saturated))


def _metres_to_mm(metres: np.ndarray) -> tuple[np.ndarray, int, int]:
    finite = np.isfinite(metres)
    nonfinite = int(finite.size - np.count_nonzero(finite))
    mm = np.where(finite, metres, 0.0) * 1000.0
    mm = np.rint(mm)
    out_of_range = (mm < 0) | (mm >= MAX_DEPTH_MM)
    mm = np.where(out_of_range, 0, mm).astype(np.uint16)
    return mm, nonfinite, int(np.count_nonzero(out_of_range))


# compressed_depth_image_transport's ConfigHeader before the PNG: int32 format (0: INV_DEPTH),
# float32 depthParam[2] (inverse-depth quantisation, used for 32FC1), little-endian as written
# on the robot's x86 / ARM computers
COMPRESSED_DEPTH_HEADER = struct.Struct("<iff")
COMPRESSED_DEPTH_FORMATS = ("16UC1; compressedDepth png", "32FC1; compressedDepth png")
_PNG = b"\x89PNG\r\n\x1a\n"


def is_compressed_depth(fmt: str) -> bool:
    return "compresseddepth" in fmt.lower()


def compressed_depth_msg(stamp: int, frame_id: str, fmt: str, data: bytes) -> ImageMsg | None:
    """A compressedDepth message as packed raw depth (size from the PNG header, pixels unpacked
    when read); None when its format is one this module does not unpack (e.g. rvl), so that it
    stays a compressed image of unknown kind. A broken payload is a FrameError."""
    encoding, _, rest = fmt.partition(";")
    encoding = encoding.strip()
    compression = rest.lower().replace("compresseddepth", "").strip() or "png"  # older: no name
    if compression != "png" or encoding not in ("16UC1", "mono16", "32FC1"):
        return None
    head = COMPRESSED_DEPTH_HEADER.size
    if len(data) <= head:
        raise FrameError(
            f"{fmt!r} depth of {len(data)} bytes: shorter than its {head}-byte header and a PNG"
        )
    _, quant_a, quant_b = COMPRESSED_DEPTH_HEADER.unpack_from(data)
    size = encoded_size(data[head:]) if data[head : head + 8] == _PNG else None
    if size is None:
        raise FrameError(
            f"{fmt!r} depth: no PNG after the {head}-byte header (it starts with "
            f"{data[head : head + 8]!r})"
        )
    return ImageMsg(
        stamp,
        frame_id,
        False,
        encoding,
        width=size[0],
        height=size[1],
        step=size[0] * 2,
        data=data,
        packing="compressedDepth png",
        quantisation=(quant_a, quant_b),
    )


def unpack_depth(img: ImageMsg, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """The 16-bit image of packed (compressedDepth) depth: millimetres for 16UC1, quantised
    inverse depth for 32FC1; checked against the size its header claims."""
    what = f"{img.encoding} compressedDepth png depth"
    check_size(img.width, img.height, max_pixels)
    png = np.frombuffer(img.data, np.uint8, offset=COMPRESSED_DEPTH_HEADER.size)
    arr = cv2.imdecode(png, cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise FrameError(f"{what}: its PNG ({png.size} bytes) does not decode")
    if arr.dtype != np.uint16 or arr.ndim != 2:
        raise FrameError(
            f"{what}: its PNG is {arr.dtype} with {1 if arr.ndim == 2 else arr.shape[2]} "
            "channel(s), not 16-bit grey"
        )
    if arr.shape != (img.height, img.width):
        raise FrameError(
            f"{what}: its PNG is {arr.shape[1]}x{arr.shape[0]}, its header {img.width}x{img.height}"
        )
    return arr


def _inverse_depth_metres(arr: np.ndarray, quantisation: tuple[float, float]) -> np.ndarray:
    """32FC1 compressedDepth: metres = A / (v - B) (0: no depth, kept 0 = missing), as
    compressed_depth_image_transport decodes it."""
    a, b = (np.float32(q) for q in quantisation)
    v = arr.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        metres = np.where(arr > 0, a / (v - b), np.float32(0))
    return metres


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def encoded_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) a PNG or JPEG header claims, read without decoding; None when the data
    is neither or its header is cut short."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        width, height = struct.unpack(">II", data[16:24])
        return int(width), int(height)
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _JPEG_SOF:
            if i + 9 > len(data):
                return None
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return int(width), int(height)
        if marker == 0xDA or length < 2:  # start of scan before any frame header
            return None
        i += 2 + length
    return None


def check_encoded(data: bytes, what: str, max_pixels: int = MAX_IMAGE_PIXELS) -> None:
    """Refuse a PNG/JPEG whose header claims an empty or too large image, before decoding."""
    size = encoded_size(data)
    if size is not None:
        try:
            check_size(*size, max_pixels)
        except FrameError as exc:
            raise FrameError(f"{what}: {exc}") from None


def compressed_format(img: ImageMsg) -> str:
    """'jpeg' or 'png', from the format string or, failing that, the data's signature."""
    fmt = img.encoding.lower()
    if "jpeg" in fmt or "jpg" in fmt:
        return "jpeg"
    if "png" in fmt:
        return "png"
    if img.data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if img.data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    raise FrameError(f"unknown compressed image format {img.encoding!r} (supported: jpeg, png)")


def decode_compressed(img: ImageMsg, max_pixels: int = MAX_IMAGE_PIXELS) -> tuple[str, int, int]:
    """(format, width, height) of a compressed colour image, decoding it to make sure it is
    whole (after checking the size its header claims)."""
    fmt, arr = compressed_array(img, max_pixels)
    return fmt, int(arr.shape[1]), int(arr.shape[0])


def compressed_array(img: ImageMsg, max_pixels: int = MAX_IMAGE_PIXELS) -> tuple[str, np.ndarray]:
    """(format, decoded pixels) of a compressed colour image, its claimed size checked first."""
    fmt = compressed_format(img)
    check_encoded(img.data, f"{fmt} data", max_pixels)
    arr = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise FrameError(f"{fmt} data ({len(img.data)} bytes) does not decode")
    return fmt, arr


@dataclass(frozen=True)
class Calibration:
    stamp_ns: int
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str
    distortion: tuple[float, ...]


def calibration(msg: Any) -> Calibration:
    stamp, _ = _header_stamp(msg)
    k = _get(msg, "k")
    k = _get(msg, "K") if k is None else k  # ROS 2: k, d; Foxglove: K, D
    d = _get(msg, "d")
    d = _get(msg, "D") if d is None else d
    k = [float(v) for v in (k if k is not None else [])]
    if len(k) != 9:
        raise FrameError(f"calibration K has {len(k)} values, not 9")
    fx, fy, cx, cy = k[0], k[4], k[2], k[5]
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
        raise FrameError(f"calibration has unusable intrinsics fx={fx} fy={fy} cx={cx} cy={cy}")
    return Calibration(
        stamp,
        int(_get(msg, "width", 0) or 0),
        int(_get(msg, "height", 0) or 0),
        fx,
        fy,
        cx,
        cy,
        str(_get(msg, "distortion_model", "") or ""),
        tuple(float(v) for v in (d if d is not None else [])),
    )


@dataclass(frozen=True)
class Transform:
    stamp_ns: int
    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]  # quaternion x, y, z, w


def _vec(v: Any, names: str) -> tuple[float, ...]:
    return tuple(float(_get(v, n, 0.0) or 0.0) for n in names)


def transforms(msg: Any, schema_name: str) -> list[Transform]:
    out = []
    if schema_name.startswith("tf2_msgs"):
        for t in _get(msg, "transforms", []) or []:
            header = _get(t, "header")
            tr = _get(t, "transform")
            out.append(
                Transform(
                    stamp_ns(_get(header, "stamp")),
                    str(_get(header, "frame_id", "")),
                    str(_get(t, "child_frame_id", "")),
                    _vec(_get(tr, "translation"), "xyz"),
                    _vec(_get(tr, "rotation"), "xyzw"),
                )
            )
        return out
    items = _get(msg, "transforms", None) if schema_name == "foxglove.FrameTransforms" else [msg]
    for t in items or []:
        out.append(
            Transform(
                stamp_ns(_get(t, "timestamp")),
                str(_get(t, "parent_frame_id", "")),
                str(_get(t, "child_frame_id", "")),
                _vec(_get(t, "translation"), "xyz"),
                _vec(_get(t, "rotation"), "xyzw"),
            )
        )
    return out


def quaternion_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    x, y, z, w = q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0 or not math.isfinite(n):
        raise FrameError(f"transform rotation {q} is not a rotation")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
