"""The simulated human: a reference model in the spirit of Eq. 8, acting through a force.

Eq. 8 writes the robot's velocity during an interaction as a blend
xdot_r = (1 - alpha) xdot_d + alpha f(x_r; Theta*) + eta of the robot's DS and the human's
intended DS f(x; Theta*). A physical human cannot set the velocity; they push. Here the
human pushes on the tool (``xfrc_applied`` on the body below the F/T sensor) with

    F_h = s(t) [ K_h (I - d d^T) (f*(x_r) - xdot_r) + P d + n(t) ]

f* = f(x; Theta*) on the DS axes (zero on the others: the hand resists motion there), P d a
pressing force along the unit vector d (polishing: into the table; pick-and-place: down, onto
the object at the intended target), n(t) a band-limited (Ornstein-Uhlenbeck) force noise and
s(t) a raised-cosine onset/offset. The guidance acts across d only: a human who presses does
not at the same time damp the motion along the press. Against
the controller's damping D (Eq. 2) the quasi-static velocity becomes
xdot_r = (D xdot_d + K_h f*) / (D + K_h): Eq. 8 with alpha = K_h / (K_h + D).

The press keeps ||F_ext|| above the adaptation gate (10 N, Sec. III) for the whole interaction,
including when Theta has nearly reached Theta* and the guidance term K_h (f* - xdot_r) has
faded.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from numbers import Real

import numpy as np
from numpy.typing import NDArray

from dsreplay.ds.base import Task
from dsreplay.errors import ConfigError
from dsreplay.sim.truth import can_engage
from dsreplay.validation import Interval, Table, Vector, check

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Interaction:
    """One interval of human guidance toward ``theta_star`` (the whole Theta, p values).

    With ``mode`` set (e.g. ``"pick"``), the human waits within [t_start, t_end] until the robot
    runs that DS *and* is still far enough from its target to be held there
    (:func:`~dsreplay.sim.truth.can_engage`), then engages until t_end: pressing blocks the
    switch to the next DS (the paper's post-condition). Should the robot switch away anyway,
    the human lets go and waits for the DS's next turn within the interval.
    """

    t_start: float
    t_end: float
    theta_star: tuple[float, ...]
    mode: str | None = None


_NONNEG = [Interval(Real, 0, None)]
_POSITIVE = [Interval(Real, 0, None, closed="neither")]
#: Declared constraints of ``[sim.human]``'s scalars (checked by dsreplay.validation.check).
CONSTRAINTS: Table = {
    "k_h": _NONNEG,  # [N s/m]; Eq. 8's alpha = k_h / (k_h + D)
    "press": _NONNEG,  # [N]
    "press_direction": [Vector(3)],  # non-zero when press > 0 (checked in validate)
    "noise": _NONNEG,  # [N]
    "noise_tau": _POSITIVE,  # [s]
    "ramp": _NONNEG,  # [s]
    "max_force": _NONNEG,  # [N]
    "rate": _POSITIVE,  # [Hz]
}


@dataclass(frozen=True)
class HumanConfig:
    """The human's behaviour.

    Attributes:
        interactions: the intervals and intents.
        k_h: gain toward the intended velocity [N s/m] (Eq. 8's alpha = k_h / (k_h + D)).
        press: pressing force during interactions [N].
        press_direction: its direction in base_link (normalised); default straight down.
        noise: std of the force noise [N]; noise_tau: its correlation time [s].
        ramp: duration of the smooth onset and offset [s].
        max_force: norm limit of the human's force [N].
        rate: how often the human re-evaluates the intended velocity f*(x) [Hz] (the damping
            term K_h xdot_r runs at the control rate).
    """

    interactions: tuple[Interaction, ...] = ()
    k_h: float = 400.0
    press: float = 20.0
    press_direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    noise: float = 1.0
    noise_tau: float = 0.15
    ramp: float = 0.5
    max_force: float = 80.0
    rate: float = 100.0

    def validate(self, task: Task, duration: float) -> None:
        check("sim.human", CONSTRAINTS, self)
        if float(np.linalg.norm(self.press_direction)) == 0 and self.press > 0:
            raise ConfigError("sim.human.press_direction", "must be a non-zero vector")
        names = task.mode_names
        for i, it in enumerate(self.interactions):
            where = f"sim.human.interactions[{i}]"
            if not 0 <= it.t_start < it.t_end:
                raise ConfigError(where, f"bad interval {it.t_start}-{it.t_end} s")
            if len(it.theta_star) != task.p:
                raise ConfigError(f"{where}.theta_star", f"needs {task.p} values "
                                  f"({', '.join(task.param_names)}), got {len(it.theta_star)}")
            if not all(math.isfinite(v) for v in it.theta_star):
                raise ConfigError(f"{where}.theta_star", "must be finite numbers")
            if it.mode is not None and it.mode not in names:
                raise ConfigError(f"{where}.mode", f"unknown mode {it.mode!r}; the task has "
                                  f"{', '.join(names)}")
            if it.t_start >= duration:
                raise ConfigError(where, f"starts after the end of the run ({duration} s)")


def interactions(spans: Sequence[tuple[float, float]], theta_star: Sequence[float],
                 mode: str | None = None) -> tuple[Interaction, ...]:
    """The same intent over several intervals."""
    return tuple(Interaction(float(a), float(b), tuple(float(v) for v in theta_star), mode)
                 for a, b in spans)


class Human:
    """Stateful human: call :meth:`force` once per control tick, in time order."""

    def __init__(self, cfg: HumanConfig, task: Task, axis_index: Sequence[int], dt: float,
                 rng: np.random.Generator,
                 velocity: Callable[[FloatArray, FloatArray, int], FloatArray] | None = None
                 ) -> None:
        self.cfg = cfg
        self.task = task
        self._velocity = velocity or (lambda x, th, mode: np.asarray(
            task.velocity(x, th, mode), dtype=np.float64))
        self.axis_index = list(axis_index)
        self.dt = dt
        self.rng = rng
        direction = np.asarray(cfg.press_direction, dtype=np.float64)
        norm = float(np.linalg.norm(direction))
        unit = direction / norm if norm > 0 else np.zeros(3)
        self.press = cfg.press * unit
        # guidance across the press direction only (the full space when there is no press)
        self._across = np.eye(3) - np.outer(unit, unit) if cfg.press > 0 else np.eye(3)
        self._phi = math.exp(-dt / cfg.noise_tau)
        self._sig = cfg.noise * math.sqrt(1.0 - self._phi ** 2)
        self._noise = rng.normal(0.0, cfg.noise, 3) if cfg.noise > 0 else np.zeros(3)
        self._innov = np.empty((0, 3))
        self._k = 0
        self._every = max(1, round(1.0 / (cfg.rate * dt)))
        self._tick = 0
        self._fstar = np.zeros(3)
        self.engaged: Interaction | None = None
        self.engaged_index = -1
        self.engaged_at = 0.0
        #: (interaction index, engaged at, released at) for the ground truth.
        self.history: list[tuple[int, float, float]] = []
        self._thetas = [np.asarray(it.theta_star, dtype=np.float64)
                        for it in cfg.interactions]

    def _active(self, t: float, mode: int, x: FloatArray, theta: FloatArray | None) -> int:
        mode_name = self.task.modes[mode].name
        for i, it in enumerate(self.cfg.interactions):
            if not it.t_start <= t <= it.t_end:
                continue
            if it.mode is None:
                return i
            if it.mode != mode_name:
                continue
            if i == self.engaged_index or can_engage(self.task, mode, x, theta, self.cfg.ramp):
                return i
        return -1

    def envelope(self, t: float) -> float:
        """s(t): raised-cosine onset after engagement and offset before t_end."""
        it = self.engaged
        if it is None:
            return 0.0
        ramp = max(self.cfg.ramp, 1e-9)
        r = min(1.0, (t - self.engaged_at) / ramp, (it.t_end - t) / ramp)
        return float(0.5 - 0.5 * math.cos(math.pi * max(0.0, r)))

    def force(self, t: float, x: FloatArray, v: FloatArray, mode: int,
              theta: FloatArray | None = None) -> tuple[FloatArray, float]:
        """The human's force on the tool (base_link, 3-D) at time ``t`` and s(t).

        ``x`` and ``v`` are the TCP's true position and velocity (base_link, 3-D); ``mode`` the
        robot's active DS (the human means that DS, with their parameters Theta*); ``theta``
        the robot's Theta(t), which tells the human where the robot heads (engagement rule).
        """
        i = self._active(t, mode, x[self.axis_index], theta)
        if (i < 0 and self.engaged is not None and self.engaged.mode is None
                and t <= self.engaged.t_end):
            i = self.engaged_index  # a DS-agnostic human keeps holding on through a switch
        if i != self.engaged_index:
            if self.engaged is not None:
                self._close(t)
            self.engaged_index = i
            self.engaged = self.cfg.interactions[i] if i >= 0 else None
            self.engaged_at = t
            if i >= 0:
                self.history.append((i, t, self.cfg.interactions[i].t_end))
                self._tick = 0
        it = self.engaged
        if self.cfg.noise > 0:
            if self._k >= self._innov.shape[0]:
                self._innov = self.rng.standard_normal((4096, 3)) * self._sig
                self._k = 0
            self._noise = self._phi * self._noise + self._innov[self._k]
            self._k += 1
        if it is None:
            return np.zeros(3), 0.0
        s = self.envelope(t)
        if self._tick % self._every == 0:
            theta = self._thetas[self.engaged_index]
            f = self._velocity(x[self.axis_index], theta, mode)
            self._fstar = np.zeros(3)
            self._fstar[self.axis_index] = f
        self._tick += 1
        f_h = self.cfg.k_h * (self._across @ (self._fstar - v)) + self.press + self._noise
        norm = float(np.linalg.norm(f_h))
        if norm > self.cfg.max_force:
            f_h *= self.cfg.max_force / norm
        return s * f_h, s

    def _close(self, t: float) -> None:
        if self.history:
            i, t0, _ = self.history[-1]
            self.history[-1] = (i, t0, min(t, self.cfg.interactions[i].t_end))
