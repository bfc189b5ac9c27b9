"""ROS 2 message definitions, as rosbag2 stores them in an MCAP schema record.

These are the standard `sensor_msgs`, `std_msgs`, `geometry_msgs` and `tf2_msgs` definitions
(comments dropped), each followed by the definitions it depends on, so that any ROS 2 MCAP reader
can decode the messages without a ROS installation.
"""

_SEP = "=" * 80

_TIME = """int32 sec
uint32 nanosec"""

_HEADER = """builtin_interfaces/Time stamp
string frame_id"""

_IMAGE = """std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data"""

_COMPRESSED_IMAGE = """std_msgs/Header header
string format
uint8[] data"""

_ROI = """uint32 x_offset
uint32 y_offset
uint32 height
uint32 width
bool do_rectify"""

_CAMERA_INFO = """std_msgs/Header header
uint32 height
uint32 width
string distortion_model
float64[] d
float64[9] k
float64[9] r
float64[12] p
uint32 binning_x
uint32 binning_y
sensor_msgs/RegionOfInterest roi"""

_VECTOR3 = """float64 x
float64 y
float64 z"""

_QUATERNION = """float64 x 0
float64 y 0
float64 z 0
float64 w 1"""

_TRANSFORM = """geometry_msgs/Vector3 translation
geometry_msgs/Quaternion rotation"""

_TRANSFORM_STAMPED = """std_msgs/Header header
string child_frame_id
geometry_msgs/Transform transform"""

_TF_MESSAGE = """geometry_msgs/TransformStamped[] transforms"""


def _with_deps(main: str, *deps: tuple[str, str]) -> str:
    parts = [main]
    for name, text in deps:
        parts.append(f"{_SEP}\nMSG: {name}\n{text}")
    return "\n".join(parts) + "\n"


_HEADER_DEPS = (("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME))

MSGDEFS: dict[str, str] = {
    "sensor_msgs/msg/Image": _with_deps(_IMAGE, *_HEADER_DEPS),
    "sensor_msgs/msg/CompressedImage": _with_deps(_COMPRESSED_IMAGE, *_HEADER_DEPS),
    "sensor_msgs/msg/CameraInfo": _with_deps(
        _CAMERA_INFO, *_HEADER_DEPS, ("sensor_msgs/RegionOfInterest", _ROI)
    ),
    "tf2_msgs/msg/TFMessage": _with_deps(
        _TF_MESSAGE,
        ("geometry_msgs/TransformStamped", _TRANSFORM_STAMPED),
        *_HEADER_DEPS,
        ("geometry_msgs/Transform", _TRANSFORM),
        ("geometry_msgs/Vector3", _VECTOR3),
        ("geometry_msgs/Quaternion", _QUATERNION),
    ),
}
