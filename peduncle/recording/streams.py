"""Which topics of a recording are the colour, depth and calibration streams.

Order of preference for each: the name given (option or config), then the default names the
robot (and the simulator) use, then discovery by schema and image encoding. Discovery wants
exactly one candidate; none or several is an error that lists what the recording holds.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from ..config import IngestConfig
from .decode import COLOUR_ENCODINGS, COMPRESSED_DEPTH_FORMATS, DEPTH_ENCODINGS
from .reader import RecordingError

DEFAULT_COLOUR_TOPICS = ("/camera/color/image_raw", "/camera/color/image_raw/compressed")
DEFAULT_DEPTH_TOPICS = (
    "/camera/aligned_depth_to_color/image_raw",
    "/camera/aligned_depth_to_color/image_raw/compressedDepth",
)
DEFAULT_INFO_TOPICS = ("/camera/color/camera_info",)

ROLES = ("colour", "depth", "calibration")
_OPTION = {
    "colour": "--colour-topic (ingest.colour_topic)",
    "depth": "--depth-topic (ingest.depth_topic)",
    "calibration": "--info-topic (ingest.info_topic)",
}
_WANT = {
    "colour": "sensor_msgs/msg/Image (" + "/".join(COLOUR_ENCODINGS) + "), "
    "sensor_msgs/msg/CompressedImage, foxglove.RawImage or foxglove.CompressedImage",
    "depth": "sensor_msgs/msg/Image or foxglove.RawImage (" + "/".join(DEPTH_ENCODINGS) + "), "
    "or sensor_msgs/msg/CompressedImage (" + " / ".join(map(repr, COMPRESSED_DEPTH_FORMATS)) + ")",
    "calibration": "sensor_msgs/msg/CameraInfo or foxglove.CameraCalibration",
}


@dataclass
class TopicInfo:
    topic: str
    schema_name: str | None
    message_encoding: str
    role: str | None  # image | compressed | calibration | transform | None
    messages: int = 0
    decode_error: str | None = None  # why its messages cannot be decoded at all
    kinds: Counter = field(default_factory=Counter)  # image kinds seen: colour / depth / unknown
    encodings: Counter = field(default_factory=Counter)
    first_error: str | None = None  # why its first message that failed did (said if none read)

    @property
    def kind(self) -> str | None:
        """What the topic carries: colour, depth, calibration, transform, or None."""
        if self.role == "compressed":
            return "depth" if self.kinds.get("depth") else "colour"
        if self.role == "image":
            known = {k: n for k, n in self.kinds.items() if k != "unknown"}
            return max(known, key=known.get) if known else None
        return self.role

    def describe(self) -> str:
        enc = f" [{', '.join(sorted(self.encodings))}]" if self.encodings else ""
        return (
            f"{self.topic} ({self.schema_name or 'no schema'}, {self.message_encoding}"
            f"{enc}, {self.messages} msg)"
        )


@dataclass(frozen=True)
class Streams:
    colour: str
    depth: str
    calibration: str
    # what the recording also holds for a role chosen by default: "colour topic(s) ... not
    # ingested" (a second camera's images would otherwise go unmentioned)
    passed_over: tuple[str, ...] = ()


def _fits(info: TopicInfo, role: str) -> bool:
    if info.decode_error:
        return False
    if role == "depth" and info.role == "compressed" and not _unpacked(info):
        return False  # compressed depth in a form not unpacked (e.g. compressedDepth rvl)
    return info.kind == role


def _unpacked(info: TopicInfo) -> bool:
    """Whether a compressed topic's depth messages came out as raw depth (compressedDepth png
    gives a depth encoding; other forms keep their format string)."""
    return any(e in DEPTH_ENCODINGS for e in info.encodings)


def _explain_unfit(path: str, info: TopicInfo, role: str) -> str:
    if info.decode_error:
        return f"{path}: {info.decode_error}"
    if info.role in ("image", "compressed") and info.kind is None and not info.kinds:
        first = f"; the first: {info.first_error}" if info.first_error else ""
        return (
            f"{path}: topic {info.topic}: none of its {info.messages} message(s) decodes as "
            f"an image (schema {info.schema_name}: other fields than the standard one, or "
            f"damaged messages{first})"
        )
    if info.role in ("image", "compressed") and info.kind is None:
        return (
            f"{path}: topic {info.topic}: image encoding(s) {sorted(info.encodings)} are "
            f"unknown (colour: {', '.join(COLOUR_ENCODINGS)}; depth: "
            f"{', '.join(DEPTH_ENCODINGS)})"
        )
    if role == "depth" and info.role == "compressed" and info.kind == "depth":
        return (
            f"{path}: topic {info.topic}: compressed depth format(s) {sorted(info.encodings)} "
            f"not supported (supported: {', '.join(map(repr, COMPRESSED_DEPTH_FORMATS))})"
        )
    return (
        f"{path}: topic {info.topic} carries {info.schema_name or 'no schema'}"
        f"{' ' + info.kind if info.kind else ''}, not {role} (want {_WANT[role]})"
    )


def select_streams(path: str, topics: dict[str, TopicInfo], cfg: IngestConfig) -> Streams:
    given = {"colour": cfg.colour_topic, "depth": cfg.depth_topic, "calibration": cfg.info_topic}
    defaults = {
        "colour": DEFAULT_COLOUR_TOPICS,
        "depth": DEFAULT_DEPTH_TOPICS,
        "calibration": DEFAULT_INFO_TOPICS,
    }
    chosen: dict[str, str] = {}
    passed_over: list[str] = []
    missing: list[str] = []
    ambiguous: list[str] = []
    for role in ROLES:
        name = given[role]
        if name:
            if name not in topics:
                raise RecordingError(
                    f"{path}: {role} topic {name!r} is not in the recording; "
                    f"it has: {_listing(topics)}"
                )
            if not _fits(topics[name], role):
                raise RecordingError(_explain_unfit(path, topics[name], role))
            chosen[role] = name
            continue
        default = next((t for t in defaults[role] if t in topics), None)
        if default is not None:
            if not _fits(topics[default], role):
                raise RecordingError(_explain_unfit(path, topics[default], role))
            chosen[role] = default
            others = sorted(t for t, info in topics.items() if t != default and _fits(info, role))
            if others:
                passed_over.append(
                    f"{role} topic(s) {', '.join(others)} not ingested: {default} was read "
                    f"(choose another with {_OPTION[role]})"
                )
            continue
        candidates = sorted(t for t, info in topics.items() if _fits(info, role))
        if len(candidates) == 1:
            chosen[role] = candidates[0]
        elif not candidates:
            unfit = [
                info
                for info in topics.values()
                if info.decode_error and info.role in _roles_for(role)
            ]
            if len(unfit) == 1:  # the only stream of that type cannot be decoded: say so
                raise RecordingError(_explain_unfit(path, unfit[0], role))
            missing.append(f"{role} (want {_WANT[role]})")
        else:
            ambiguous.append(f"{role}: {', '.join(candidates)} (choose one with {_OPTION[role]})")
    if missing:
        raise RecordingError(
            f"{path}: missing stream(s): {'; '.join(missing)}. The recording "
            f"has: {_listing(topics)}"
        )
    if ambiguous:
        raise RecordingError(f"{path}: several candidate streams for {'; '.join(ambiguous)}")
    if len(set(chosen.values())) < 3:
        raise RecordingError(f"{path}: one topic chosen for two streams: {chosen}")
    return Streams(chosen["colour"], chosen["depth"], chosen["calibration"], tuple(passed_over))


def _roles_for(role: str) -> tuple[str, ...]:
    return {
        "colour": ("image", "compressed"),
        "depth": ("image",),
        "calibration": ("calibration",),
    }[role]


def _listing(topics: dict[str, TopicInfo]) -> str:
    if not topics:
        return "no topics at all"
    return "; ".join(topics[t].describe() for t in sorted(topics))
