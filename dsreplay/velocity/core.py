"""One axis through one of the three paths: steady-state, time-varying (compiled), filterpy.

All three compute the same posterior (and RTS-smoothed) means of the model in
:mod:`dsreplay.velocity._model`; they differ in speed and in what sampling they accept:

``"steady-state"``
    Regular sampling (``|dt_k/dt_mean - 1| <= regular_tol``), no missing samples. The exact
    time-varying recursion runs from the prior until the Riccati recursion has converged to
    the DARE solution (``transient`` samples, relative tolerance :data:`SETTLE_TOL` on every
    covariance entry), then the steady-state filter/smoother of :mod:`.steady` takes over.
    So the estimate is the exact Kalman/RTS estimate up to that tolerance, start included.
``"time-varying"``
    Irregular sampling or NaN samples: the compiled exact loop of :mod:`._loops`
    (F, Q rebuilt from every dt; NaN = predict only).
``"filterpy"``
    ``fast=False``: :func:`.kalman.filterpy_run`, the reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dsreplay.errors import DataError
from dsreplay.velocity import _loops
from dsreplay.velocity._model import prior, scaling, spectral_density
from dsreplay.velocity.kalman import filterpy_run
from dsreplay.velocity.steady import SteadyState, steady_filter, steady_smoother, steady_state

FloatArray = NDArray[np.float64]

#: Relative agreement of the time-varying prior covariance with the DARE solution at which the
#: steady-state path switches from the exact loop to the steady-state recursions.
SETTLE_TOL = 1e-11


@dataclass(frozen=True)
class Sampling:
    """What the clock looks like: nominal dt (median), mean dt, worst relative jitter."""

    dt_nom: float
    dt_mean: float
    jitter: float

    @classmethod
    def of(cls, t: FloatArray) -> Sampling:
        dt = np.diff(t)
        dt_mean = float((t[-1] - t[0]) / (len(t) - 1))
        return cls(dt_nom=float(np.median(dt)), dt_mean=dt_mean,
                   jitter=float(np.max(np.abs(dt / dt_mean - 1.0))))


@dataclass(frozen=True)
class AxisRun:
    """States of one axis (physical units, (N, n)) and how they were computed.

    ``std_filter``/``std_smoother`` are the model's steady-state posterior / smoothed state
    stds at dt_nom (physical units), a summary of the estimate's uncertainty.
    """

    filtered: FloatArray
    smoothed: FloatArray | None
    path: str
    transient: int
    std_filter: FloatArray
    std_smoother: FloatArray


def steady_at(n: int, q: float, r: float, dt: float) -> tuple[SteadyState, FloatArray]:
    """Steady-state matrices in per-step units for step dt, and the scaling D = diag(dt^i)."""
    return steady_state(n, q * dt ** (2 * n - 1), r), scaling(n, dt)


def run_axis(t: FloatArray, z: FloatArray, *, n: int, sigma_m: float, sigma_w: float,
             sampling: Sampling, smooth: bool, fast: bool, regular_tol: float,
             derivative_offset: int) -> AxisRun:
    """Kalman filter (and RTS smoother) of one measured axis z (N,) on clock t (N,)."""
    finite = np.isfinite(z)
    if not finite.any():
        raise DataError("an axis has no finite sample")
    r = sigma_m**2
    q = spectral_density(sigma_w, sampling.dt_nom)
    x0, P0 = prior(n, float(z[np.argmax(finite)]), derivative_offset)
    ss_nom, D_nom = steady_at(n, q, r, sampling.dt_nom)
    std_f = np.sqrt(np.diag(ss_nom.P_post)) / D_nom
    std_s = np.sqrt(np.diag(ss_nom.P_smooth)) / D_nom

    if not fast:
        xf, xs = filterpy_run(t, z, n=n, q=q, r=r, x0=x0, P0=P0, smooth=smooth)
        return AxisRun(xf, xs, "filterpy", len(z), std_f, std_s)

    N = len(z)
    if sampling.jitter <= regular_tol and bool(finite.all()):
        ss, D = steady_at(n, q, r, sampling.dt_mean)
        qs = q * sampling.dt_mean ** (2 * n - 1)
        xt0, Pt0 = D * x0, P0 * np.outer(D, D)
        M = int(_loops.riccati_settle(1.0, n, qs, r, Pt0, ss.P_prior, SETTLE_TOL, N))
        if M < N - 1:
            M = max(M, 1)
            ones = np.ones(M + 1)
            xh, Gh, _, _ = _loops.kf_forward(ones, z[: M + 1], n, qs, r, xt0, Pt0, smooth)
            c = float(np.mean(z[M:]))
            e0 = np.zeros(n)
            e0[0] = c
            xf_t = np.empty((N, n))
            xf_t[:M] = xh[:M]
            xf_t[M:] = steady_filter(ss, z[M:] - c, xh[M - 1] - e0) + e0
            xs_t = None
            if smooth:
                xs_t = np.empty((N, n))
                xs_t[M:] = steady_smoother(ss, xf_t[M:] - e0) + e0
                xs_t[: M + 1] = _loops.rts_backward(ones, xf_t[: M + 1], Gh, n, xs_t[M], M)
            return AxisRun(xf_t / D, None if xs_t is None else xs_t / D, "steady-state", M,
                           std_f, std_s)

    # time-varying exact loop, in units of dt_nom
    dtt = np.empty(N)
    dtt[0] = 0.0
    dtt[1:] = np.diff(t) / sampling.dt_nom
    qs = q * sampling.dt_nom ** (2 * n - 1)
    xt0, Pt0 = D_nom * x0, P0 * np.outer(D_nom, D_nom)
    xf_t, G, _, _ = _loops.kf_forward(dtt, np.ascontiguousarray(z), n, qs, r, xt0, Pt0, smooth)
    xs_t = _loops.rts_backward(dtt, xf_t, G, n, xf_t[N - 1], N - 1) if smooth else None
    return AxisRun(xf_t / D_nom, None if xs_t is None else xs_t / D_nom, "time-varying", N,
                   std_f, std_s)


def loglik_axis(t: FloatArray, z: FloatArray, *, n: int, sigma_m: float, sigma_w: float,
                dt_nom: float, derivative_offset: int) -> float:
    """Exact Gaussian log-likelihood of z under the model (time-varying loop, any sampling)."""
    finite = np.isfinite(z)
    r = sigma_m**2
    q = spectral_density(sigma_w, dt_nom)
    x0, P0 = prior(n, float(z[np.argmax(finite)]), derivative_offset)
    D = scaling(n, dt_nom)
    dtt = np.empty(len(z))
    dtt[0] = 0.0
    dtt[1:] = np.diff(t) / dt_nom
    _, _, ll, _ = _loops.kf_forward(dtt, np.ascontiguousarray(z), n, q * dt_nom ** (2 * n - 1),
                                    r, D * x0, P0 * np.outer(D, D), False)
    return float(ll)
