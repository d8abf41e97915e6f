"""Each built-in DS formula, written once.

The functions below use only arithmetic and numpy ufuncs, so the same source runs three ways:
on broadcast numpy arrays (complex-safe, for the vectorised :class:`~dsreplay.ds.base.Task`
path and complex-step checks), and compiled by numba on plain floats, both inside the fused
replay kernel (:mod:`dsreplay.adaptation._fast`) and, as ``polishing_jit``, one point at a
time in the 500 Hz simulator loop (:mod:`dsreplay.sim.physics.fastds`). Jitted code calls the
plain names (``register_jitable``); ``polishing_jit`` is the same function compiled, not a
copy.

numba is imported only when compiled code needs it (:func:`register_jitables`, called by the
modules that jit, and the first use of ``polishing_jit`` / ``attractor_point_jit``): the numpy
path (``Task``, the configuration) costs no numba start-up.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

F = TypeVar("F", bound=Callable[..., Any])

#: Kernel kinds of the compiled replay (``Task.kernel``).
POLISHING = 0
ATTRACTOR = 1

#: LLVM fast-math flags without nnan/ninf, so NaN and inf still behave as in numpy.
FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}

#: Radius floor of the limit cycle (r = 0 is the unstable centre).
R_FLOOR = 1e-12


_JITABLE: list[Callable[..., Any]] = []
_LOCK = threading.Lock()
_REGISTERED: list[bool] = []


def _jitable(fn: F) -> F:
    """``fn`` stays a Python function; numba compiles it where jitted code calls it (once
    :func:`register_jitables` has run)."""
    _JITABLE.append(fn)
    return fn


def register_jitables() -> None:
    """Register the formulas with numba (``register_jitable``), once: call it before
    defining jitted code that calls them."""
    with _LOCK:
        if not _REGISTERED:
            from numba.extending import register_jitable

            for fn in _JITABLE:
                register_jitable(fn)
            _REGISTERED.append(True)


@_jitable
def eq3(dx: Any, dy: Any, co: Any, si: Any, ia: Any, ib: Any, a: Any, b: Any, omega: float,
        rate: float, radius: float) -> tuple[Any, Any]:
    """Eq. 3 on the polar limit cycle: R(phi) diag(a, b) fhat(diag(1/a, 1/b) R(phi)^T (x - c)).

    ``dx, dy`` = x - c; ``co, si`` = cos, sin of phi; ``ia, ib`` = 1/a, 1/b (precomputed once
    per parameter set by the compiled replay). fhat: r' = -rate (r - r0), angle' = omega, i.e.
    z' = -rate (1 - r0 / r) z + omega [-z2, z1], r floored at :data:`R_FLOOR`.
    """
    z1 = (co * dx + si * dy) * ia
    z2 = (co * dy - si * dx) * ib
    r = np.maximum(np.sqrt(z1 * z1 + z2 * z2), R_FLOOR)
    k = -rate * (1.0 - radius / r)
    v1 = a * (k * z1 - omega * z2)
    v2 = b * (k * z2 + omega * z1)
    return co * v1 - si * v2, si * v1 + co * v2


@_jitable
def speed_scale(n2: Any, limit: float) -> Any:
    """Factor that clips a velocity of squared norm ``n2`` to the norm ``limit`` (1 below it;
    an infinite limit never clips)."""
    return np.minimum(1.0, limit / np.sqrt(n2 + 1e-300))


@_jitable
def polishing(x0: Any, x1: Any, cx: Any, cy: Any, a: Any, b: Any, phi: Any, omega: float,
              rate: float, radius: float, limit: float) -> tuple[Any, Any]:
    """The polishing DS f(x; cx, cy, a, b, phi): Eq. 3, norm-clipped to ``limit``."""
    co = np.cos(phi)
    si = np.sin(phi)
    v0, v1 = eq3(x0 - cx, x1 - cy, co, si, 1.0 / a, 1.0 / b, a, b, omega, rate, radius)
    sc = speed_scale(v0 * v0 + v1 * v1, limit)
    return v0 * sc, v1 * sc


@_jitable
def attractor(x: Any, xbar: Any, kp: float) -> Any:
    """A linear attractor's velocity (before the norm limit): -K_p (x - xbar)."""
    return -kp * (x - xbar)


@_jitable
def attractor_point(x: Any, xbar: Any, kp: float, limit: float) -> Any:
    """One point's attractor velocity, norm-clipped: x, xbar (m,) arrays."""
    v = attractor(x, xbar, kp)
    return v * speed_scale(np.sum(v * v), limit)


@_jitable
def switches(dist: float, force_norm: float, switch_radius: float,
             force_threshold: float) -> bool:
    """The paper's post-condition for moving to the next DS (Sec. II-B-2): the attractor is
    reached (||x - xbar|| < delta_p) and nobody pushes (||F_ext|| < force threshold)."""
    return bool(dist < switch_radius and force_norm < force_threshold)


#: One point at a time from Python (the simulator's control tick), compiled on first use:
#: no fast-math, so that it equals the numpy path to rounding.
_POINT_JIT = {"polishing_jit": polishing, "attractor_point_jit": attractor_point}


def __getattr__(name: str) -> Any:
    """``polishing_jit`` and ``attractor_point_jit``, compiled (numba imported) on first use."""
    fn = _POINT_JIT.get(name)
    if fn is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    register_jitables()
    from numba import njit

    with _LOCK:
        jitted = globals().get(name)
        if jitted is None:
            jitted = njit(cache=True, error_model="numpy")(fn)
            globals()[name] = jitted
    return jitted
