#!/usr/bin/env python3
"""Writes a ROS 2 bag (MCAP) from a truscal session folder, through the official Python writer
(`mcap` and `mcap-ros2-support` from PyPI), the way a robot records a calibration:

- the robot stops at every state of the session and holds still for HOLD_S seconds, while its
  flange poses stream at 50 Hz with a small jitter (in +/- pairs, so the mean over the hold is
  the session's pose), then moves to the next state (through a detour, so every transition is
  seen) with the poses and images streaming on;
- left flange `B_T_L` as `geometry_msgs/msg/PoseStamped` on /left_arm/flange_pose (metres);
- right flange `B_T_R` through TF: a static base_link -> right_base on /tf_static and the moving
  right_base -> right_flange on /tf;
- motors as `sensor_msgs/msg/JointState` (needle_translation, probe_translation in m,
  probe_rotation in rad) on /end_effectors/joint_states;
- S frames as `sensor_msgs/msg/Image` mono8 on /trus/sagittal/image, T frames as
  `sensor_msgs/msg/CompressedImage` png (the session's own PNG bytes) on
  /trus/transverse/image/compressed; three frames per hold, all the state's image, and one
  frame (the previous image, rolled) halfway through each move;
- stage marks as `std_msgs/msg/String` on /calibration/stage.

Usage: make_bag.py SESSION OUT.mcap [--image-clock-offset-s X] [--states N] [--crop WxH]
       [--bad-encoding] [--jitter-mm X]

`--image-clock-offset-s` sets the image header stamps X seconds behind the pose clock (the
recorder's log times stay true). `--states N` keeps the first N states of each stage and
`--crop WxH` the top-left corner of each frame (small bags for fuzzing). `--bad-encoding`
publishes the S frames as `yuv422`.
"""

import argparse
import csv
import io
import math
import os
import random

from mcap_ros2.writer import Writer
from PIL import Image

T0 = 1_760_000_000.0  # pose clock at the start, s
HOLD_S = 1.0
MOVE_S = 0.6
RATE_HZ = 50.0
POSE_LATENCY_S = 0.002
IMAGE_LATENCY_S = 0.020

SEP = "\n" + "=" * 80 + "\n"
TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec"
HEADER = "MSG: std_msgs/Header\n# Standard metadata\nbuiltin_interfaces/Time stamp\nstring frame_id"
POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z"
QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1"
VEC3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z"
POSE = "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation"
TRANSFORM = "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation"
TSTAMPED = ("MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
            "Transform transform")
DEFS = {
    "geometry_msgs/msg/PoseStamped": SEP.join(
        ["std_msgs/Header header\nPose pose", HEADER, TIME, POSE, POINT, QUAT]),
    "tf2_msgs/msg/TFMessage": SEP.join(
        ["geometry_msgs/TransformStamped[] transforms", TSTAMPED, HEADER, TIME, TRANSFORM, VEC3,
         QUAT]),
    "sensor_msgs/msg/Image": SEP.join(
        ["std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
         "uint8 is_bigendian\nuint32 step\nuint8[] data", HEADER, TIME]),
    "sensor_msgs/msg/CompressedImage": SEP.join(
        ["std_msgs/Header header\nstring format\nuint8[] data", HEADER, TIME]),
    "sensor_msgs/msg/JointState": SEP.join(
        ["std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
         "float64[] effort", HEADER, TIME]),
    "std_msgs/msg/String": "string data",
}
STAGES = ["pivot", "probe-init", "needle-translation", "probe-translation", "probe-rotation"]

# base_link -> right_base (static), metres
RIGHT_BASE = ((0.8, -0.1, 0.05), (0.0, 0.0, math.sin(0.3), math.cos(0.3)))


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def qconj(q):
    return (-q[0], -q[1], -q[2], q[3])


def qrot(q, v):
    x, y, z, _ = qmul(qmul(q, (v[0], v[1], v[2], 0.0)), qconj(q))
    return (x, y, z)


def qnorm(q):
    n = math.sqrt(sum(c * c for c in q))
    return tuple(c / n for c in q)


def slerp(a, b, s):
    d = sum(x * y for x, y in zip(a, b))
    if d < 0:
        b, d = tuple(-c for c in b), -d
    if d > 0.9995:
        return qnorm(tuple(x + s * (y - x) for x, y in zip(a, b)))
    th = math.acos(d)
    return tuple((math.sin((1 - s) * th) * x + math.sin(s * th) * y) / math.sin(th)
                 for x, y in zip(a, b))


def axis_angle(axis, deg):
    h = math.radians(deg) / 2
    n = math.sqrt(sum(c * c for c in axis))
    return (axis[0] / n * math.sin(h), axis[1] / n * math.sin(h), axis[2] / n * math.sin(h),
            math.cos(h))


def lerp(a, b, s):
    return tuple(x + s * (y - x) for x, y in zip(a, b))


def stamp(t):
    sec = math.floor(t)
    ns = int(round((t - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return {"sec": int(sec), "nanosec": ns}


def ns(t):
    return int(round(t * 1e9))


def read_states(session, keep):
    rows = []
    stages = STAGES + sorted("validation/" + d for d in os.listdir(os.path.join(session, "validation")))
    for st in stages:
        path = os.path.join(session, st, "poses.csv")
        if not os.path.isfile(path):
            continue
        with open(path, newline="") as f:
            got = list(csv.DictReader(f))
        for r in got[:keep] if keep else got:
            def num(k):
                v = (r.get(k) or "").strip()
                return float(v) if v else 0.0

            def pose(side):
                t = tuple(num(f"{side}_{c}") / 1000.0 for c in "xyz")
                q = qnorm(tuple(num(f"{side}_q{c}") for c in "xyzw"))
                return t, q

            rows.append({
                "stage": st,
                "left": pose("left"),
                "right": pose("right"),
                "motors": (num("needle_mm") / 1000.0, num("probe_mm") / 1000.0,
                           math.radians(num("probe_deg"))),
                "S": os.path.join(session, st, r["s_image"]) if r.get("s_image") else None,
                "T": os.path.join(session, st, r["t_image"]) if r.get("t_image") else None,
            })
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("session")
    ap.add_argument("out")
    ap.add_argument("--image-clock-offset-s", type=float, default=0.0)
    ap.add_argument("--states", type=int, default=0)
    ap.add_argument("--crop", default="")
    ap.add_argument("--bad-encoding", action="store_true")
    ap.add_argument("--jitter-mm", type=float, default=0.01)
    a = ap.parse_args()
    crop = tuple(int(x) for x in a.crop.split("x")) if a.crop else None
    rng = random.Random(7)
    states = read_states(a.session, a.states)

    w = Writer(open(a.out, "wb"))
    schema = {k: w.register_msgdef(k, v) for k, v in DEFS.items()}
    rb_t, rb_q = RIGHT_BASE
    rb_inv_q = qconj(rb_q)
    w.write_message("/tf_static", schema["tf2_msgs/msg/TFMessage"], {"transforms": [{
        "header": {"stamp": stamp(T0), "frame_id": "base_link"}, "child_frame_id": "right_base",
        "transform": {"translation": dict(zip("xyz", rb_t)), "rotation": dict(zip("xyzw", rb_q))}}]},
        log_time=ns(T0), publish_time=ns(T0))

    def pose_msgs(t, left, right, motors):
        log = ns(t + POSE_LATENCY_S)
        (lt, lq), (rt, rq) = left, right
        w.write_message("/left_arm/flange_pose", schema["geometry_msgs/msg/PoseStamped"], {
            "header": {"stamp": stamp(t), "frame_id": "base_link"},
            "pose": {"position": dict(zip("xyz", lt)), "orientation": dict(zip("xyzw", lq))}},
            log_time=log, publish_time=log)
        # right_base_T_right_flange = inv(base_T_right_base) * base_T_right_flange
        d = tuple(x - y for x, y in zip(rt, rb_t))
        tt = qrot(rb_inv_q, d)
        tq = qmul(rb_inv_q, rq)
        w.write_message("/tf", schema["tf2_msgs/msg/TFMessage"], {"transforms": [{
            "header": {"stamp": stamp(t), "frame_id": "right_base"},
            "child_frame_id": "right_flange",
            "transform": {"translation": dict(zip("xyz", tt)), "rotation": dict(zip("xyzw", tq))}}]},
            log_time=log, publish_time=log)
        w.write_message("/end_effectors/joint_states", schema["sensor_msgs/msg/JointState"], {
            "header": {"stamp": stamp(t), "frame_id": ""},
            "name": ["needle_translation", "probe_translation", "probe_rotation"],
            "position": list(motors), "velocity": [], "effort": []},
            log_time=log, publish_time=log)

    cache = {}

    def image_msg(t, plane, path, roll=False):
        if path not in cache:
            img = Image.open(path).convert("L")
            if crop:
                img = img.crop((0, 0, crop[0], crop[1]))
            buf = io.BytesIO()
            img.save(buf, format="PNG")
            cache[path] = (img, buf.getvalue() if crop else open(path, "rb").read())
        img, png = cache[path]
        if roll:  # a frame of the moving robot: the image shifted down by 7 rows
            px = img.tobytes()
            k = 7 * img.width
            img = Image.frombytes("L", img.size, px[-k:] + px[:-k])
            buf = io.BytesIO()
            img.save(buf, format="PNG")
            png = buf.getvalue()
        hdr = {"stamp": stamp(t - a.image_clock_offset_s), "frame_id": f"trus_{plane}"}
        log = ns(t + IMAGE_LATENCY_S)
        if plane == "S":
            enc = "yuv422" if a.bad_encoding else "mono8"
            w.write_message("/trus/sagittal/image", schema["sensor_msgs/msg/Image"], {
                "header": hdr, "height": img.height, "width": img.width, "encoding": enc,
                "is_bigendian": 0, "step": img.width, "data": img.tobytes()},
                log_time=log, publish_time=log)
        else:
            w.write_message("/trus/transverse/image/compressed",
                            schema["sensor_msgs/msg/CompressedImage"],
                            {"header": hdr, "format": "png", "data": png},
                            log_time=log, publish_time=log)

    def mark(t, name):
        w.write_message("/calibration/stage", schema["std_msgs/msg/String"], {"data": name},
                        log_time=ns(t), publish_time=ns(t))

    t = T0 + 0.5
    dt = 1.0 / RATE_HZ
    away = ((0.45, 0.25, 0.40), axis_angle((0, 0, 1), 30.0))
    prev = {"left": away, "right": away, "motors": (0.0, 0.0, 0.0), "S": None, "T": None}
    stage = None
    for s in states:
        if s["stage"] != stage:
            stage = s["stage"]
            mark(t, stage)
        # move: prev -> detour -> s, poses and motors streaming, one rolled frame halfway
        n = int(round(MOVE_S * RATE_HZ))
        for k in range(n):
            f = (k + 1) / (n + 1)
            g = min(1.0, 2 * f) if f < 0.5 else 1.0
            h = 1.0 - abs(2 * f - 1)  # 0 -> 1 -> 0: the detour
            def moving(side):
                (pt, pq), (nt, nq) = prev[side], s[side]
                tt = lerp(pt, nt, f)
                tt = (tt[0] + 0.005 * h, tt[1] + 0.004 * h, tt[2] - 0.003 * h)
                return tt, qmul(slerp(pq, nq, f), axis_angle((1, 1, 0), 2.0 * h))
            pose_msgs(t, moving("left"), moving("right"), lerp(prev["motors"], s["motors"], f))
            if k == n // 2:
                for plane in "ST":
                    if prev[plane]:
                        image_msg(t, plane, prev[plane], roll=True)
            t += dt
        # hold: symmetric jitter pairs, three frames of the state's image
        m = int(round(HOLD_S * RATE_HZ))
        for k in range(m):
            if k % 2 == 0:
                j = (rng.uniform(-1, 1) * a.jitter_mm / 1000.0, rng.uniform(-1, 1) * a.jitter_mm / 1000.0,
                     rng.uniform(-1, 1) * a.jitter_mm / 1000.0, rng.uniform(-1, 1) * a.jitter_mm * 0.5)
            sign = 1.0 if k % 2 == 0 else -1.0
            def held(side):
                pt, pq = s[side]
                tt = tuple(x + sign * e for x, e in zip(pt, j[:3]))
                return tt, qmul(pq, axis_angle((0.3, -0.5, 0.8), sign * j[3]))
            pose_msgs(t, held("left"), held("right"), s["motors"])
            for plane in "ST":
                if s[plane] and k in (m // 5, m // 2, 4 * m // 5):
                    image_msg(t, plane, s[plane])
            t += dt
        prev = s
    mark(t, "-")
    w.finish()


if __name__ == "__main__":
    main()
