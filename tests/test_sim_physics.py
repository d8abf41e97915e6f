"""The physics simulator (robosuite/MuJoCo, KUKA LWR 4+) behind ``dsreplay simulate``.

Short real simulations, shared per module; the full 60 s round trips are marked slow.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dsreplay.adaptation import Hyperparameters, replay
from dsreplay.ds.polishing import ellipse_errors
from dsreplay.errors import ConfigError
from dsreplay.sim.physics import (
    HumanConfig,
    Interaction,
    SensorConfig,
    SimConfig,
    SimResult,
    simulate,
    write_sim_log,
)
from dsreplay.sim.physics.config import POLISHING_STAR
from dsreplay.sim.physics.log import (
    CONFIG_RECORD,
    JOINTS_TOPIC,
    MODE_TOPIC,
    POSE_TOPIC,
    THETA_TOPIC,
    TRUTH_RECORD,
    TWIST_TOPIC,
    WRENCH_TOPIC,
    XDOT_D_TOPIC,
)
from dsreplay.streams import Streams

NO_HUMAN = HumanConfig()
QUIET_SENSOR = SensorConfig(force_noise=0.0, torque_noise=0.0, force_bias=0.0, torque_bias=0.0,
                            twist_noise=0.0, angular_noise=0.0, joint_velocity_noise=0.0)

# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def free_run() -> SimResult:
    """Polishing, nobody touches the robot."""
    return simulate(SimConfig(duration=10.0, human=NO_HUMAN, seed=3))


@pytest.fixture(scope="module")
def push_run() -> SimResult:
    """A human pushes toward Theta* for 1.5-7.5 s; adaptation off; wrench in sensor frame."""
    human = HumanConfig(interactions=(Interaction(1.5, 7.5, POLISHING_STAR),))
    return simulate(SimConfig(duration=9.0, human=human, adapt=False, seed=4,
                              sensor=SensorConfig(frame="sensor")))


@pytest.fixture(scope="module")
def quiet_push_run() -> SimResult:
    """As ``push_run`` without sensor noise or bias (and no human noise)."""
    human = HumanConfig(interactions=(Interaction(0.5, 3.5, POLISHING_STAR),), noise=0.0)
    return simulate(SimConfig(duration=4.0, human=human, adapt=False, seed=5,
                              sensor=QUIET_SENSOR))


@pytest.fixture(scope="module")
def adapt_run() -> SimResult:
    """Polishing with the online law on and a 17 s interaction."""
    human = HumanConfig(interactions=(Interaction(1.0, 18.0, POLISHING_STAR),))
    return simulate(SimConfig(duration=19.0, human=human, seed=6))


# ----------------------------------------------------------------------------- the robot


def test_lwr_is_a_registered_robosuite_robot() -> None:
    from robosuite.models.robots.robot_model import REGISTERED_ROBOTS
    from robosuite.robots import ROBOT_CLASS_MAPPING, FixedBaseRobot

    from dsreplay.sim.physics import models

    assert REGISTERED_ROBOTS["LWR4"] is models.LWR4
    assert ROBOT_CLASS_MAPPING["LWR4"] is FixedBaseRobot
    lwr = models.LWR4()
    assert len(lwr.joints) == 7 and len(lwr.actuators) == 7
    assert lwr.default_gripper == {"right": models.TOOL_NAME}


def test_lwr_kinematics_and_dynamics(free_run: SimResult) -> None:
    import mujoco

    from dsreplay.sim.physics.world import build_world

    w = build_world("lwr", table=False)
    m, d = w.model, w.data
    lim = np.degrees(m.jnt_range[m.dof_jntid[w.dof_idx], 1])
    np.testing.assert_allclose(lim, [170, 120, 170, 120, 170, 120, 170], atol=0.01)
    np.testing.assert_allclose(w.torque_limit, [176, 176, 100, 100, 100, 30, 30])
    w.set_arm_qpos(np.zeros(7))
    # straight up: 0.3105 shoulder + 0.40 + 0.39 + 0.078 flange + 0.13 tool
    np.testing.assert_allclose(w.tcp_position(), [0, 0, 0.3105 + 0.4 + 0.39 + 0.078 + 0.13],
                               atol=1e-9)
    flange = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0_right_hand")
    np.testing.assert_allclose(w.to_base(d.xpos[flange]), [0, 0, 1.1785], atol=1e-9)
    links = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"robot0_link_{i}")
             for i in range(1, 8)]
    np.testing.assert_allclose(m.body_mass[links], [2.7, 2.7, 2.6, 2.6, 1.7, 1.6, 0.3])
    assert np.all(m.body_inertia[links] > 0)
    assert free_run.robot == "LWR4"


def test_unknown_robot_is_a_config_error() -> None:
    from dsreplay.sim.physics import resolve_robot

    assert resolve_robot("iiwa") == "IIWA"
    assert resolve_robot("lwr4+") == "LWR4"
    with pytest.raises(ConfigError, match=r"sim\.robot"):
        resolve_robot("no_such_arm")


def test_robosuite_import_is_quiet() -> None:
    code = ("from dsreplay.sim.physics.world import build_world; "
            "build_world('LWR4', table=False)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout == "" and out.stderr == ""


# ----------------------------------------------------------------------------- control


def test_controller_tracks_the_limit_cycle_without_a_human(free_run: SimResult) -> None:
    r = free_run
    late = r.t > 4.0  # the limit cycle is reached from the start point within a few s
    theta0 = r.params.init
    np.testing.assert_array_equal(r.theta[-1], theta0)  # gate closed: no adaptation
    cx, cy, a = theta0[0], theta0[1], theta0[2]
    radius = np.hypot(r.position[late, 0] - cx, r.position[late, 1] - cy)
    assert abs(radius.mean() - a) < 0.008  # on the r0 * a = 10 cm circle
    assert radius.std() < 0.004
    err = np.linalg.norm(r.linear[late, :2] - r.xdot_d[late, :2], axis=1)
    speed = np.linalg.norm(r.xdot_d[late, :2], axis=1)
    assert err.mean() < 0.025 and err.mean() < 0.2 * speed.mean()
    # the pad stays on the table with the preload (~2 N): never above the 10 N gate
    assert np.all(np.linalg.norm(r.wrench[:, :3], axis=1) < 10.0)
    assert 0.5 < r.contact_force[late, 2].mean() < 5.0
    # tool held vertical: the TCP z axis points down, R_zz = 1 - 2 (qx^2 + qy^2) ~ -1
    q = r.orientation[late]
    assert np.all(1.0 - 2.0 * (q[:, 0] ** 2 + q[:, 1] ** 2) < -0.999)


def test_human_force_moves_the_robot(push_run: SimResult) -> None:
    r = push_run
    on = r.envelope > 0.99
    assert on.sum() > 1000
    fh = np.linalg.norm(r.human_force[on], axis=1)
    assert fh.min() > 10.0  # the press keeps |F_h| above the adaptation gate
    assert np.linalg.norm(r.wrench[on, :3], axis=1).min() > 10.0  # and so does the reading
    f_star = np.asarray(r.task.velocity(r.position[on, :2], np.asarray(POLISHING_STAR), 0))
    v, vd = r.linear[on, :2], r.xdot_d[on, :2]
    # the robot's velocity leaves its own DS and moves toward the human's (Eq. 8)
    d_star = np.linalg.norm(v - f_star, axis=1).mean()
    d_robot = np.linalg.norm(vd - f_star, axis=1).mean()
    assert d_star < 0.5 * d_robot
    off = r.envelope == 0
    assert np.linalg.norm(r.human_force[off], axis=1).max() == 0.0


def test_logged_wrench_matches_applied_forces(push_run: SimResult,
                                              quiet_push_run: SimResult) -> None:
    # noise-free: reading == human + contact force up to the tool's inertia (m a, 0.4 kg)
    q = quiet_push_run
    res = q.wrench_base[:, :3] - (q.human_force + q.contact_force)
    assert np.abs(res).mean() < 0.1 and np.abs(res).max() < 1.0
    # with noise and bias, in the sensor frame (frame_id says so)
    r = push_run
    assert r.wrench_frame == "ft_sensor_link"
    applied = r.human_force + r.contact_force
    res = r.wrench_base[:, :3] - applied
    bias = res.mean(axis=0)
    assert np.all(np.abs(bias) < 2.0)  # the per-run sensor bias (std 0.5 N)
    assert np.sqrt(((res - bias) ** 2).mean(axis=0)).max() < 0.6  # filtered 0.4 N noise
    # the sensor frame is the tool's: a rotation of base_link with z along the tool, down
    np.testing.assert_allclose(np.linalg.norm(r.wrench[:, :3], axis=1),
                               np.linalg.norm(r.wrench_base[:, :3], axis=1), atol=1e-9)
    norm = np.linalg.norm(r.wrench[:, :3], axis=1)
    assert np.all(np.abs(r.wrench[:, 2] + r.wrench_base[:, 2]) < 0.1 * norm + 0.05)
    assert np.abs(r.wrench_true[:, :3] - applied).mean() < 0.15


# ----------------------------------------------------------------------------- adaptation


def test_online_adaptation_moves_theta_toward_theta_star(adapt_run: SimResult) -> None:
    r = adapt_run
    star = np.asarray(POLISHING_STAR)
    e0 = ellipse_errors(r.params.init, star)
    e1 = ellipse_errors(r.theta[-1], star)
    assert e1["centre"] < 0.4 * e0["centre"]
    assert e1["axes"] < 0.6 * e0["axes"]
    # the logged Theta(t) is what the law gives when replayed over the logged streams
    rr = replay(r.task, r.streams(), r.hyper, r.params)
    np.testing.assert_allclose(rr.theta_final, r.theta[-1], atol=1e-9)


def test_adaptation_off_keeps_theta(push_run: SimResult) -> None:
    assert np.all(push_run.theta == push_run.params.init)
    assert push_run.truth["adapt"] is False


def test_polishing_truth_expresses_every_parameter(adapt_run: SimResult) -> None:
    """A guiding polishing human expresses all five parameters, for as long as the log shows
    the gate on while they held the tool."""
    ts = adapt_run.truth["segments"][0]
    assert ts["expressed"] == list(adapt_run.task.param_names)
    on = (adapt_run.envelope > 0) & (np.linalg.norm(adapt_run.wrench_base[:, :3], axis=1) > 10)
    assert ts["gate_time"]["polishing"] == pytest.approx(
        np.count_nonzero(on) / adapt_run.config.log_rate, abs=0.02)
    assert ts["gate_time"]["polishing"] > 14.0


def test_pickplace_switches_and_adapts_the_pick_target() -> None:
    r = simulate(SimConfig(task="pickplace", duration=16.0, seed=7))
    names = r.task.param_names
    star = np.asarray(r.truth["segments"][0]["theta_star"])
    pick = [names.index(f"pick.{a}") for a in "xy"]
    err0 = np.linalg.norm(r.params.init[pick] - star[pick])
    err1 = np.linalg.norm(r.theta[-1, pick] - star[pick])
    assert err1 < 0.2 * err0
    assert set(np.unique(r.mode).tolist()) == {0, 1, 2}  # pick, via and place all ran
    # heights not adapted by default (the paper adapts x and y)
    for label in ("pick", "place"):
        k = names.index(f"{label}.z")
        assert r.theta[-1, k] == r.params.init[k]


@pytest.mark.parametrize(("start", "seed"), [(1.0, 0), (1.04, 1), (1.07, 2), (1.1, 3),
                                             (1.13, 4)])
def test_pickplace_human_demonstrates_the_pick_intent(start: float, seed: int) -> None:
    """The human's pick interval opens while the robot is about to reach its pick target
    (it arrives at ~1.15 s). Before the fix the robot switched to the via DS before the force
    passed the gate in 4 of these 5 runs, and the human pushed the via DS for 9 s while the
    truth claimed the pick intent. Now the human waits for the pick DS's next turn and holds
    it there, and the truth's ``expressed`` says what the log shows."""
    from dsreplay.sim.run import sim_config

    r = simulate(sim_config(task="pickplace", duration=12.0, intervals=f"{start}-11",
                            seed=seed))
    ts = r.truth["segments"][0]
    assert ts["mode"] == "pick"
    names = list(r.task.param_names)
    modes = [m.name for m in r.task.modes]
    # from the log alone: human engaged (s(t) > 0) with the measured force above the gate
    on = ((r.envelope > 0) & (np.linalg.norm(r.wrench_base[:, :3], axis=1) > 10.0)
          & (r.t >= ts["t_start"]) & (r.t <= ts["t_end"]))
    seconds = {m: float(np.count_nonzero(on & (r.mode == i))) / r.config.log_rate
               for i, m in enumerate(modes)}
    assert seconds["pick"] > 4.0  # the pick intent really was demonstrated
    assert seconds["via"] == 0.0 and seconds["place"] == 0.0  # and nothing else
    assert ts["gate_time"]["pick"] == pytest.approx(seconds["pick"], abs=0.02)
    assert ts["expressed"] == ["pick.x", "pick.y"]  # the human presses along z, guides x, y
    pick = [names.index("pick.x"), names.index("pick.y")]
    star = np.asarray(ts["theta_star"])[pick]
    end = r.theta[np.flatnonzero(r.t <= ts["t_end"])[-1], pick]
    assert np.linalg.norm(end - star) < 0.3 * np.linalg.norm(r.params.init[pick] - star)


def test_pickplace_interval_with_no_turn_of_its_ds_expresses_nothing() -> None:
    """A place interval that closes before the robot runs the place DS: nothing expressed."""
    cfg = SimConfig.from_dict({"task": "pickplace", "duration": 3.0, "seed": 1, "human": {
        "interactions": [{"t_start": 0.3, "t_end": 1.0, "mode": "place",
                          "theta_star": {"place.x": -0.6}}]}})
    r = simulate(cfg)
    ts = r.truth["segments"][0]
    assert ts["engaged"] == [] and ts["expressed"] == [] and ts["gate_time"] == {}
    assert np.all(r.envelope == 0)


def test_other_robosuite_arm_runs() -> None:
    r = simulate(SimConfig(robot="iiwa", duration=4.0, human=NO_HUMAN, settle=0.5))
    assert r.robot == "IIWA" and len(r.joint_names) == 7
    assert np.all(np.isfinite(r.position))
    late = r.t > 2.0
    # robosuite's iiwa model carries a large joint armature (5 / (i + 1) kg m^2): with the same
    # D the heavier arm lags more on the cycle than the LWR 4+
    err = np.linalg.norm(r.linear[late, :2] - r.xdot_d[late, :2], axis=1)
    assert err.mean() < 0.1
    radius = np.hypot(r.position[late, 0] - r.params.init[0], r.position[late, 1])
    assert abs(radius.mean() - r.params.init[2]) < 0.04
    assert abs(r.position[late, 2].mean() - r.config.surface_z) < 0.02  # on the table


def test_point_velocity_equals_the_library_ds() -> None:
    from dsreplay.ds import make_task
    from dsreplay.sim.physics.fastds import point_velocity

    rng = np.random.default_rng(1)
    for kind in ("polishing", "pickplace"):
        task = make_task(kind)
        f = point_velocity(task)
        assert f.__name__ == "quick"  # the fast path, not the fallback
        for _ in range(200):
            th = rng.uniform(task.parameters.lower, task.parameters.upper)
            mode = int(rng.integers(len(task.modes)))
            x = rng.normal(-0.4, 0.3, task.dim)
            np.testing.assert_allclose(f(x, th, mode), task.velocity(x, th, mode),
                                       rtol=1e-10, atol=1e-13)


# ----------------------------------------------------------------------------- config


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="theta_star"):
        SimConfig(human=HumanConfig(interactions=(Interaction(1, 2, (0.0,)),))).resolved()
    with pytest.raises(ConfigError, match=r"sim\.log_rate"):
        SimConfig(log_rate=300.0).resolved()
    with pytest.raises(ConfigError, match=r"sim\.human\.kh"):
        SimConfig.from_dict({"human": {"kh": 1.0}})
    with pytest.raises(ConfigError, match="mode"):
        SimConfig(task="pickplace", human=HumanConfig(
            interactions=(Interaction(1, 2, tuple([0.0] * 9), "grasp"),))).resolved()
    cfg = SimConfig.from_dict({
        "task": "polishing", "duration": 30,
        "human": {"k_h": 300, "interactions": [{"t_start": 2, "t_end": 20,
                                                "theta_star": {"cx": -0.45}}]},
        "hyper": {"epsilon": 2.0}, "sensor": {"frame": "sensor"}})
    r = cfg.resolved()
    assert r.human is not None and r.human.k_h == 300
    assert r.human.interactions[0].theta_star[0] == -0.45
    assert r.hyper is not None and r.hyper.epsilon == 2.0 and r.hyper.window == 5.0
    json.dumps(r.to_dict())


def test_progress_is_reported() -> None:
    seen: list[float] = []
    simulate(SimConfig(duration=0.5, human=NO_HUMAN, settle=0.1), progress=seen.append)
    assert seen[0] == 0.0 and seen[-1] == 1.0 and len(seen) >= 50
    assert all(b >= a for a, b in itertools.pairwise(seen))


# ----------------------------------------------------------------------------- logs


def _read_mcap(path: Path) -> tuple[dict[str, list[Any]], dict[str, dict[str, str]]]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    msgs: dict[str, list[Any]] = {}
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for _schema, channel, _msg, dec in reader.iter_decoded_messages():
            msgs.setdefault(channel.topic, []).append(dec)
    return msgs, meta


def _streams_from_mcap(path: Path) -> tuple[Streams, dict[str, Any], dict[str, Any]]:
    msgs, meta = _read_mcap(path)
    pose, twist, wrench = msgs[POSE_TOPIC], msgs[TWIST_TOPIC], msgs[WRENCH_TOPIC]
    t = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in pose])
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in pose])
    vel = np.array([[m.twist.linear.x, m.twist.linear.y, m.twist.linear.z] for m in twist])
    w = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z,
                   m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z] for m in wrench])
    cfg = json.loads(meta[CONFIG_RECORD]["json"])
    truth = json.loads(meta[TRUTH_RECORD]["json"])
    streams = Streams(t=t - t[0], position=pos, wrench=w, velocity=vel,
                      axes=tuple(cfg["streams"]["axes"]), t0=float(t[0]))
    return streams, cfg, truth


def test_log_reads_back_in_every_format(push_run: SimResult, tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    r = push_run
    expected = {POSE_TOPIC, TWIST_TOPIC, WRENCH_TOPIC, JOINTS_TOPIC, XDOT_D_TOPIC, THETA_TOPIC,
                MODE_TOPIC}
    path = write_sim_log(r, tmp_path / "sim.mcap")
    msgs, meta = _read_mcap(path)
    assert expected <= set(msgs)
    assert all(len(msgs[k]) == r.n for k in expected)
    assert msgs[WRENCH_TOPIC][0].header.frame_id == "ft_sensor_link"
    assert msgs[POSE_TOPIC][0].header.frame_id == "base_link"
    assert list(msgs[JOINTS_TOPIC][0].name) == [f"lwr_joint_{i}" for i in range(1, 8)]
    assert msgs[THETA_TOPIC][0].layout.dim[0].label == "cx,cy,a,b,phi"
    np.testing.assert_allclose(msgs[THETA_TOPIC][-1].data, r.theta[-1])
    truth = json.loads(meta[TRUTH_RECORD]["json"])
    assert truth["param_names"] == ["cx", "cy", "a", "b", "phi"]
    seg = truth["segments"][0]
    assert (seg["t_start"], seg["t_end"]) == (1.5, 7.5)
    assert seg["theta_star"] == list(POLISHING_STAR)
    for key in ("k_h", "press", "noise", "seed", "robot", "sim"):
        assert key in truth
    cfg = json.loads(meta[CONFIG_RECORD]["json"])
    assert set(cfg) == {"streams", "task", "adaptation"}
    assert cfg["task"]["kind"] == "polishing" and set(cfg["task"]["params"]) == set(
        r.task.param_names)
    assert Hyperparameters.from_dict(cfg["adaptation"]) == r.hyper
    for fmt, name in (("ros1", "sim.bag"), ("ros2-sqlite3", "bag_sqlite"),
                      ("ros2-mcap", "bag_mcap")):
        out = write_sim_log(r, tmp_path / name, format=fmt)
        store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_JAZZY)
        with AnyReader([out], default_typestore=store) as rd:
            counts = {c.topic: c.msgcount for c in rd.connections}
            assert all(counts[k] == r.n for k in expected)
            conns = [c for c in rd.connections if c.topic == "/dsreplay/metadata"]
            docs = [rd.deserialize(raw, c.msgtype).data for c, _t, raw in
                    rd.messages(connections=conns)]
        records = json.loads(docs[0])
        assert json.loads(records[TRUTH_RECORD]["json"])["segments"][0]["t_end"] == 7.5


def test_embedded_config_is_a_valid_fit_config(push_run: SimResult, tmp_path: Path) -> None:
    fitting = pytest.importorskip("dsreplay.fitting.config")
    path = write_sim_log(push_run, tmp_path / "sim.mcap")
    _msgs, meta = _read_mcap(path)
    cfg = fitting.resolve([json.loads(meta[CONFIG_RECORD]["json"])])
    assert cfg.task_kind == "polishing"
    assert cfg.hyper == push_run.hyper
    task = cfg.build_task()
    np.testing.assert_allclose(task.parameters.init, push_run.params.init)


# ----------------------------------------------------------------------------- round trips


@pytest.mark.slow
def test_polishing_round_trip_recovers_theta_star(tmp_path: Path) -> None:
    r = simulate(SimConfig(task="polishing", duration=60.0, seed=11))
    path = write_sim_log(r, tmp_path / "polish.mcap")
    streams, cfg, truth = _streams_from_mcap(path)
    hyper = Hyperparameters.from_dict(cfg["adaptation"])
    rr = replay(r.task, streams, hyper, r.params)
    star = truth["segments"][0]["theta_star"]
    err = ellipse_errors(rr.theta_final, star)
    assert err["centre"] < 0.015 and err["axes"] < 0.015 and err["phi"] < 0.1


@pytest.mark.slow
def test_pickplace_round_trip_recovers_targets(tmp_path: Path) -> None:
    r = simulate(SimConfig(task="pickplace", duration=60.0, seed=12))
    path = write_sim_log(r, tmp_path / "pp.mcap")
    streams, cfg, truth = _streams_from_mcap(path)
    rr = replay(r.task, streams, Hyperparameters.from_dict(cfg["adaptation"]), r.params)
    star = np.asarray(truth["segments"][0]["theta_star"])
    names = list(r.task.param_names)
    for label in ("pick", "place"):
        idx = [names.index(f"{label}.{a}") for a in "xyz"]
        assert np.linalg.norm(rr.theta_final[idx] - star[idx]) < 0.015
