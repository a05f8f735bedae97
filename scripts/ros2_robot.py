#!/usr/bin/env python3
"""A ROS 2 robot on Zenoh, written with code nobody in this project wrote: message bytes
from the `rosbags` CDR serializer (ROS 2 Jazzy definitions), Zenoh from the official Python
binding. It publishes PointCloud2 and Odometry as a robot with rmw_zenoh (or behind
zenoh-bridge-ros2dds) would, integrates the Twist / TwistStamped commands the agent sends,
and sends a goal 3 m ahead on /goal_pose, past a pole 1 m ahead. Prints one JSON line;
exits 0 when the goal was reached without touching the pole.

Usage: ros2_robot.py --connect tcp/127.0.0.1:PORT --format rmw_zenoh|bridge
                     --cmd-type Twist|TwistStamped [--attachment current|keyed]
"""
import argparse
import json
import math
import struct
import sys
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

POLE, POLE_R, ROBOT_R, MOUNT_Z, GOAL = (1.0, 0.05), 0.15, 0.25, 0.5, (3.0, 0.0)

ts = get_typestore(Stores.ROS2_JAZZY)
T = ts.types
DDS = {
    "sensor_msgs/msg/PointCloud2": "sensor_msgs::msg::dds_::PointCloud2_",
    "nav_msgs/msg/Odometry": "nav_msgs::msg::dds_::Odometry_",
    "geometry_msgs/msg/PoseStamped": "geometry_msgs::msg::dds_::PoseStamped_",
    "geometry_msgs/msg/Twist": "geometry_msgs::msg::dds_::Twist_",
    "geometry_msgs/msg/TwistStamped": "geometry_msgs::msg::dds_::TwistStamped_",
}


def key(args, topic, typename):
    if args.format == "bridge":
        return topic.strip("/")
    return f"0/{topic.strip('/')}/{DDS[typename]}/{ts.hash_rihs01(typename)}"


def header(frame):
    now = time.time_ns()
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=now // 10**9, nanosec=now % 10**9), frame_id=frame)


def scan(pose):
    pts = []
    for k in range(720):
        a = pose[2] + math.radians(k * 0.5)
        dx, dy = math.cos(a), math.sin(a)
        ox, oy = pose[0] - POLE[0], pose[1] - POLE[1]
        b = ox * dx + oy * dy
        disc = b * b - (ox * ox + oy * oy - POLE_R * POLE_R)
        if disc < 0:
            continue
        t = -b - math.sqrt(disc)
        if not 0.05 < t < 20.0:
            continue
        rel = a - pose[2]
        for h in (0.2, 0.5, 0.8, 1.1):
            pts.append((t * math.cos(rel), t * math.sin(rel), h - MOUNT_Z))
    pts.append((math.nan, math.nan, math.nan))
    return pts


def cloud(pose):
    pts = scan(pose)
    data = b"".join(struct.pack("<ffff", x, y, z, 50.0) for x, y, z in pts)
    field = lambda n, o: T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=7, count=1)
    return T["sensor_msgs/msg/PointCloud2"](
        header=header("lidar"), height=1, width=len(pts),
        fields=[field("x", 0), field("y", 4), field("z", 8), field("intensity", 12)],
        is_bigendian=False, point_step=16, row_step=16 * len(pts),
        data=np.frombuffer(data, dtype=np.uint8), is_dense=False)


def odometry(pose, v):
    V3, P = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"]
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(pose[2] / 2), w=math.cos(pose[2] / 2))
    return T["nav_msgs/msg/Odometry"](
        header=header("odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=P(x=pose[0], y=pose[1], z=0.0), orientation=q),
            covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=V3(x=v[0], y=v[1], z=0.0), angular=V3(x=0.0, y=0.0, z=v[2])),
            covariance=np.zeros(36)))


def goal():
    P, Q = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    return T["geometry_msgs/msg/PoseStamped"](
        header=header("odom"),
        pose=T["geometry_msgs/msg/Pose"](position=P(x=GOAL[0], y=GOAL[1], z=0.0), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)))


class Publisher:
    """A plain Zenoh publisher; in rmw_zenoh form with the attachment rmw_zenoh 0.2.4 writes."""

    def __init__(self, session, args, k):
        self.pub, self.args, self.seq = session.declare_publisher(k), args, 0
        self.gid = bytes(range(16))

    def put(self, msg, typename):
        payload = bytes(ts.serialize_cdr(msg, typename))
        self.seq += 1
        if self.args.format == "bridge":
            self.pub.put(payload)
        else:
            self.pub.put(payload, attachment=struct.pack("<qqB", self.seq, time.time_ns(), 16) + self.gid)


def attachment_ok(att, form):
    """Whether `att` is the attachment rmw_zenoh writes in `form` (read independently here)."""
    if att is None:
        return False
    b = att.to_bytes()
    if form == "keyed":
        return (len(b) == 77 and b[0] == 15 and b[1:16] == b"sequence_number"
                and b[24] == 16 and b[25:41] == b"source_timestamp" and b[49] == 10
                and b[50:60] == b"source_gid" and b[60] == 16)
    return len(b) == 33 and b[16] == 16


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--format", choices=["rmw_zenoh", "bridge"], required=True)
    p.add_argument("--cmd-type", choices=["Twist", "TwistStamped"], required=True)
    p.add_argument("--attachment", choices=["current", "keyed"], default="current")
    p.add_argument("--timeout-s", type=float, default=60.0)
    args = p.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    cmd_type = f"geometry_msgs/msg/{args.cmd_type}"
    received = []
    bad = {"attachment": 0, "decode": 0}

    def on_cmd(sample):
        try:
            msg = ts.deserialize_cdr(bytes(sample.payload.to_bytes()), cmd_type)
        except Exception:  # noqa: BLE001 - counted, the test fails on it
            bad["decode"] += 1
            return
        if args.format == "rmw_zenoh" and not attachment_ok(sample.attachment, args.attachment):
            bad["attachment"] += 1
        twist = msg.twist if args.cmd_type == "TwistStamped" else msg
        received.append((time.monotonic(), (twist.linear.x, twist.linear.y, twist.angular.z)))

    _sub = session.declare_subscriber(key(args, "/cmd_vel", cmd_type), on_cmd)
    points = Publisher(session, args, key(args, "/points", "sensor_msgs/msg/PointCloud2"))
    odom = Publisher(session, args, key(args, "/odom", "nav_msgs/msg/Odometry"))
    goals = Publisher(session, args, key(args, "/goal_pose", "geometry_msgs/msg/PoseStamped"))

    graph = []
    if args.format == "rmw_zenoh":
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any("/MP/" in k for k in graph):
            graph = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok]
            time.sleep(0.2)

    dt, pose, v = 0.02, [0.0, 0.0, 0.0], (0.0, 0.0, 0.0)
    min_clear, reached, tick, goal_at, last_cmd = math.inf, False, 0, None, 0.0
    start = time.monotonic()
    while time.monotonic() - start < args.timeout_s:
        tick += 1
        wake = time.monotonic() + dt
        if received:
            last_cmd, v = received[-1]
        if time.monotonic() - last_cmd > 0.5:
            v = (0.0, 0.0, 0.0)  # the base's own cmd_vel timeout
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pose = [pose[0] + (c * v[0] - s * v[1]) * dt, pose[1] + (s * v[0] + c * v[1]) * dt, pose[2] + v[2] * dt]
        min_clear = min(min_clear, math.hypot(pose[0] - POLE[0], pose[1] - POLE[1]) - POLE_R - ROBOT_R)
        odom.put(odometry(pose, v), "nav_msgs/msg/Odometry")
        if tick % 5 == 0:
            points.put(cloud(pose), "sensor_msgs/msg/PointCloud2")
        moved = math.hypot(pose[0], pose[1]) > 0.3
        if tick == 10 or (not moved and goal_at is not None and time.monotonic() - goal_at > 2.0):
            goals.put(goal(), "geometry_msgs/msg/PoseStamped")
            goal_at = time.monotonic()
        if math.hypot(pose[0] - GOAL[0], pose[1] - GOAL[1]) < 0.25 and max(map(abs, v)) < 0.05 and received:
            reached = True
            break
        time.sleep(max(0.0, wake - time.monotonic()))

    nodes = [k for k in graph if "/NN/" in k and k.endswith("/cbf_agent")]
    cmd_pubs = [k for k in graph if "/MP/" in k and f"/%cmd_vel/{DDS[cmd_type]}/{ts.hash_rihs01(cmd_type)}/" in k]
    result = {
        "format": args.format, "cmd_type": args.cmd_type, "attachment": args.attachment,
        "reached": reached, "time_s": round(time.monotonic() - start, 2),
        "pose": [round(x, 3) for x in pose], "min_clearance_m": round(min_clear, 3),
        "commands": len(received), "bad_attachments": bad["attachment"], "undecodable": bad["decode"],
        "graph_node": len(nodes), "graph_cmd_publisher": len(cmd_pubs),
    }
    print(json.dumps(result))
    session.close()
    ok = (reached and min_clear > 0 and len(received) > 50 and bad["attachment"] == 0 and bad["decode"] == 0
          and (args.format == "bridge" or (nodes and cmd_pubs)))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
