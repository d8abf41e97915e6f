"""Scalar fast paths of the built-in DS for the 500 Hz loop.

``task.velocity`` is vectorised numpy: ideal for the law's (K, 2q+1, m) evaluations, but about
80 us for a single point, which is most of a control tick. For the built-in systems (Eq. 3 on
the polar limit cycle; the linear attractor) :func:`point_velocity` returns a plain-float
function made of the same formulas (:mod:`dsreplay.ds._kernels`, compiled). It is checked
against ``task.velocity`` on random points when built and abandoned (falling back to
``task.velocity``) on any mismatch, so a changed DS cannot silently diverge from the library's.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from dsreplay.ds import _kernels
from dsreplay.ds.base import Task
from dsreplay.ds.pickplace import AttractorDS
from dsreplay.ds.polishing import PolishingDS

FloatArray = NDArray[np.float64]
PointField = Callable[[FloatArray, FloatArray, int], FloatArray]


def _polishing(ds: PolishingDS) -> Callable[[FloatArray, FloatArray], FloatArray]:
    consts = (ds.omega, ds.convergence_rate, ds.radius, ds.velocity_limit)

    def f(x: FloatArray, th: FloatArray) -> FloatArray:
        return np.array(_kernels.polishing_jit(float(x[0]), float(x[1]), float(th[0]),
                                               float(th[1]), float(th[2]), float(th[3]),
                                               float(th[4]), *consts))

    return f


def _attractor(ds: AttractorDS) -> Callable[[FloatArray, FloatArray], FloatArray]:
    kp, vmax = ds.kp, ds.velocity_limit

    def f(x: FloatArray, th: FloatArray) -> FloatArray:
        return np.asarray(_kernels.attractor_point_jit(np.asarray(x, dtype=np.float64),
                                                       np.asarray(th, dtype=np.float64), kp,
                                                       vmax))

    return f


def point_velocity(task: Task, rng: np.random.Generator | None = None) -> PointField:
    """``f(x, theta, mode)`` for one point, equal to ``task.velocity`` (checked)."""

    def library(x: FloatArray, theta: FloatArray, mode: int) -> FloatArray:
        return np.asarray(task.velocity(x, theta, mode), dtype=np.float64)

    fast: list[Callable[[FloatArray, FloatArray], FloatArray]] = []
    for m in task.modes:
        kernel = m.ds.compiled_kernel()
        if kernel == _kernels.POLISHING and isinstance(m.ds, PolishingDS):
            fast.append(_polishing(m.ds))
        elif kernel == _kernels.ATTRACTOR and isinstance(m.ds, AttractorDS):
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
