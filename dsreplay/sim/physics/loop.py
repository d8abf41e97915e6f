"""``simulate``: the closed loop of Fig. 2 on a simulated KUKA LWR 4+.

At every control tick (500 Hz by default, one MuJoCo step):

1. ``mj_step1``: kinematics, Jacobians, mass matrix and bias forces of the current state;
2. the human (:mod:`~dsreplay.sim.physics.human`) computes F_h from the true TCP state and
   applies it to the tool (``xfrc_applied``);
3. the robot's DS gives xdot_d = f(x_r; Theta(t)) (Eq. 3) of the active mode; the impedance
   controller (Eq. 2) turns it into joint torques;
4. ``mj_step2``: actuation, contact, integration; the F/T sensor reads F_ext;
5. the online law (Eqs. 4-7, :class:`~dsreplay.adaptation.OnlineAdapter`) is fed the measured
   (t, x_r, xdot_r, ||F_ext||) and updates Theta every Delta t while ||F_ext|| > 10 N.

Everything the robot would log is recorded at ``log_rate``: TCP pose and twist, the F/T
reading, joint states, xdot_d, Theta(t) and the mode, plus the ground truth (the human's force,
the contact force, the envelope) for tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from dataclasses import field as dc_field
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.adaptation.online import OnlineAdapter
from dsreplay.ds.base import Task
from dsreplay.ds.params import Parameters
from dsreplay.sim.physics.config import SimConfig, start_position
from dsreplay.sim.physics.controller import ImpedanceController
from dsreplay.sim.physics.fastds import point_velocity
from dsreplay.sim.physics.human import Human
from dsreplay.sim.physics.sensor import ForceTorqueSensor, contact_force
from dsreplay.sim.physics.world import World, build_world, tool_down_rotation
from dsreplay.sim.truth import expressed_parameters, guided_axes
from dsreplay.streams.series import AXIS_NAMES, Streams

FloatArray = NDArray[np.float64]

Progress = Callable[[float], None]


@dataclass(frozen=True)
class SimResult:
    """A simulated interaction log and the truth behind it (base_link frame throughout).

    Attributes:
        config: the resolved :class:`SimConfig`.
        task, params, hyper: the task, the robot's Theta(0)/bounds and the online law.
        t: (N,) seconds from the first logged sample.
        position: (N, 3) TCP position; orientation: (N, 4) TCP quaternion xyzw.
        linear, angular: (N, 3) measured TCP twist [m/s], [rad/s].
        wrench: (N, 6) the F/T reading as logged (frame ``wrench_frame``).
        wrench_base: (N, 6) the same reading in base_link.
        wrench_true: (N, 6) noise-free external wrench on the tool, base_link.
        joint_names, q, qd, effort: joint states (effort = commanded torque).
        xdot_d: (N, 3) desired velocity sent to the controller.
        theta: (N, p) the robot's Theta(t); mode: (N,) its active DS.
        human_force: (N, 3) applied human force; contact_force: (N, 3) table on pad.
        envelope: (N,) the human's s(t) (0 = hands off).
        truth: the ground-truth record stored in logs (``dsreplay.ground_truth``).
        robot: robosuite robot name; wrench_frame: ROS frame id of ``wrench``.
        wall_time: seconds spent simulating; build_time: building the world; cpu_time:
            process CPU seconds of the loop (wall_time minus waiting for a busy machine).
    """

    config: SimConfig
    task: Task
    params: Parameters
    hyper: Hyperparameters
    t: FloatArray
    position: FloatArray
    orientation: FloatArray
    linear: FloatArray
    angular: FloatArray
    wrench: FloatArray
    wrench_base: FloatArray
    wrench_true: FloatArray
    joint_names: tuple[str, ...]
    q: FloatArray
    qd: FloatArray
    effort: FloatArray
    xdot_d: FloatArray
    theta: FloatArray
    mode: NDArray[np.int64]
    human_force: FloatArray
    contact_force: FloatArray
    envelope: FloatArray
    truth: dict[str, Any]
    robot: str
    wrench_frame: str
    wall_time: float = 0.0
    build_time: float = 0.0
    cpu_time: float = 0.0
    info: dict[str, Any] = dc_field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second (loop only)."""
        return self.duration / self.wall_time if self.wall_time > 0 else float("inf")

    def streams(self) -> Streams:
        """The log as :class:`~dsreplay.streams.Streams` (wrench in base_link)."""
        return Streams(
            t=self.t.copy(), position=self.position.copy(), wrench=self.wrench_base.copy(),
            velocity=self.linear.copy(), axes=tuple(self.task.axes), t0=0.0,
            orientation=self.orientation.copy(),
            extras={"theta": self.theta.copy(), "mode": self.mode.copy(),
                    "xdot_d": self.xdot_d.copy()},
            info={"source": "dsreplay.sim.physics", "robot": self.robot},
        )


def _null_params(params: Parameters) -> Parameters:
    return Parameters(params.names, params.init, params.lower, params.upper,
                      np.zeros(params.p, dtype=bool), params.prefix)


def simulate(config: SimConfig, progress: Progress | None = None) -> SimResult:
    """Run the closed loop (Fig. 2) and return the log; ``progress(fraction)`` is called
    about a hundred times with the fraction of simulated time done (0..1)."""
    cfg = config.resolved()
    assert cfg.params is not None and cfg.hyper is not None and cfg.human is not None
    assert cfg.gains is not None
    params, hyper, hcfg, gains = cfg.params, cfg.hyper, cfg.human, cfg.gains
    task = cfg.make_task()
    axis_idx = [AXIS_NAMES.index(a) for a in task.axes]
    dt = 1.0 / cfg.rate
    rng = np.random.default_rng(cfg.seed)

    t_build = time.perf_counter()
    world = build_world(cfg.robot, surface_z=cfg.surface_z, table_center=cfg.table_center,
                        table_friction=cfg.friction, timestep=dt,
                        pad_stiffness=cfg.pad_stiffness)
    m, d = world.model, world.data
    x_start = start_position(task, params, cfg.x0, axis_idx, cfg.surface_z)
    on_table = 2 not in axis_idx
    if on_table:
        x_start[2] = cfg.surface_z + 0.002
    q_seed = np.asarray(world.env.robots[0].init_qpos, dtype=np.float64)
    world.set_arm_qpos(q_seed)
    rot = tool_down_rotation(world.tcp_rotation())
    q0 = world.solve_ik(x_start, rot, q_seed)
    world.set_arm_qpos(q0)
    hold = x_start.copy()
    if on_table:
        k_hold = gains.hold_damping * gains.hold_rate
        hold[2] = cfg.surface_z - cfg.preload / k_hold - cfg.preload / cfg.pad_stiffness
    ctl = ImpedanceController(world, gains, tuple(axis_idx), hold, rot, q0)
    build_time = time.perf_counter() - t_build

    # Settle (not logged): hold still (xdot_d = 0 on the DS axes) until the pad rests on the
    # table -- an integral action moves the hold height until the contact force is the
    # preload -- then run in: the initial DS fades in over the last 0.5 s, so that the log
    # starts with the robot already moving (no step in xdot_d at t = 0).
    zero = np.zeros(len(axis_idx))
    n_settle = round(cfg.settle / dt)
    n_run_in = min(n_settle // 2, round(0.5 / dt))
    k_hold = gains.hold_damping * gains.hold_rate
    k_eff = k_hold * cfg.pad_stiffness / (k_hold + cfg.pad_stiffness)
    mode0 = task.cycle[0]
    for k in range(n_settle):
        mujoco.mj_step1(m, d)
        s = ctl.read()
        left = n_settle - k
        if left <= n_run_in:
            fade = 0.5 - 0.5 * np.cos(np.pi * (n_run_in - left + 1) / n_run_in)
            v_ds = fade * np.asarray(task.velocity(s.x[axis_idx], params.init, mode0))
        else:
            v_ds = zero
        ctl.apply(ctl.torques(s, ctl.desired_velocity(s, v_ds)))
        mujoco.mj_step2(m, d)
        if on_table and n_settle // 5 < k < n_settle - n_run_in:
            f_c = float(contact_force(world)[2])
            ctl.hold_target[2] += (f_c - cfg.preload) / (k_eff * 0.1) * dt

    adapter = OnlineAdapter(task, hyper, params if cfg.adapt else _null_params(params))
    field = point_velocity(task)
    human = Human(hcfg, task, axis_idx, dt, rng, field)
    sensor = ForceTorqueSensor(cfg.sensor, world, rng, dt)
    n_ticks = round(cfg.duration / dt) + 1
    every = round(cfg.rate / cfg.log_rate)
    rec = _Recorder((n_ticks - 1) // every + 1, world.n, params.p)
    sc = cfg.sensor
    twist_noise = NoiseBlock(rng, np.array([sc.twist_noise] * 3 + [sc.angular_noise] * 3))
    quat = np.empty(4)
    buf6 = np.zeros(6)
    base_rot = world.base_rot
    identity_base = bool(np.allclose(base_rot, np.eye(3)))
    tool = world.tool_body
    report = max(1, n_ticks // 100)
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    j = 0
    for k in range(n_ticks):
        t = k * dt
        mujoco.mj_step1(m, d)
        s = ctl.read()
        f_h, env = human.force(t, s.x, s.v, adapter.mode, adapter.theta)
        d.xfrc_applied[tool, :3] = f_h if identity_base else base_rot @ f_h
        # xdot_d = f(x_r; Theta(t)) of the active DS (== adapter.desired_velocity, faster)
        xdot_d = ctl.desired_velocity(s, field(s.x[axis_idx], adapter.theta, adapter.mode))
        tau = ctl.torques(s, xdot_d)
        ctl.apply(tau)
        mujoco.mj_step2(m, d)
        reading, true_b = sensor.read()
        twist = np.concatenate((s.v, s.omega)) + twist_noise.next()
        fnorm = float(np.sqrt(reading[0] ** 2 + reading[1] ** 2 + reading[2] ** 2))
        adapter.push(t, s.x[axis_idx], twist[axis_idx], fnorm)
        if k % every == 0:
            rec.t[j] = t
            rec.pos[j] = s.x
            mujoco.mju_mat2Quat(quat, s.rot.ravel())
            rec.quat[j] = (quat[1], quat[2], quat[3], quat[0])
            rec.lin[j] = twist[:3]
            rec.ang[j] = twist[3:]
            rec.wrench[j] = reading
            rec.wrench_true[j] = true_b
            rec.q[j] = s.q
            rec.qd[j] = s.qd
            rec.effort[j] = tau
            rec.xdot_d[j] = xdot_d
            rec.theta[j] = adapter.theta
            rec.mode[j] = adapter.mode
            rec.human[j] = f_h
            rec.contact[j] = contact_force(world, buf6)
            rec.env[j] = env
            rec.engaged[j] = human.engaged_index
            rec.fnorm[j] = fnorm
            j += 1
        if progress is not None and k % report == 0:
            progress(k / n_ticks)
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    if progress is not None:
        progress(1.0)
    if sc.joint_velocity_noise > 0:
        rec.qd += rng.normal(0.0, sc.joint_velocity_noise, rec.qd.shape)
    wrench_base = rec.wrench.copy() if sc.frame == "base" else _sensor_to_base(
        world, rec.wrench, rec.quat)
    gate = rec.fnorm > hyper.force_threshold
    truth = ground_truth(cfg, task, params, human, world,
                         (rec.t, gate, rec.mode, rec.engaged, axis_idx))
    return SimResult(
        config=cfg, task=task, params=params, hyper=hyper, t=rec.t, position=rec.pos,
        orientation=rec.quat, linear=rec.lin, angular=rec.ang, wrench=rec.wrench,
        wrench_base=wrench_base, wrench_true=rec.wrench_true,
        joint_names=world.joint_names, q=rec.q, qd=rec.qd, effort=rec.effort,
        xdot_d=rec.xdot_d, theta=rec.theta, mode=rec.mode, human_force=rec.human,
        contact_force=rec.contact, envelope=rec.env, truth=truth, robot=world.robot,
        wrench_frame=sc.frame_id, wall_time=wall, build_time=build_time, cpu_time=cpu,
        info={"hold_target": hold.tolist(), "q0": q0.tolist(), "tool_mass": world.tool_mass},
    )


class NoiseBlock:
    """Gaussian noise of per-column std ``sigma``, drawn in blocks (fast per-tick rows)."""

    def __init__(self, rng: np.random.Generator, sigma: FloatArray, block: int = 4096) -> None:
        self.rng = rng
        self.sigma = np.asarray(sigma, dtype=np.float64)
        self.block = block
        self._buf: FloatArray = np.empty((0, self.sigma.shape[0]))
        self._i = 0

    def next(self) -> FloatArray:
        if self._i >= self._buf.shape[0]:
            self._buf = self.rng.standard_normal((self.block, self.sigma.shape[0])) * self.sigma
            self._i = 0
        row: FloatArray = self._buf[self._i]
        self._i += 1
        return row


class _Recorder:
    """Preallocated per-sample arrays of one run."""

    def __init__(self, n: int, nj: int, p: int) -> None:
        self.t: FloatArray = np.empty(n)
        self.pos: FloatArray = np.empty((n, 3))
        self.quat: FloatArray = np.empty((n, 4))
        self.lin: FloatArray = np.empty((n, 3))
        self.ang: FloatArray = np.empty((n, 3))
        self.wrench: FloatArray = np.empty((n, 6))
        self.wrench_true: FloatArray = np.empty((n, 6))
        self.q: FloatArray = np.empty((n, nj))
        self.qd: FloatArray = np.empty((n, nj))
        self.effort: FloatArray = np.empty((n, nj))
        self.xdot_d: FloatArray = np.empty((n, 3))
        self.theta: FloatArray = np.empty((n, p))
        self.mode: NDArray[np.int64] = np.empty(n, dtype=np.int64)
        self.human: FloatArray = np.empty((n, 3))
        self.contact: FloatArray = np.empty((n, 3))
        self.env: FloatArray = np.empty(n)
        self.engaged: NDArray[np.int64] = np.empty(n, dtype=np.int64)
        self.fnorm: FloatArray = np.empty(n)


def _sensor_to_base(world: World, wrench: FloatArray, quat_xyzw: FloatArray) -> FloatArray:
    """Rotate sensor-frame wrenches into base_link with the TCP orientation (same body)."""
    m, d = world.model, world.data
    r_tcp = d.site_xmat[world.tcp_site].reshape(3, 3)
    r_s = d.site_xmat[world.ft_site].reshape(3, 3)
    fixed = r_tcp.T @ r_s  # sensor orientation in the TCP frame (rigid tool)
    del m
    out = np.empty_like(wrench)
    for i in range(wrench.shape[0]):
        x, y, z, w = quat_xyzw[i]
        rt = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        r = rt @ fixed
        out[i, :3] = r @ wrench[i, :3]
        out[i, 3:] = r @ wrench[i, 3:]
    return out


Trace = tuple[FloatArray, NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64], list[int]]


def ground_truth(cfg: SimConfig, task: Task, params: Parameters, human: Human,
                 world: World, trace: Trace | None = None) -> dict[str, Any]:
    """The ``dsreplay.ground_truth`` record: intents per interval and the human model.

    With ``trace`` = (t, gate, mode, engaged interaction, DS axis indices) per logged sample,
    each segment gains ``expressed`` (the parameter names the human really demonstrated,
    :func:`~dsreplay.sim.truth.expressed_parameters`) and ``gate_time`` (seconds with the
    gate on per DS while engaged in it)."""
    h = human.cfg
    gains = cfg.gains
    assert gains is not None
    engaged: dict[int, list[list[float]]] = {}
    for i, t0, t1 in human.history:
        engaged.setdefault(i, []).append([float(t0), float(t1)])
    segments = []
    for i, it in enumerate(h.interactions):
        spans = engaged.get(i, [])
        extra: dict[str, Any] = {}
        if trace is not None:
            t, gate, mode, eng, axis_idx = trace
            names, times = expressed_parameters(
                task, t, gate, mode, eng, i, guided_axes(axis_idx, h.press_direction, h.press))
            extra = {"expressed": names if h.k_h > 0 else [], "gate_time": times}
        segments.append({
            "t_start": float(it.t_start), "t_end": float(it.t_end),
            "theta_star": [float(v) for v in it.theta_star], "mode": it.mode,
            "engaged": spans,
            "engaged_start": spans[0][0] if spans else None,
            "engaged_end": spans[-1][1] if spans else None,
            **extra,
        })
    sc = cfg.sensor
    return {
        "param_names": list(params.names),
        "segments": segments,
        "theta0": params.init.tolist(),
        "simulator": "physics",
        "robot": world.robot,
        "k_h": h.k_h, "press": h.press, "press_direction": list(h.press_direction),
        "noise": {"human_force": h.noise, "human_tau": h.noise_tau,
                  "force": sc.force_noise, "torque": sc.torque_noise,
                  "force_bias": sc.force_bias, "torque_bias": sc.torque_bias,
                  "ft_cutoff": sc.cutoff, "twist": sc.twist_noise,
                  "angular": sc.angular_noise},
        "ramp": h.ramp,
        "damping": gains.damping,
        "alpha": h.k_h / (h.k_h + gains.damping),
        "rate": cfg.rate, "log_rate": cfg.log_rate, "seed": cfg.seed,
        "adapt": cfg.adapt, "surface_z": cfg.surface_z, "friction": cfg.friction,
        "wrench_frame": sc.frame_id,
    }
