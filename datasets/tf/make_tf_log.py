"""Re-record a log as most arms record it: the tool pose only in tf, the force in the sensor's
frame with a bias (for the README's tf example and tests/test_tf.py).

    python datasets/tf/make_tf_log.py SRC OUT [--format ros2|ros1] [--bias 4,-6,9]

SRC is any log dsreplay reads with one pose and one wrench (e.g. one made by ``dsreplay
simulate``; its embedded config and truth are carried over, minus the topic names). OUT is a
ROS 2 bag folder (or a ROS 1 ``.bag``) written with rosbags, holding:

- ``/tf``: a moving chain base_link -> link1 -> ... -> link7 (7 transforms per TFMessage at
  the pose rate) whose product, with the static transforms, puts tool0 exactly at SRC's pose;
  and a second tree odom -> base_footprint on its own messages (5x slower);
- ``/tf_static``: link7 -> tool0 and tool0 -> ft_sensor (one TFMessage);
- ``/ft``: WrenchStamped in ``ft_sensor`` axes, plus the bias (default [4, -6, 9] N: |b| =
  11.5 N, above the default 10 N gate) and [0.3, -0.2, 0.1] N m;
- SRC's twist as ``/ee_twist`` and its ``/dsreplay/*`` extras, unchanged.

The 4x4 algebra here is the script's own (Rodrigues, Shepperd), not dsreplay's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

LINKS = [f"link{i}" for i in range(1, 8)]
BIAS = np.array([4.0, -6.0, 9.0])
TBIAS = np.array([0.3, -0.2, 0.1])


def rot_axis(axis: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations by angles q about a unit axis (Rodrigues)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def homog(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (R.shape[0], 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = p
    return T


def inv(T: np.ndarray) -> np.ndarray:
    Rt = np.transpose(T[:, :3, :3], (0, 2, 1))
    return homog(Rt, -np.einsum("nij,nj->ni", Rt, T[:, :3, 3]))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """xyzw of one rotation matrix (Shepperd: the largest of w, x, y, z first)."""
    tr = np.trace(m)
    j = int(np.argmax([tr, m[0, 0], m[1, 1], m[2, 2]]))
    if j == 0:
        w = 0.5 * np.sqrt(1 + tr)
        x, y, z = (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (
            m[1, 0] - m[0, 1]) / (4 * w)
    elif j == 1:
        x = 0.5 * np.sqrt(1 + 2 * m[0, 0] - tr)
        w, y, z = (m[2, 1] - m[1, 2]) / (4 * x), (m[0, 1] + m[1, 0]) / (4 * x), (
            m[0, 2] + m[2, 0]) / (4 * x)
    elif j == 2:
        y = 0.5 * np.sqrt(1 + 2 * m[1, 1] - tr)
        w, x, z = (m[0, 2] - m[2, 0]) / (4 * y), (m[0, 1] + m[1, 0]) / (4 * y), (
            m[1, 2] + m[2, 1]) / (4 * y)
    else:
        z = 0.5 * np.sqrt(1 + 2 * m[2, 2] - tr)
        w, x, y = (m[1, 0] - m[0, 1]) / (4 * z), (m[0, 2] + m[2, 0]) / (4 * z), (
            m[1, 2] + m[2, 1]) / (4 * z)
    return np.array([x, y, z, w])


def chain(t: np.ndarray, tool: np.ndarray) -> dict[str, np.ndarray]:
    """Child frame -> (n, 4, 4) transform from its parent: moving links 1-6, static tool0 and
    ft_sensor, and link7 solved so that the product places tool0 at ``tool``."""
    n = t.shape[0]
    rel = t - t[0]
    axes = [np.array(a, float) for a in ((0, 0, 1), (0, 1, 0), (0, 0, 1), (0, 1, 0),
                                         (0, 0, 1), (1, 0, 0))]
    T: dict[str, np.ndarray] = {}
    acc = np.tile(np.eye(4), (n, 1, 1))
    for i, ax in enumerate(axes):
        T[LINKS[i]] = homog(rot_axis(ax, 0.4 * np.sin(0.3 * (i + 1) * rel + i)),
                            np.tile([0.05 * i, 0.0, 0.12], (n, 1)))
        acc = acc @ T[LINKS[i]]
    T["tool0"] = np.tile(homog(rot_axis(np.array([1.0, 0, 0]), np.array([np.pi])),
                               np.array([[0.0, 0.0, 0.1]]))[0], (n, 1, 1))
    T["ft_sensor"] = np.tile(homog(rot_axis(np.array([0, 0, 1.0]), np.array([0.7])),
                                   np.array([[0.0, 0.01, -0.03]]))[0], (n, 1, 1))
    T["link7"] = inv(acc) @ tool @ inv(T["tool0"])
    return T


def read_source(src: Path, step: int = 1) -> dict[str, Any]:
    """SRC's pose, wrench, twist and extras (every ``step``-th sample) and its metadata."""
    from dsreplay.readers import open_log
    from dsreplay.streams.select import select

    with open_log(src) as log:
        sel = select(log)
        pose = log.read(sel.pose.topic, "pose")
        wrench = log.read(sel.wrench.topic, "wrench")
        twist = log.read(sel.twist.topic, "twist") if sel.twist else None
        extras = {k: log.read(c.topic, c.kind) for k, c in sel.extras.items()}
        meta = {k: dict(v) for k, v in log.metadata.items()}
    if "dsreplay.config" in meta:
        cfg = json.loads(meta["dsreplay.config"]["json"])
        cfg["streams"] = {"axes": cfg.get("streams", {}).get("axes", ["x", "y"])}
        meta["dsreplay.config"] = {"json": json.dumps(cfg)}
    sl = slice(None, None, step)
    if pose.values.shape[1] < 7:
        raise SystemExit(f"{src}: the pose has no orientation")
    return {"t_ns": pose.t_ns[sl], "pose": pose.values[sl], "wrench_t": wrench.t_ns,
            "wrench": wrench.values, "twist": twist, "extras": extras, "meta": meta,
            "step": step}


def write_tf_log(path: Path, d: dict[str, Any], fmt: str = "ros2",
                 bias: np.ndarray = BIAS) -> dict[str, Any]:
    """Write the log; returns its truth: stamps, tool0 in base_link (n, 4, 4), the links,
    and the base-frame force and torque at the pose stamps."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    t = d["t_ns"]
    n = t.shape[0]
    tool = homog(quat_to_matrix(d["pose"][:, 3:7]), d["pose"][:, :3])
    T = chain(t.astype(float) / 1e9, tool)
    ros1 = fmt == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    if ros1:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                          "tf2_msgs/msg/TFMessage"))
    ty = store.types
    w_all = np.column_stack([np.interp(t, d["wrench_t"], d["wrench"][:, j])
                             for j in range(d["wrench"].shape[1])])
    if w_all.shape[1] == 3:
        w_all = np.column_stack([w_all, np.zeros((n, 3))])
    R_bs = (tool @ T["ft_sensor"])[:, :3, :3]  # base <- ft_sensor
    f_b, tau_b = w_all[:, :3], w_all[:, 3:]
    f_s = np.einsum("nji,nj->ni", R_bs, f_b) + bias
    tau_s = np.einsum("nji,nj->ni", R_bs, tau_b) + TBIAS

    def header(x: int, frame: str) -> Any:
        kw: dict[str, Any] = {"stamp": ty["builtin_interfaces/msg/Time"](
            sec=x // 1_000_000_000, nanosec=x % 1_000_000_000), "frame_id": frame}
        if ros1:
            kw["seq"] = 0
        return ty["std_msgs/msg/Header"](**kw)

    def vec(v: np.ndarray) -> Any:
        return ty["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def tstamped(x: int, parent: str, child: str, M: np.ndarray) -> Any:
        q = matrix_to_quat(M[:3, :3])
        return ty["geometry_msgs/msg/TransformStamped"](
            header=header(x, parent), child_frame_id=child,
            transform=ty["geometry_msgs/msg/Transform"](
                translation=vec(M[:3, 3]),
                rotation=ty["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))

    def twist_msg(x: int, v: np.ndarray) -> Any:
        return ty["geometry_msgs/msg/TwistStamped"](
            header=header(x, "base_link"),
            twist=ty["geometry_msgs/msg/Twist"](linear=vec(v[:3]), angular=vec(v[3:6])))

    TF = "tf2_msgs/msg/TFMessage"
    t0 = int(t[0])
    msgs: list[tuple[str, str, int, Any]] = [("/tf_static", TF, t0, ty[TF](transforms=[
        tstamped(t0, "link7", "tool0", T["tool0"][0]),
        tstamped(t0, "tool0", "ft_sensor", T["ft_sensor"][0])]))]
    names = ["base_link", *LINKS]
    for i in range(n):
        ti = int(t[i])
        msgs.append(("/tf", TF, ti, ty[TF](transforms=[
            tstamped(ti, names[j], names[j + 1], T[names[j + 1]][i]) for j in range(7)])))
        if i % 5 == 0:  # the second tree, on its own messages
            od = homog(rot_axis(np.array([0, 0, 1.0]), np.array([0.01 * i])),
                       np.array([[0.001 * i, 0.0, 0.0]]))[0]
            msgs.append(("/tf", TF, ti + 1000, ty[TF](transforms=[
                tstamped(ti + 1000, "odom", "base_footprint", od)])))
        msgs.append(("/ft", "geometry_msgs/msg/WrenchStamped", ti,
                     ty["geometry_msgs/msg/WrenchStamped"](
                         header=header(ti, "ft_sensor"), wrench=ty["geometry_msgs/msg/Wrench"](
                             force=vec(f_s[i]), torque=vec(tau_s[i])))))
    step = d["step"]
    if d["twist"] is not None:
        tw = d["twist"]
        for x, v in zip(tw.t_ns[::step].tolist(), tw.values[::step], strict=True):
            msgs.append(("/ee_twist", "geometry_msgs/msg/TwistStamped", x, twist_msg(x, v)))
    dim = ty["std_msgs/msg/MultiArrayDimension"]
    for name, s in d["extras"].items():
        topic = f"/dsreplay/{name}"
        for x, v in zip(s.t_ns[::step].tolist(), s.values[::step], strict=True):
            if s.msgtype == "geometry_msgs/msg/TwistStamped":
                msgs.append((topic, s.msgtype, x, twist_msg(x, v)))
            elif s.msgtype == "std_msgs/msg/Int32":
                msgs.append((topic, s.msgtype, x, ty[s.msgtype](data=int(v[0]))))
            elif s.msgtype == "std_msgs/msg/Float64MultiArray":
                msgs.append((topic, s.msgtype, x, ty[s.msgtype](
                    layout=ty["std_msgs/msg/MultiArrayLayout"](
                        dim=[dim(label=",".join(s.columns), size=v.shape[0],
                                 stride=v.shape[0])], data_offset=0),
                    data=np.asarray(v, dtype=np.float64))))
    if d["meta"]:
        msgs.append(("/dsreplay/metadata", "std_msgs/msg/String", t0,
                     ty["std_msgs/msg/String"](data=json.dumps(d["meta"]))))
    msgs.sort(key=lambda m: m[2])
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    writer: Any
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer = Writer1(path)
    else:
        from rosbags.rosbag2 import Writer as Writer2

        writer = Writer2(path, version=9)
    with writer:
        conns: dict[str, Any] = {}
        for topic, mt, _t, _m in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, mt, typestore=store)
        for topic, mt, ti, m in msgs:
            writer.write(conns[topic], ti, ser(m, mt))
    return {"t_ns": t, "tool": tool, "T": T, "force": f_b, "torque": tau_b}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--format", choices=["ros2", "ros1"], default="ros2")
    ap.add_argument("--bias", default="4,-6,9", help="sensor bias fx,fy,fz [N]")
    ap.add_argument("--step", type=int, default=1, help="keep every STEP-th pose sample")
    a = ap.parse_args()
    bias = np.array([float(x) for x in a.bias.split(",")])
    write_tf_log(a.out, read_source(a.src, a.step), a.format, bias)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
