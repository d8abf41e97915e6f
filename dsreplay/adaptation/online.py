"""The law running online, sample by sample, as on the robot (used by the simulators).

:class:`OnlineAdapter` keeps the recent history of (t, x_r, xdot_r) and, every ``dt``, applies
one update (Eqs. 4-7) with the same window interpolation as the offline replay, so that a
replay of a log written from the same samples reproduces the online Theta(t).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.adaptation.law import StepResult, coordinate_scale, law_step, sample_offsets
from dsreplay.ds.base import Task
from dsreplay.ds.params import Parameters
from dsreplay.errors import DataError

FloatArray = NDArray[np.float64]


class OnlineAdapter:
    """Adapt Theta online: call :meth:`push` at every control tick.

    Updates fall at t_0 + u * dt (t_0 = the first pushed time), like the offline replay.
    """

    def __init__(self, task: Task, hyper: Hyperparameters,
                 params: Parameters | None = None, initial_step: int = 0) -> None:
        self.task = task
        self.hyper = hyper
        self.params = params or task.parameters
        self.theta: FloatArray = self.params.init.copy()
        self.step = initial_step
        self.scale = coordinate_scale(self.params, hyper)
        self._offsets = sample_offsets(hyper)
        self._keep = hyper.window + 4 * hyper.dt + 1.0
        cap = 1024
        self._t = np.empty(cap)
        self._x = np.empty((cap, task.dim))
        self._v = np.empty((cap, task.dim))
        self._lo = 0
        self._hi = 0
        self._t0: float | None = None
        self._n_updates = 0
        self.last: StepResult | None = None

    @property
    def mode(self) -> int:
        """Index of the active DS in ``task.modes``."""
        return self.task.cycle[self.step]

    def desired_velocity(self, x: ArrayLike) -> FloatArray:
        """xdot_d = f(x; Theta) of the active DS."""
        return np.asarray(self.task.velocity(np.asarray(x, dtype=np.float64), self.theta,
                                             self.mode), dtype=np.float64)

    def _append(self, t: float, x: FloatArray, v: FloatArray) -> None:
        if self._hi == self._t.shape[0]:
            n = self._hi - self._lo
            if n * 2 > self._t.shape[0]:
                grow = self._t.shape[0] * 2
                self._t = np.concatenate([self._t[self._lo:self._hi], np.empty(grow - n)])
                self._x = np.concatenate([self._x[self._lo:self._hi],
                                          np.empty((grow - n, self.task.dim))])
                self._v = np.concatenate([self._v[self._lo:self._hi],
                                          np.empty((grow - n, self.task.dim))])
            else:
                self._t[:n] = self._t[self._lo:self._hi]
                self._x[:n] = self._x[self._lo:self._hi]
                self._v[:n] = self._v[self._lo:self._hi]
            self._lo, self._hi = 0, n
        self._t[self._hi] = t
        self._x[self._hi] = x
        self._v[self._hi] = v
        self._hi += 1
        while self._hi - self._lo > 2 and self._t[self._lo + 1] < t - self._keep:
            self._lo += 1

    def push(self, t: float, x: ArrayLike, xdot: ArrayLike, force_norm: float) -> bool:
        """Feed one sample; returns True when an update (Eq. 7 step or not) happened."""
        xa = np.asarray(x, dtype=np.float64).reshape(self.task.dim)
        va = np.asarray(xdot, dtype=np.float64).reshape(self.task.dim)
        if self._t0 is None:
            self._t0 = float(t)
        elif t <= self._t[self._hi - 1]:
            raise DataError(f"online samples must have increasing times (got {t} after "
                            f"{self._t[self._hi - 1]})")
        self._append(float(t), xa, va)
        t_next = self._t0 + (self._n_updates + 1) * self.hyper.dt
        if t < t_next - 1e-9:
            return False
        self._n_updates += 1
        tq = np.maximum(t_next + self._offsets, self._t[self._lo])
        ts = self._t[self._lo:self._hi]
        xk = np.stack([np.interp(tq, ts, self._x[self._lo:self._hi, j])
                       for j in range(self.task.dim)], axis=-1)
        vk = np.stack([np.interp(tq, ts, self._v[self._lo:self._hi, j])
                       for j in range(self.task.dim)], axis=-1)
        gate = force_norm > self.hyper.force_threshold
        mode = self.mode
        r = law_step(self.task, self.theta, mode, xk, vk, gate, self.params, self.hyper,
                     self.scale)
        self.theta = r.theta
        self.last = r
        self.step = self.task.next_step(self.step, xk[0], self.theta, force_norm,
                                        self.hyper.force_threshold)
        return True
