#!/usr/bin/env python3
"""Write the ROS 2 message fixtures of `vista::ros2::msgs` (tests/ros2_msgs.rs) with an outside
serializer: the pure-Python `rosbags` CDR serializers and its Jazzy typestore.

    pip install rosbags numpy pillow
    python tools/make_ros2_fixtures.py

For each case, `tests/fixtures/ros2/<case>.cdr` holds the bytes `serialize_cdr` gives (plain
CDR, little-endian, with the 4-byte encapsulation header), and `messages.json` holds:
- `cases`: per case, the message type and its field values as `deserialize_cdr` reads them
  back, so the Rust side can build the same message and compare bytes in both directions.
  Byte arrays are lists of integers; floats are strings of their shortest round-trip decimal
  (`repr`), because serde_json's default float parser is not correctly rounded (one ulp off
  for some values) and Rust's `str::parse` is;
- `big_endian`: cases also written big-endian (`<case>.be.cdr`), which a reader must accept
  and decode to the same values;
- `type_hashes`: each type's RIHS01 type hash (`hash_rihs01`), the last component of the
  rmw_zenoh key expression of a topic of that type.

Values are chosen to exercise the padding rules: strings of lengths that leave the next
`float64` unaligned, odd-sized byte arrays, empty and non-empty nested sequences.
Deterministic: a rerun with the same library versions writes the same bytes.
"""
import io
import json
import os

import numpy as np
from PIL import Image as PilImage
from rosbags.typesys import Stores, get_typestore

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "fixtures", "ros2")
TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types

TYPES = [
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CompressedImage",
    "nav_msgs/msg/Odometry",
    "std_msgs/msg/Bool",
    "std_msgs/msg/Float32MultiArray",
    "geometry_msgs/msg/Twist",
]


def header(sec, nanosec, frame_id):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
    )


def vec3(x, y, z):
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def twist(lin, ang):
    return T["geometry_msgs/msg/Twist"](linear=vec3(*lin), angular=vec3(*ang))


def jpeg():
    """A real 8×6 JPEG, so the bytes are what a camera driver would send."""
    img = PilImage.new("RGB", (8, 6))
    img.putdata([(30 * (i % 8), 40 * (i // 8), 90) for i in range(48)])
    b = io.BytesIO()
    img.save(b, "JPEG", quality=90)
    return b.getvalue()


def cases():
    rgb = np.arange(4 * 3 * 3, dtype=np.uint8) * 7  # 4 wide, 3 high, rgb8
    bgr = np.arange(3 * 2 * 3 + 2 * 2, dtype=np.uint8)[::-1].copy()  # 3 wide, 2 high, step 11
    cov = np.array([0.001 * (i + 1) if i % 7 == 0 else 0.0 for i in range(36)], dtype=np.float64)
    dim = T["std_msgs/msg/MultiArrayDimension"]
    layout = T["std_msgs/msg/MultiArrayLayout"]
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=1.5, y=-2.25, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.38268343236508984, w=0.9238795325112867),
    )
    yield "image_rgb8", "sensor_msgs/msg/Image", T["sensor_msgs/msg/Image"](
        header=header(1_700_000_000, 123_456_789, "camera"),
        height=3, width=4, encoding="rgb8", is_bigendian=0, step=12, data=rgb,
    )
    yield "image_bgr8_padded_rows", "sensor_msgs/msg/Image", T["sensor_msgs/msg/Image"](
        header=header(7, 5, "cam_optical_frame"),
        height=2, width=3, encoding="bgr8", is_bigendian=0, step=11, data=bgr,
    )
    yield "compressed_jpeg", "sensor_msgs/msg/CompressedImage", T["sensor_msgs/msg/CompressedImage"](
        header=header(1_700_000_001, 0, "camera"), format="jpeg", data=np.frombuffer(jpeg(), dtype=np.uint8),
    )
    yield "compressed_empty_frame_id", "sensor_msgs/msg/CompressedImage", T["sensor_msgs/msg/CompressedImage"](
        header=header(0, 999_999_999, ""), format="rgb8; jpeg compressed bgr8", data=np.array([255, 216, 255], dtype=np.uint8),
    )
    yield "odometry", "nav_msgs/msg/Odometry", T["nav_msgs/msg/Odometry"](
        header=header(1_700_000_002, 250_000_000, "odom"),
        child_frame_id="base",  # 5 bytes with its NUL: the pose's float64s need padding
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist((0.3, 0.0, 0.0), (0.0, 0.0, -0.5)), covariance=cov[::-1].copy()),
    )
    yield "bool_true", "std_msgs/msg/Bool", T["std_msgs/msg/Bool"](data=True)
    yield "bool_false", "std_msgs/msg/Bool", T["std_msgs/msg/Bool"](data=False)
    # The authors' /waypoint: no layout, [dx, dy, cos ψ, sin ψ] in metres.
    yield "waypoint", "std_msgs/msg/Float32MultiArray", T["std_msgs/msg/Float32MultiArray"](
        layout=layout(dim=[], data_offset=0), data=np.array([0.1, -0.05, 0.99875, -0.0499792], dtype=np.float32),
    )
    yield "multiarray_2d", "std_msgs/msg/Float32MultiArray", T["std_msgs/msg/Float32MultiArray"](
        layout=layout(dim=[dim(label="waypoints", size=2, stride=8), dim(label="xy_cos_sin", size=4, stride=4)], data_offset=1),
        data=np.array([0.0, 1.0, 2.5, -3.75, 1e-3, 0.5, 0.25, -0.125, 7.0], dtype=np.float32),
    )
    yield "twist", "geometry_msgs/msg/Twist", twist((0.4, 0.0, 0.0), (0.0, 0.0, 1.2))
    yield "twist_zero", "geometry_msgs/msg/Twist", twist((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def plain(v):
    """A deserialized rosbags message as JSON values (floats as exact decimal strings)."""
    if isinstance(v, np.ndarray):
        return [plain(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, (np.integer, np.floating, np.bool_)):
        return plain(v.item())
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (bool, int, str)):
        return v
    return {f: plain(getattr(v, f)) for f in v.__dataclass_fields__ if f != "__msgtype__"}


def main():
    os.makedirs(ROOT, exist_ok=True)
    out = {"generator": "tools/make_ros2_fixtures.py", "cases": {}, "big_endian": [], "type_hashes": {}}
    be = {"image_rgb8", "odometry", "multiarray_2d", "twist"}
    for name, typ, msg in cases():
        data = bytes(TS.serialize_cdr(msg, typ, little_endian=True))
        assert bytes(TS.serialize_cdr(TS.deserialize_cdr(data, typ), typ)) == data
        with open(os.path.join(ROOT, f"{name}.cdr"), "wb") as f:
            f.write(data)
        out["cases"][name] = {"type": typ, "value": plain(TS.deserialize_cdr(data, typ))}
        if name in be:
            with open(os.path.join(ROOT, f"{name}.be.cdr"), "wb") as f:
                f.write(bytes(TS.serialize_cdr(msg, typ, little_endian=False)))
            out["big_endian"].append(name)
    out["big_endian"].sort()
    for typ in TYPES:
        out["type_hashes"][typ] = TS.hash_rihs01(typ)
    with open(os.path.join(ROOT, "messages.json"), "w") as f:
        json.dump(out, f, indent=1, sort_keys=True)
        f.write("\n")
    print(f"wrote {len(out['cases'])} cases to {ROOT}")


if __name__ == "__main__":
    main()
