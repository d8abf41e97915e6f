"""tf trees: the pose composed through /tf and /tf_static, a biased wrench in the sensor frame.

The logs are written by rosbags (ROS 1 and ROS 2) from the bundled polishing sample: its
base-frame pose and force are re-expressed as a robot would record them -- the tool pose only
in tf (a moving chain base_link -> link1 -> ... -> link7, static link7 -> tool0 -> ft_sensor,
a second tree odom -> base_footprint), the force in ft_sensor axes with a bias. The truth is
composed here with plain 4x4 matrix products (no scipy, nothing from dsreplay.streams).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from dsreplay.errors import DataError
from dsreplay.readers import open_log
from dsreplay.streams.load import inspect_log, load_streams
from dsreplay.streams.select import StreamConfig

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "datasets" / "polishing.mcap"
BIAS = np.array([4.0, -6.0, 9.0])  # |b| = 11.5 N, above the 10 N gate
TBIAS = np.array([0.3, -0.2, 0.1])
STEP = 2  # keep every 2nd sample of the 250 Hz sample (125 Hz)
LINKS = [f"link{i}" for i in range(1, 8)]


# -- 4x4 algebra of the test's own --------------------------------------------------------
def rot_axis(axis: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations by angles q about a unit axis (Rodrigues)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def homog(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    n = R.shape[0]
    T = np.tile(np.eye(4), (n, 1, 1))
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


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """xyzw from rotation matrices (Shepperd: the largest of w, x, y, z first)."""
    out = np.empty((R.shape[0], 4))
    for i, m in enumerate(R):
        tr = np.trace(m)
        cands = [tr, m[0, 0], m[1, 1], m[2, 2]]
        j = int(np.argmax(cands))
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
        out[i] = (x, y, z, w)
    return out


def tf_of(q7: np.ndarray) -> np.ndarray:
    return homog(quat_to_matrix(q7[:, 3:]), q7[:, :3])


# -- the log --------------------------------------------------------------------------------
def sample() -> dict[str, Any]:
    with open_log(SAMPLE) as log:
        pose = log.read("/lwr/ee_pose")
        wrench = log.read("/lwr/ft_sensor")
        twist = log.read("/lwr/ee_twist")
        theta = log.read("/dsreplay/theta")
        mode = log.read("/dsreplay/mode")
        xdot_d = log.read("/dsreplay/xdot_d")
        meta = {k: dict(v) for k, v in log.metadata.items()}
    cfg = json.loads(meta["dsreplay.config"]["json"])
    cfg["streams"] = {"axes": cfg["streams"].get("axes", ["x", "y"])}
    meta["dsreplay.config"] = {"json": json.dumps(cfg)}
    sl = slice(None, None, STEP)
    # the truth: the sample's force without its own quiet-period offset (the simulated
    # sensor's bias), so that "bias-free" has one meaning
    truth = json.loads(meta["dsreplay.ground_truth"]["json"])
    rel = (wrench.t_ns - pose.t_ns[0]) / 1e9
    quiet = np.ones(rel.shape[0], dtype=bool)
    for seg in truth["segments"]:
        quiet &= (rel < seg["t_start"] - 1.0) | (rel > seg["t_end"] + 1.0)
    w = wrench.values - np.median(wrench.values[quiet], axis=0)
    return {"t_ns": pose.t_ns[sl], "pose": pose.values[sl], "wrench": w[sl],
            "twist": twist.values[sl], "theta": theta.values[sl], "mode": mode.values[sl],
            "xdot_d": xdot_d.values[sl], "meta": meta}


def chain(t: np.ndarray, tool: np.ndarray) -> dict[str, np.ndarray]:
    """The tree: moving link transforms whose product places tool0 at ``tool`` (n, 4, 4)."""
    n = t.shape[0]
    rel = t - t[0]
    axes = [np.array(a, float) for a in ((0, 0, 1), (0, 1, 0), (0, 0, 1), (0, 1, 0),
                                         (0, 0, 1), (1, 0, 0))]
    T: dict[str, np.ndarray] = {}
    acc = np.tile(np.eye(4), (n, 1, 1))
    parent = "base_link"
    for i, ax in enumerate(axes):
        q = 0.4 * np.sin(0.3 * (i + 1) * rel + i)
        off = np.tile([0.05 * i, 0.0, 0.12], (n, 1))
        T[LINKS[i]] = homog(rot_axis(ax, q), off)
        acc = acc @ T[LINKS[i]]
        parent = LINKS[i]
    del parent
    T["tool0"] = np.tile(homog(rot_axis(np.array([1.0, 0, 0]), np.array([np.pi])),
                               np.array([[0.0, 0.0, 0.1]]))[0], (n, 1, 1))
    T["ft_sensor"] = np.tile(homog(rot_axis(np.array([0, 0, 1.0]), np.array([0.7])),
                                   np.array([[0.0, 0.01, -0.03]]))[0], (n, 1, 1))
    T["link7"] = inv(acc) @ tool @ inv(T["tool0"])
    return T


def _tstamped(types: Any, ros1: bool, t: int, parent: str, child: str, T: np.ndarray) -> Any:
    q = matrix_to_quat(T[None, :3, :3])[0]
    hdr_kw: dict[str, Any] = {"stamp": types["builtin_interfaces/msg/Time"](
        sec=t // 1_000_000_000, nanosec=t % 1_000_000_000), "frame_id": parent}
    if ros1:
        hdr_kw["seq"] = 0
    return types["geometry_msgs/msg/TransformStamped"](
        header=types["std_msgs/msg/Header"](**hdr_kw), child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
            rotation=types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))


def write_tf_log(path: Path, fmt: str) -> dict[str, Any]:
    """The log and its truth: tool0 in base_link (n, 4, 4), base-frame force and torque."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    d = sample()
    t = d["t_ns"]
    n = t.shape[0]
    tool = tf_of(np.column_stack([d["pose"][:, :3], d["pose"][:, 3:]]))
    T = chain(t.astype(float) / 1e9, tool)
    ros1 = fmt == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    if ros1:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                          "tf2_msgs/msg/TFMessage"))
    ty = store.types
    R_bs = (tool @ T["ft_sensor"])[:, :3, :3]  # base <- ft_sensor
    f_b, tau_b = d["wrench"][:, :3], d["wrench"][:, 3:]
    f_s = np.einsum("nji,nj->ni", R_bs, f_b) + BIAS
    tau_s = np.einsum("nji,nj->ni", R_bs, tau_b) + TBIAS

    def time(x: int) -> Any:
        return ty["builtin_interfaces/msg/Time"](sec=x // 1_000_000_000,
                                                 nanosec=x % 1_000_000_000)

    def header(x: int, frame: str) -> Any:
        kw: dict[str, Any] = {"stamp": time(x), "frame_id": frame}
        if ros1:
            kw["seq"] = 0
        return ty["std_msgs/msg/Header"](**kw)

    def vec(v: np.ndarray) -> Any:
        return ty["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    msgs: list[tuple[str, str, int, Any]] = []
    TF = "tf2_msgs/msg/TFMessage"
    static = [_tstamped(ty, ros1, int(t[0]), "link7", "tool0", T["tool0"][0]),
              _tstamped(ty, ros1, int(t[0]), "tool0", "ft_sensor", T["ft_sensor"][0])]
    msgs.append(("/tf_static", TF, int(t[0]), ty[TF](transforms=static)))
    names = ["base_link", *LINKS]
    dim = ty["std_msgs/msg/MultiArrayDimension"]
    for i in range(n):
        ti = int(t[i])
        tfs = [_tstamped(ty, ros1, ti, names[j], names[j + 1], T[names[j + 1]][i])
               for j in range(7)]
        msgs.append(("/tf", TF, ti, ty[TF](transforms=tfs)))
        if i % 5 == 0:  # the second tree, on its own messages
            od = homog(rot_axis(np.array([0, 0, 1.0]), np.array([0.01 * i])),
                       np.array([[0.001 * i, 0.0, 0.0]]))[0]
            msgs.append(("/tf", TF, ti + 1000, ty[TF](transforms=[
                _tstamped(ty, ros1, ti + 1000, "odom", "base_footprint", od)])))
        msgs.append(("/ft", "geometry_msgs/msg/WrenchStamped", ti,
                     ty["geometry_msgs/msg/WrenchStamped"](
                         header=header(ti, "ft_sensor"), wrench=ty["geometry_msgs/msg/Wrench"](
                             force=vec(f_s[i]), torque=vec(tau_s[i])))))
        msgs.append(("/ee_twist", "geometry_msgs/msg/TwistStamped", ti,
                     ty["geometry_msgs/msg/TwistStamped"](
                         header=header(ti, "base_link"), twist=ty["geometry_msgs/msg/Twist"](
                             linear=vec(d["twist"][i, :3]), angular=vec(d["twist"][i, 3:])))))
        msgs.append(("/dsreplay/xdot_d", "geometry_msgs/msg/TwistStamped", ti,
                     ty["geometry_msgs/msg/TwistStamped"](
                         header=header(ti, "base_link"), twist=ty["geometry_msgs/msg/Twist"](
                             linear=vec(d["xdot_d"][i, :3]), angular=vec(d["xdot_d"][i, 3:])))))
        msgs.append(("/dsreplay/theta", "std_msgs/msg/Float64MultiArray", ti,
                     ty["std_msgs/msg/Float64MultiArray"](
                         layout=ty["std_msgs/msg/MultiArrayLayout"](
                             dim=[dim(label="", size=d["theta"].shape[1],
                                      stride=d["theta"].shape[1])], data_offset=0),
                         data=np.asarray(d["theta"][i], dtype=np.float64))))
        msgs.append(("/dsreplay/mode", "std_msgs/msg/Int32", ti,
                     ty["std_msgs/msg/Int32"](data=int(d["mode"][i, 0]))))
    msgs.append(("/dsreplay/metadata", "std_msgs/msg/String", int(t[0]),
                 ty["std_msgs/msg/String"](data=json.dumps(d["meta"]))))
    msgs.sort(key=lambda m: m[2])
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer: Any = Writer1(path)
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


@pytest.fixture(scope="module", params=["ros2", "ros1"])
def tf_log(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
           ) -> tuple[Path, dict[str, Any]]:
    d = tmp_path_factory.mktemp(f"tf-{request.param}")
    path = d / ("log.bag" if request.param == "ros1" else "log")
    truth = write_tf_log(path, request.param)
    return path, truth


# -- tests ----------------------------------------------------------------------------------
def test_chain_matches_own_matrix_product(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, truth = tf_log
    # the truth two ways: the pose the tree was built to hold, and the product of its links
    T = truth["T"]
    prod = np.tile(np.eye(4), (truth["t_ns"].shape[0], 1, 1))
    for name in [*LINKS, "tool0"]:
        prod = prod @ T[name]
    np.testing.assert_allclose(prod, truth["tool"], atol=1e-9)
    s, rep = load_streams(path, StreamConfig(pose_frame="tool0", base_frame="base_link",
                                             wrench="/ft", wrench_bias="auto"))
    k = np.searchsorted(truth["t_ns"], np.round((s.t + s.t0) * 1e9).astype(np.int64))
    np.testing.assert_allclose(s.position, truth["tool"][k, :3, 3], atol=1e-9)
    assert s.orientation is not None
    np.testing.assert_allclose(quat_to_matrix(s.orientation), truth["tool"][k, :3, :3],
                               atol=1e-9)
    # base-frame, bias-free force and torque
    np.testing.assert_allclose(s.wrench[:, :3], truth["force"][k], atol=0.05)
    np.testing.assert_allclose(s.wrench[:, 3:], truth["torque"][k], atol=0.01)
    w = s.info["wrench"]
    assert w["rotated"] and w["frame_logged"] == "ft_sensor" and w["frame"] == "base_link"
    np.testing.assert_allclose(w["bias"][:3], BIAS, atol=0.05)
    assert any("rotated from 'ft_sensor'" in x for x in rep.notes)
    assert any("bias" in x and "auto" in x for x in rep.notes)


def test_interpolates_between_stamps_with_slerp(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, truth = tf_log
    from dsreplay.streams.tf import read_tf

    with open_log(path) as log:
        tree = read_tf(log)
    assert tree.edges["tool0"].static and not tree.edges["link3"].static
    assert tree.root("ft_sensor") == "base_link" and tree.root("base_footprint") == "odom"
    t = truth["t_ns"]
    mid = (t[100:110] + t[101:111]) // 2
    _t, p, q = tree.lookup("tool0", "base_link", mid)
    # halfway between two samples: close to both neighbours' mean (smooth motion)
    ref = 0.5 * (truth["tool"][100:110, :3, 3] + truth["tool"][101:111, :3, 3])
    np.testing.assert_allclose(p, ref, atol=1e-5)
    R = quat_to_matrix(q)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.tile(np.eye(3), (10, 1, 1)),
                               atol=1e-12)
    rows = {r["frame"]: r for r in tree.describe()}
    assert rows["tool0"]["parent"] == "link7" and rows["tool0"]["static"]
    assert rows["link1"]["rate"] == pytest.approx(125.0, rel=0.01)


def test_no_path_names_the_frames(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, _truth = tf_log
    with pytest.raises(DataError, match=r"different trees.*odom: base_footprint, odom"):
        load_streams(path, StreamConfig(pose_frame="tool0", base_frame="odom", wrench="/ft"))
    with pytest.raises(DataError, match=r"no frame 'tool9'.*base_link: .*ft_sensor"):
        load_streams(path, StreamConfig(pose_frame="tool9", wrench="/ft"))


def test_bias_warning_names_the_key(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, _truth = tf_log
    _s, rep = load_streams(path, StreamConfig(pose_frame="tool0", wrench="/ft"))
    assert any("streams.wrench_bias" in w and "above the gate" in w for w in rep.warnings)
    assert any("root of 'tool0'" in x for x in rep.notes)  # base defaulted to the root


def test_inspect_lists_the_tree(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, _truth = tf_log
    info = inspect_log(path)
    frames = {r["frame"]: r for r in info["tf"]}
    assert frames["ft_sensor"]["parent"] == "tool0" and frames["ft_sensor"]["static"]
    assert frames["base_footprint"]["parent"] == "odom"
    assert "--pose-frame" in info["selection_error"]


def test_fit_cli_finds_the_segments(tf_log: tuple[Path, dict[str, Any]], tmp_path: Path
                                    ) -> None:
    import pandas as pd

    path, truth = tf_log
    ref_dir, out = tmp_path / "ref", tmp_path / "tf"
    r0 = CliRunner().invoke(app, ["fit", str(SAMPLE), "--no-report", "-q", "--out",
                                  str(ref_dir)])
    assert r0.exit_code == 0, r0.output
    r = CliRunner().invoke(app, ["fit", str(path), "--pose-frame", "tool0", "--base-frame",
                                 "base_link", "--wrench-topic", "/ft", "--set",
                                 "streams.wrench_bias=auto", "--no-report", "-q", "--out",
                                 str(out)])
    assert r.exit_code == 0, r.output
    ref = json.loads((ref_dir / "results.json").read_text())
    res = json.loads((out / "results.json").read_text())
    assert len(res["segments"]) == len(ref["segments"]) >= 1
    for a, b in zip(res["segments"], ref["segments"], strict=True):
        assert a["t_start"] == pytest.approx(b["t_start"], abs=0.1)
        assert a["t_end"] == pytest.approx(b["t_end"], abs=0.1)
        np.testing.assert_allclose(a["theta_star"], b["theta_star"], atol=0.01)
    df = pd.read_parquet(out / "streams.parquet")
    pos = truth["tool"][:, :3, 3]
    off = int(np.argmin(np.linalg.norm(pos - df[["x", "y", "z"]].to_numpy()[0], axis=1)))
    n = len(df)
    np.testing.assert_allclose(df[["x", "y", "z"]].to_numpy(), pos[off:off + n], atol=1e-9)
    np.testing.assert_allclose(df[["fx", "fy", "fz"]].to_numpy(), truth["force"][off:off + n],
                               atol=0.05)
    assert res["segments"][0]["t_start"] > 1.0  # the bias no longer holds the gate open


def test_kernels_agree_with_scipy() -> None:
    """The compiled slerp and composition against scipy's Slerp and Rotation (reference)."""
    from scipy.spatial.transform import Rotation, Slerp

    from dsreplay.streams.tf import Edge, TfTree

    rng = np.random.default_rng(4)
    n = 500
    t = np.cumsum(rng.integers(1_000_000, 9_000_000, size=n)).astype(np.int64)
    ra, rb = Rotation.random(n, random_state=1), Rotation.random(n, random_state=2)
    pa, pb = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    rs = Rotation.random(1, random_state=3)
    ps = rng.normal(size=(1, 3))
    tree = TfTree({
        "a": Edge("base", "a", t, pa, ra, False, "/tf"),
        "b": Edge("a", "b", t + 1_500_000, pb, rb, False, "/tf"),  # its own clock
        "s": Edge("b", "s", t[:1], ps, rs, True, "/tf_static"),
        "o": Edge("base", "o", t, pb, rb, False, "/tf"),
    })
    tq = np.sort(rng.integers(t[5], t[-5], size=300)).astype(np.int64)
    x = tq.astype(float)
    sa = Slerp(t.astype(float), ra)(x)
    sb = Slerp((t + 1_500_000).astype(float), rb)(x)
    lin_a = np.column_stack([np.interp(x, t.astype(float), pa[:, j]) for j in range(3)])
    lin_b = np.column_stack([np.interp(x, (t + 1_500_000).astype(float), pb[:, j])
                             for j in range(3)])
    r_ref = sa * sb * rs
    p_ref = lin_a + sa.apply(lin_b) + (sa * sb).apply(np.repeat(ps, len(tq), axis=0))
    _t, p, q = tree.lookup("s", "base", tq)
    np.testing.assert_allclose(p, p_ref, atol=1e-12)
    assert np.abs((Rotation.from_quat(q) * r_ref.inv()).magnitude()).max() < 1e-9
    # through a common ancestor: o <- base -> a -> b -> s
    so = Slerp(t.astype(float), rb)(x)
    lin_o = np.column_stack([np.interp(x, t.astype(float), pb[:, j]) for j in range(3)])
    _t, p2, q2 = tree.lookup("s", "o", tq)
    np.testing.assert_allclose(p2, so.inv().apply(p_ref - lin_o), atol=1e-12)
    assert np.abs((Rotation.from_quat(q2) * (so.inv() * r_ref).inv()).magnitude()).max() < 1e-9
