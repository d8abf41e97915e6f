"""A kinematic interaction simulator: Eq. 8 integrated exactly, with online adaptation.

The robot follows xdot_r = (1 - alpha(t)) f(x; Theta(t)) + alpha(t) f(x; Theta*) + eta,
where alpha(t) ramps smoothly to ``alpha`` during the human's intervals and is 0 elsewhere;
Theta(t) adapts online with the law (Eqs. 4-7) from the noisy measurements, as on a robot.
During the intervals the human presses harder than the force gate. A "hold still" human
instead clamps the robot in place (xdot_r = 0), which excites at most m directions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.adaptation.online import OnlineAdapter
from dsreplay.ds.base import Task
from dsreplay.ds.params import Parameters
from dsreplay.errors import ConfigError
from dsreplay.sim.truth import can_engage, expressed_parameters
from dsreplay.streams.series import AXIS_NAMES, Streams
from dsreplay.validation import Boolean, Interval, Table, Vector, check

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Interaction:
    """One interval of human guidance toward ``theta_star`` (the whole Theta, p values).

    With ``mode`` set (e.g. ``"pick"``), the human waits within the interval until the robot
    runs that DS, still far enough from its target (:func:`~dsreplay.sim.truth.can_engage`),
    and then engages (as in the paper's Fig. 5: the human pulls the robot while it reaches for
    the picking target); pressing blocks the switch to the next DS. Should the robot switch
    away anyway, the human lets go and waits for the DS's next turn.
    """

    t_start: float
    t_end: float
    theta_star: tuple[float, ...]
    alpha: float = 1.0
    hold_still: bool = False
    mode: str | None = None


_NONNEG = [Interval(Real, 0, None)]
#: Declared constraints of the kinematic simulator's scalars (checked by
#: dsreplay.validation.check; field names as in ``[sim]``).
CONSTRAINTS: Table = {
    "duration": [Interval(Real, 0, None, closed="neither")],  # [s]
    "rate": [Interval(Real, 0, None, closed="neither")],  # [Hz]
    "adapt": [Boolean()],
    "plane": [Vector(3)],
    "position_noise": _NONNEG, "velocity_noise": _NONNEG, "force_noise": _NONNEG,
    "press": _NONNEG, "k_h": _NONNEG, "ramp": _NONNEG,
    "seed": [Interval(Integral, 0, None)],
}


@dataclass(frozen=True)
class KinematicConfig:
    """Settings of :func:`simulate_kinematic`.

    Attributes:
        duration: simulated time [s]; rate: sampling and control rate [Hz].
        interactions: the human's intervals and intents.
        hyper, params: the robot's online law and its Theta(0).
        adapt: run the law online (closed loop, as in the paper's experiments).
        x0: initial position on the DS axes (default: a point near the DS's attractor set).
        plane: the fixed coordinates of the axes the DS does not use (e.g. table height z).
        position_noise: std of the logged position [m]; velocity_noise: of the logged
            velocity [m/s]; force_noise: std of the logged force [N].
        press: the human's pressing force during interactions (down, and at least this
            much in total) [N]; k_h: gain of the force
            that pushes toward the intended velocity [N s/m]; ramp: onset/offset time [s].
    """

    duration: float = 60.0
    rate: float = 500.0
    interactions: tuple[Interaction, ...] = ()
    hyper: Hyperparameters = field(default_factory=Hyperparameters)
    params: Parameters | None = None
    adapt: bool = True
    x0: tuple[float, ...] | None = None
    plane: tuple[float, float, float] = (0.0, 0.0, 0.10)
    position_noise: float = 0.0002
    velocity_noise: float = 0.002
    force_noise: float = 0.3
    press: float = 15.0
    k_h: float = 150.0
    ramp: float = 0.3
    seed: int = 0

    def __post_init__(self) -> None:
        check("sim", CONSTRAINTS, self)
        for i, it in enumerate(self.interactions):
            if not 0 <= it.t_start < it.t_end:
                raise ConfigError(f"sim.interactions[{i}]", f"bad interval {it.t_start}-"
                                  f"{it.t_end}")
            if not 0 <= it.alpha <= 1:
                raise ConfigError(f"sim.interactions[{i}].alpha", "must lie in [0, 1]")


@dataclass(frozen=True)
class KinematicLog:
    """The simulated streams and the ground truth behind them."""

    streams: Streams
    theta_online: FloatArray  # (N, p) the robot's Theta at each sample
    mode_online: NDArray[np.int64]  # (N,)
    blend: FloatArray  # (N,) alpha(t)
    truth: dict[str, Any]


def _active_interaction(t: float, cfg: KinematicConfig, task: Task, mode: int, x: FloatArray,
                        theta: FloatArray, engaged: Interaction | None) -> Interaction | None:
    name = task.modes[mode].name
    for it in cfg.interactions:
        if not it.t_start <= t <= it.t_end:
            continue
        if it.mode is None:
            return it
        if it.mode == name and (it is engaged or can_engage(task, mode, x, theta, cfg.ramp)):
            return it
    return None


def _ramp(t: float, engaged_at: float, it: Interaction, ramp: float) -> float:
    """Smooth onset/offset (raised cosine over ``ramp`` seconds), times alpha."""
    r = min(1.0, (t - engaged_at) / ramp, (it.t_end - t) / ramp)
    return it.alpha * float(0.5 - 0.5 * np.cos(np.pi * max(0.0, r)))


def default_start(task: Task, params: Parameters) -> FloatArray:
    """A start point: on the initial limit cycle (polishing) or at the first target."""
    mode = task.modes[task.cycle[0]]
    th = params.init[list(mode.index)]
    if task.settings.get("ds") == "polishing":
        cx, cy, a, _, phi = th
        r = float(mode.ds.constants().get("radius", 1.0))
        return np.array([cx + r * a * np.cos(phi), cy + r * a * np.sin(phi)])
    return np.asarray(th, dtype=np.float64).copy()


def simulate_kinematic(task: Task, cfg: KinematicConfig,
                       progress: Callable[[float], None] | None = None) -> KinematicLog:
    """Integrate Eq. 8 at ``cfg.rate`` with the law adapting online; returns streams + truth."""
    params = cfg.params or task.parameters
    rng = np.random.default_rng(cfg.seed)
    n = round(cfg.duration * cfg.rate) + 1
    dt = 1.0 / cfg.rate
    t = np.arange(n, dtype=np.float64) * dt
    m = task.dim
    axis_idx = [AXIS_NAMES.index(a) for a in task.axes]
    x = np.asarray(cfg.x0, dtype=np.float64) if cfg.x0 is not None else default_start(
        task, params)
    if x.shape != (m,):
        raise ConfigError("sim.x0", f"needs {m} values on axes {task.axes}")
    adapter = OnlineAdapter(task, cfg.hyper, params)
    pos = np.empty((n, m))
    vel = np.empty((n, m))
    force = np.zeros((n, 3))
    theta_log = np.empty((n, params.p))
    mode_log = np.empty(n, dtype=np.int64)
    blend = np.zeros(n)
    engaged_log = np.full(n, -1, dtype=np.int64)
    order = {id(it): k for k, it in enumerate(cfg.interactions)}
    pos_noise = rng.normal(0.0, cfg.position_noise, (n, m))
    vel_noise = rng.normal(0.0, cfg.velocity_noise, (n, m))
    f_noise = rng.normal(0.0, cfg.force_noise, (n, 3))
    held: FloatArray | None = None
    down = np.zeros(3)
    down[2] = -1.0
    engaged: Interaction | None = None
    engaged_at = 0.0
    for i in range(n):
        theta = adapter.theta
        mode = adapter.mode
        it = _active_interaction(float(t[i]), cfg, task, mode, x, theta, engaged)
        if it is None and engaged is not None and engaged.mode is None \
                and t[i] <= engaged.t_end:
            it = engaged  # a DS-agnostic human keeps holding on through a switch
        if it is not engaged:
            engaged, engaged_at = it, float(t[i])
        a = _ramp(float(t[i]), engaged_at, it, cfg.ramp) if it is not None else 0.0
        f_robot = task.velocity(x, theta, mode)
        if it is not None and it.hold_still:
            held = x.copy() if held is None else held
            v = np.zeros(m)
            x = held
            push = -f_robot
        elif it is not None:
            held = None
            f_star = task.velocity(x, np.asarray(it.theta_star), mode)
            v = (1.0 - a) * f_robot + a * f_star
            push = f_star - f_robot
        else:
            held = None
            v = f_robot
            push = np.zeros(m)
        pos[i] = x
        vel[i] = v
        theta_log[i] = theta
        mode_log[i] = mode
        blend[i] = a
        engaged_log[i] = order[id(it)] if it is not None else -1
        if it is not None:
            on = a / it.alpha if it.alpha > 0 else 1.0
            f3 = np.zeros(3)
            f3[axis_idx] = cfg.k_h * push
            f3 = f3 + cfg.press * down
            norm = float(np.linalg.norm(f3))
            if 0 < norm < cfg.press:  # the human keeps a grip of at least `press` N
                f3 *= cfg.press / norm
            force[i] = on * f3
        xm = pos[i] + pos_noise[i]
        vm = vel[i] + vel_noise[i]
        fn = force[i] + f_noise[i]
        if cfg.adapt:
            adapter.push(float(t[i]), xm, vm, float(np.linalg.norm(fn)))
        x = x + v * dt
        if progress is not None and i % 5000 == 0:
            progress(i / n)
    position = np.tile(np.asarray(cfg.plane, dtype=np.float64), (n, 1))
    velocity = np.zeros((n, 3))
    position[:, axis_idx] = pos + pos_noise
    velocity[:, axis_idx] = vel + vel_noise
    wrench = np.zeros((n, 6))
    wrench[:, :3] = force + f_noise
    gate = np.linalg.norm(wrench[:, :3], axis=1) > cfg.hyper.force_threshold
    truth = ground_truth(task, cfg, params, (t, gate, mode_log, engaged_log))
    streams = Streams(t=t, position=position, wrench=wrench, velocity=velocity,
                      axes=task.axes, extras={"theta": theta_log, "mode": mode_log},
                      info={"source": "dsreplay.sim.kinematic"})
    return KinematicLog(streams, theta_log, mode_log, blend, truth)


Trace = tuple[FloatArray, NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64]]


def ground_truth(task: Task, cfg: KinematicConfig, params: Parameters,
                 trace: Trace | None = None) -> dict[str, Any]:
    """The truth as stored in logs: ``{"segments": [{"t_start", "t_end", "theta_star"}]}``.

    With ``trace`` = (t, gate, mode, engaged interaction) per sample, each segment gains
    ``expressed`` (:func:`~dsreplay.sim.truth.expressed_parameters`; the human blends the
    velocity on every DS axis; nothing for a human holding still or with alpha = 0) and
    ``gate_time`` (seconds with the gate on per DS while engaged in it).
    """
    segments = []
    for i, it in enumerate(cfg.interactions):
        seg: dict[str, Any] = {"t_start": it.t_start, "t_end": it.t_end,
                               "theta_star": list(it.theta_star), "alpha": it.alpha,
                               "hold_still": it.hold_still, "mode": it.mode}
        if trace is not None:
            names, times = expressed_parameters(task, *trace, i)
            seg["expressed"] = [] if it.hold_still or it.alpha == 0 else names
            seg["gate_time"] = times
        segments.append(seg)
    return {
        "param_names": list(params.names),
        "segments": segments,
        "theta0": params.init.tolist(),
        "simulator": "kinematic",
        "rate": cfg.rate,
        "seed": cfg.seed,
    }


def interactions(spans: Sequence[tuple[float, float]], theta_star: Sequence[float],
                 alpha: float = 1.0, hold_still: bool = False,
                 mode: str | None = None) -> tuple[Interaction, ...]:
    """The same intent over several intervals."""
    return tuple(Interaction(a, b, tuple(float(v) for v in theta_star), alpha, hold_still,
                             mode) for a, b in spans)
