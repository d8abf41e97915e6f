"""Scalar fast paths of the built-in DS for the 500 Hz loop.

``task.velocity`` is vectorised numpy: ideal for the law's (K, 2q+1, m) evaluations, but about
80 us for a single point, which is most of a control tick. For the built-in systems (Eq. 3 on
the polar limit cycle; the linear attractor) :func:`point_velocity` returns an equivalent
plain-float function. It is checked against ``task.velocity`` on random points when built and
abandoned (falling back to ``task.velocity``) on any mismatch, so a changed DS cannot
silently diverge from the library's.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from dsreplay.ds.base import Task
from dsreplay.ds.pickplace import AttractorDS
from dsreplay.ds.polishing import PolishingDS

FloatArray = NDArray[np.float64]
PointField = Callable[[FloatArray, FloatArray, int], FloatArray]


def _polishing(ds: PolishingDS) -> Callable[[FloatArray, FloatArray], FloatArray]:
    omega, rate, r0, vmax = ds.omega, ds.convergence_rate, ds.radius, ds.velocity_limit

    def f(x: FloatArray, th: FloatArray) -> FloatArray:
        cx, cy, a, b, phi = float(th[0]), float(th[1]), float(th[2]), float(th[3]), float(th[4])
        dx, dy = float(x[0]) - cx, float(x[1]) - cy
        c, s = math.cos(phi), math.sin(phi)
        z1 = (c * dx + s * dy) / a
        z2 = (c * dy - s * dx) / b
        r = math.hypot(z1, z2)
        r = max(r, 1e-12)
        k = -rate * (1.0 - r0 / r)
        w1, w2 = k * z1 - omega * z2, k * z2 + omega * z1
        v1, v2 = a * w1, b * w2
        out = np.array([c * v1 - s * v2, s * v1 + c * v2])
        n = math.hypot(out[0], out[1])
        if n > vmax:
            out *= vmax / n
        return out

    return f


def _attractor(ds: AttractorDS) -> Callable[[FloatArray, FloatArray], FloatArray]:
    kp, vmax = ds.kp, ds.velocity_limit

    def f(x: FloatArray, th: FloatArray) -> FloatArray:
        out = -kp * (np.asarray(x, dtype=np.float64) - th)
        n = math.sqrt(float(out @ out))
        if n > vmax:
            out *= vmax / n
        return np.asarray(out, dtype=np.float64)

    return f


def point_velocity(task: Task, rng: np.random.Generator | None = None) -> PointField:
    """``f(x, theta, mode)`` for one point, equal to ``task.velocity`` (checked)."""

    def library(x: FloatArray, theta: FloatArray, mode: int) -> FloatArray:
        return np.asarray(task.velocity(x, theta, mode), dtype=np.float64)

    fast: list[Callable[[FloatArray, FloatArray], FloatArray]] = []
    for m in task.modes:
        if type(m.ds) is PolishingDS:
            fast.append(_polishing(m.ds))
        elif type(m.ds) is AttractorDS:
            fast.append(_attractor(m.ds))
        else:
            return library
    index = [np.asarray(m.index) for m in task.modes]

    def quick(x: FloatArray, theta: FloatArray, mode: int) -> FloatArray:
        return fast[mode](x, theta[index[mode]])

    g = rng or np.random.default_rng(0)
    p = task.parameters
    lo = np.where(np.isfinite(p.lower), p.lower, p.init - 1.0)
    hi = np.where(np.isfinite(p.upper), p.upper, p.init + 1.0)
    for _ in range(20):
        theta = g.uniform(lo, hi)
        for mode in range(len(task.modes)):
            x = g.normal(0.0, 0.5, task.dim)
            ref = library(x, theta, mode)
            if not np.allclose(quick(x, theta, mode), ref, rtol=1e-9, atol=1e-12):
                return library
    return quick
