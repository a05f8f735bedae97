#!/usr/bin/env python3
"""Writes ros2/tests/fixtures/: CDR samples made by the `rosbags` serializer (the ROS 2 Jazzy
message definitions), so the ros2 crate is checked against an encoder nobody here wrote.
Usage: python3 -m venv .venv && .venv/bin/pip install rosbags && .venv/bin/python scripts/ros2-fixtures.py
"""
import json
import math
import pathlib
import struct

import numpy as np
from rosbags.typesys import Stores, get_typestore

ts = get_typestore(Stores.ROS2_JAZZY)
T = ts.types
out = pathlib.Path(__file__).resolve().parent.parent / "ros2" / "tests" / "fixtures"
out.mkdir(parents=True, exist_ok=True)
expected = {}


def header(frame, sec=1750000000, nanosec=123456789):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame
    )


def write(name, msg, typename, big_endian=False):
    data = ts.serialize_cdr(msg, typename, little_endian=not big_endian)
    (out / f"{name}.cdr").write_bytes(bytes(data))


def field(name, offset, datatype):
    return T["sensor_msgs/msg/PointField"](name=name, offset=offset, datatype=datatype, count=1)


# A Livox-like cloud: x y z float32, intensity float32, tag u8, line u8, timestamp float64;
# point_step 26 (unaligned), little endian, one NaN return.
pts = [(1.0, -2.0, 0.5), (3.25, 0.0, -0.25), (float("nan"), 1.0, 1.0), (-4.5, 2.5, 1.75)]
buf = b"".join(struct.pack("<ffffBBd", x, y, z, 10.0, 0, 1, 0.5) for x, y, z in pts)
cloud = T["sensor_msgs/msg/PointCloud2"](
    header=header("livox_frame"), height=1, width=len(pts),
    fields=[field("x", 0, 7), field("y", 4, 7), field("z", 8, 7), field("intensity", 12, 7),
            field("tag", 16, 2), field("line", 17, 2), field("timestamp", 18, 8)],
    is_bigendian=False, point_step=26, row_step=26 * len(pts),
    data=np.frombuffer(buf, dtype=np.uint8), is_dense=False)
write("cloud_livox_le", cloud, "sensor_msgs/msg/PointCloud2")
expected["cloud_livox_le"] = {"points": [p for p in pts if not math.isnan(p[0])], "skipped": 1,
                              "frame_id": "livox_frame"}

# An organized 2x2 cloud, float64 z before x and y, big endian payload and CDR.
pts2 = [(0.5, 0.25, 2.0), (1.5, -0.75, 0.0), (2.5, 1.25, -1.0), (3.5, 0.0, 0.125)]
buf = b"".join(struct.pack(">dHdd", z, 7, x, y) for x, y, z in pts2)
cloud2 = T["sensor_msgs/msg/PointCloud2"](
    header=header("os_sensor"), height=2, width=2,
    fields=[field("z", 0, 8), field("ring", 8, 4), field("x", 10, 8), field("y", 18, 8)],
    is_bigendian=True, point_step=26, row_step=52,
    data=np.frombuffer(buf, dtype=np.uint8), is_dense=True)
write("cloud_organized_be", cloud2, "sensor_msgs/msg/PointCloud2", big_endian=True)
expected["cloud_organized_be"] = {"points": pts2, "skipped": 0, "frame_id": "os_sensor"}

# A cloud without z.
cloud3 = T["sensor_msgs/msg/PointCloud2"](
    header=header("flat"), height=1, width=1, fields=[field("x", 0, 7), field("y", 4, 7)],
    is_bigendian=False, point_step=8, row_step=8,
    data=np.frombuffer(struct.pack("<ff", 1.0, 2.0), dtype=np.uint8), is_dense=True)
write("cloud_no_z", cloud3, "sensor_msgs/msg/PointCloud2")

V3 = T["geometry_msgs/msg/Vector3"]
yaw = 0.75
odom = T["nav_msgs/msg/Odometry"](
    header=header("odom"), child_frame_id="base_link",
    pose=T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=1.5, y=-0.5, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))),
        covariance=np.arange(36, dtype=np.float64)),
    twist=T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=V3(x=0.4, y=0.1, z=0.0), angular=V3(x=0.0, y=0.0, z=-0.2)),
        covariance=np.zeros(36, dtype=np.float64)))
write("odometry", odom, "nav_msgs/msg/Odometry")
expected["odometry"] = {"x": 1.5, "y": -0.5, "yaw": yaw, "vx": 0.4, "vy": 0.1, "wz": -0.2,
                        "child_frame_id": "base_link"}

twist = T["geometry_msgs/msg/Twist"](linear=V3(x=0.5, y=-0.125, z=0.0), angular=V3(x=0.0, y=0.0, z=0.3))
write("twist", twist, "geometry_msgs/msg/Twist")
stamped = T["geometry_msgs/msg/TwistStamped"](header=header("base_link", 12, 34), twist=twist)
write("twist_stamped", stamped, "geometry_msgs/msg/TwistStamped")
expected["twist"] = {"vx": 0.5, "vy": -0.125, "wz": 0.3}

goal = T["geometry_msgs/msg/PoseStamped"](
    header=header("odom"),
    pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=3.0, y=0.5, z=0.0),
                                     orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
write("goal_pose", goal, "geometry_msgs/msg/PoseStamped")
expected["goal_pose"] = {"x": 3.0, "y": 0.5, "frame_id": "odom"}

expected["hashes"] = {n: ts.hash_rihs01(n) for n in (
    "sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Odometry", "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/PoseStamped")}
(out / "expected.json").write_text(json.dumps(expected, indent=1) + "\n")
print(f"wrote {out}")

# A rosbag2 MCAP recording: the perception fixture's reference frame (base frame, x y z as
# float64 so the values are the CSV's exactly) on /points twice, little and big endian
# with an intensity field, odometry on /odom and a goal on /goal_pose.
import shutil
from rosbags.rosbag2 import StoragePlugin, Writer

root = pathlib.Path(__file__).resolve().parent.parent
csv = [tuple(float(v) for v in line.split(",")) for line in
       (root / "tests/fixtures/perception/frame_0000.csv").read_text().split()]
bag_dir = root / "tests" / "fixtures" / "ros2_bag"
if bag_dir.exists():
    shutil.rmtree(bag_dir)


def f64_cloud(points, big_endian):
    fmt = ">dddf" if big_endian else "<dddf"
    data = b"".join(struct.pack(fmt, x, y, z, 7.0) for x, y, z in points)
    return T["sensor_msgs/msg/PointCloud2"](
        header=header("base_link"), height=1, width=len(points),
        fields=[field("x", 0, 8), field("y", 8, 8), field("z", 16, 8), field("intensity", 24, 7)],
        is_bigendian=big_endian, point_step=28, row_step=28 * len(points),
        data=np.frombuffer(data, dtype=np.uint8), is_dense=True)


with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
    pc = w.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
    od = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
    gp = w.add_connection("/goal_pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
    t0 = 1_750_000_000_000_000_000
    w.write(gp, t0, ts.serialize_cdr(goal, "geometry_msgs/msg/PoseStamped"))
    for k in range(4):
        w.write(od, t0 + k * 50_000_000, ts.serialize_cdr(odom, "nav_msgs/msg/Odometry"))
    w.write(pc, t0 + 100_000_000, ts.serialize_cdr(f64_cloud(csv, False), "sensor_msgs/msg/PointCloud2"))
    w.write(pc, t0 + 200_000_000, ts.serialize_cdr(f64_cloud(csv, True), "sensor_msgs/msg/PointCloud2", little_endian=False))
mcap = next(bag_dir.glob("*.mcap"))
mcap.rename(root / "tests" / "fixtures" / "ros2_bag.mcap")
shutil.rmtree(bag_dir)
print("wrote tests/fixtures/ros2_bag.mcap")
