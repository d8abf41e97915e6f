"""Wrench bias, tool weight and frame (streams/wrench.py); optional twist stays optional.

Truths come from generators written here: a human's pushes as random smooth pulses, a sensor
bias, a tool weight seen through a rotation built from its own axis-angle formula.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dsreplay.errors import ConfigError
from dsreplay.fitting.config import resolve
from dsreplay.readers import ReadStats, Series
from dsreplay.streams.load import load_streams
from dsreplay.streams.select import StreamConfig
from dsreplay.streams.tf import Edge, TfTree
from dsreplay.streams.wrench import GRAVITY, WrenchOptions, prepare_wrench, quiet_bias
from dsreplay.writers import TopicData, write_log

RATE = 200.0


def pushes(t: np.ndarray, busy: float, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) human force: smooth pulses of 15-30 N covering about ``busy`` of the time."""
    f = np.zeros((t.shape[0], 3))
    span = t[-1] - t[0]
    start = t[0] + 1.0
    while start < t[-1] - 3.0:
        dur = rng.uniform(2.0, 6.0)
        shape = np.clip(np.sin(np.pi * (t - start) / dur), 0.0, None) * ((t > start) & (
            t < start + dur))
        f += shape[:, None] * rng.uniform(15, 30) * rng.normal(size=3) / np.sqrt(3)
        gap = dur * (1 - busy) / busy
        start += dur + max(0.5, rng.uniform(0.5, 1.5) * gap)
    del span
    return f


def series(t: np.ndarray, w: np.ndarray, frame: str) -> Series:
    t_ns = np.round(t * 1e9).astype(np.int64)
    return Series(t=t_ns / 1e9, values=w, columns=("fx", "fy", "fz", "tx", "ty", "tz"),
                  topic="/ft", msgtype="geometry_msgs/msg/WrenchStamped", frame_id=frame,
                  kind="wrench", stats=ReadStats(), t_ns=t_ns)


@pytest.mark.parametrize("busy", [0.3, 0.6])
def test_quiet_bias_recovers_the_bias(busy: float) -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0, 60, 1 / RATE)
    bias = np.array([3.0, -7.0, 5.0, 0.2, -0.1, 0.05])
    w = np.zeros((t.shape[0], 6))
    w[:, :3] = pushes(t, busy, rng)
    w += bias + rng.normal(scale=0.3, size=w.shape)
    assert np.median(np.linalg.norm(w[:, :3] - bias[:3], axis=1)) > 0.5 or busy < 0.5
    b, nq = quiet_bias(w, t, gate=10.0)
    np.testing.assert_allclose(b, bias, atol=0.05)
    assert nq > 0.2 * t.shape[0]


@pytest.mark.parametrize("bias_n", [0.0, 8.0])
def test_a_steady_push_for_most_of_the_log_is_not_a_bias(bias_n: float) -> None:
    """A human pressing a steady 15 N for 70 % of the log makes calm blocks as dense as the
    free periods: the quiet state is still the one of least force, so the estimate is the
    bias (zero or not) and the free-period warning fires only for a real bias."""
    rng = np.random.default_rng(5)
    t = np.arange(0, 60, 1 / RATE)
    press = (t > 5) & (t < 47)
    bias = np.array([bias_n, 0.0, -bias_n / 2, 0.0, 0.0, 0.0])
    w = np.zeros((t.shape[0], 6))
    w[press, 2] = -15.0
    w += bias + rng.normal(scale=0.2, size=w.shape)
    b, _ = quiet_bias(w, t, gate=10.0)
    np.testing.assert_allclose(b[:3], bias[:3], atol=0.05)
    _, _, warnings, _ = prepare_wrench(series(t, w, ""), None, None,
                                       WrenchOptions(gate=10.0))
    assert bool(warnings) == (bias_n > 0), warnings


def rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((a.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1
    return R


def rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((a.shape[0], 3, 3))
    R[:, 0, 0], R[:, 1, 1], R[:, 1, 2], R[:, 2, 1], R[:, 2, 2] = 1, c, -s, s, c
    return R


def test_tool_weight_bias_and_rotation_into_the_base() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(0, 40, 1 / RATE)
    n = t.shape[0]
    R = rot_z(0.8 * np.sin(0.3 * t)) @ rot_x(0.5 + 0.4 * np.sin(0.2 * t))  # base <- sensor
    m, com = 1.2, np.array([0.01, -0.02, 0.08])
    bias = np.array([2.0, 4.0, -6.0, 0.1, 0.0, -0.1])
    f_b = pushes(t, 0.4, rng)
    tau_b = 0.1 * f_b[:, ::-1]
    weight_s = np.einsum("nji,j->ni", R, m * GRAVITY)  # R^T m g
    w = np.zeros((n, 6))
    w[:, :3] = np.einsum("nji,nj->ni", R, f_b) + weight_s + bias[:3]
    w[:, 3:] = np.einsum("nji,nj->ni", R, tau_b) + np.cross(com, weight_s) + bias[3:]
    w += rng.normal(scale=0.05, size=w.shape)
    t_ns = np.round(t * 1e9).astype(np.int64)
    edge = Edge("base", "ft", t_ns, np.zeros((n, 3)), Rotation.from_matrix(R), False, "/tf")
    tree = TfTree({"ft": edge})
    opts = WrenchOptions("auto", "auto", m, (com[0], com[1], com[2]), 10.0)
    out, notes, warns, info = prepare_wrench(series(t, w, "ft"), tree, "base", opts)
    assert out.frame_id == "base" and info["rotated"] and not warns
    err = out.values - np.column_stack([f_b, tau_b])  # noise of 0.05 per component left
    assert np.abs(err.mean(axis=0)).max() < 0.02 and np.abs(err).max() < 0.35
    np.testing.assert_allclose(info["bias"], bias, atol=0.03)
    assert any("1.2 kg" in x for x in notes) and any("rotated" in x for x in notes)
    # as-logged: the sensor's axes stay
    raw, _n, _w, info2 = prepare_wrench(series(t, w, "ft"), tree, "base",
                                        WrenchOptions("as-logged"))
    np.testing.assert_array_equal(raw.values, w)
    assert not info2["rotated"] and raw.frame_id == "ft"


def test_bias_above_the_gate_warns_with_the_key() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(0, 30, 1 / RATE)
    w = np.zeros((t.shape[0], 6))
    w[:, :3] = pushes(t, 0.3, rng) + np.array([8.0, 8.0, 0.0])
    _o, _n, warns, _i = prepare_wrench(series(t, w, ""), None, None, WrenchOptions())
    assert len(warns) == 1 and "streams.wrench_bias" in warns[0] and "above the gate" in warns[0]
    w[:, :3] -= np.array([8.0, 8.0, 0.0])
    assert not prepare_wrench(series(t, w, ""), None, None, WrenchOptions())[2]


@pytest.mark.parametrize(("key", "value"), [
    ("wrench_bias", "yes"), ("wrench_bias", [1.0, 2.0]), ("wrench_frame", "sensor"),
    ("tool_mass", -1.0), ("tool_com", [0.0, 1.0])])
def test_bad_wrench_keys_name_the_key(key: str, value: object) -> None:
    with pytest.raises(ConfigError, match=f"streams.{key}"):
        resolve([{"streams": {key: value}}])


def test_config_keys_reach_the_streams() -> None:
    cfg = resolve([{"streams": {"wrench_bias": [1, 2, 3], "tool_mass": 0.5,
                                "pose_frame": "tool0", "base_frame": "base_link"}}])
    s = cfg.streams
    assert s.wrench_bias == (1.0, 2.0, 3.0) and s.tool_mass == 0.5 and s.pose_frame == "tool0"


def _two_twists(tmp: Path, names: tuple[str, str]) -> Path:
    n = 400
    t = 1000.0 + np.arange(n) / RATE
    pos = np.column_stack([0.1 * np.sin(t), 0.1 * np.cos(t), np.zeros(n)])
    vel = np.column_stack([0.1 * np.cos(t), -0.1 * np.sin(t), np.zeros(n)])
    topics = [
        TopicData("/arm/ee_pose", "geometry_msgs/msg/PoseStamped", t, {"position": pos}),
        TopicData("/arm/ft", "geometry_msgs/msg/WrenchStamped", t, {"force": np.zeros((n, 3))}),
        TopicData(names[0], "geometry_msgs/msg/TwistStamped", t, {"linear": vel}),
        TopicData(names[1], "geometry_msgs/msg/TwistStamped", t, {"linear": 2 * vel}),
    ]
    return write_log(tmp / "twists.mcap", topics)


def test_two_twists_are_not_an_error(tmp_path: Path) -> None:
    path = _two_twists(tmp_path, ("/arm/ee_twist", "/cmd/twist"))
    s, rep = load_streams(path)
    assert rep.streams["twist"].topic == "/arm/ee_twist" and s.velocity is not None
    note = next(x for x in rep.notes if "twist candidates" in x)
    assert "--twist-topic" in note and 'streams.twist = "none"' in note
    s2, rep2 = load_streams(path, StreamConfig(twist="none"))
    assert "twist" not in rep2.streams and s2.velocity is None
    _s3, rep3 = load_streams(path, StreamConfig(twist="/cmd/twist"))
    assert rep3.streams["twist"].topic == "/cmd/twist"


def test_two_unrelated_twists_estimate_the_velocity(tmp_path: Path) -> None:
    path = _two_twists(tmp_path, ("/a/twist", "/b/twist"))
    s, rep = load_streams(path)
    assert "twist" not in rep.streams and s.velocity is None
    assert any("estimated from the pose" in x for x in rep.notes)
