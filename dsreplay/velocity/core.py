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
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.errors import DataError
from dsreplay.velocity._model import prior, scaling, spectral_density
from dsreplay.velocity.steady import (
    SteadyState,
    lfiltic,
    siso_numerators,
    steady_filter,
    steady_smoother,
    steady_state,
    transfer_polynomials,
)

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
    def of(cls, t: FloatArray, dt: FloatArray | None = None, *,
           scratch: bool = False) -> Sampling:
        """From the clock t (N,); ``dt = diff(t)`` if already computed (``scratch``: the
        caller's ``dt`` may be reordered, which spares the median a copy).

        The jitter ``max |dt/dt_mean - 1|`` is taken at the extremes of dt: x -> |x/m - 1|
        falls then rises with x (m > 0) and rounding keeps x/m - 1 monotone, so its maximum
        over dt is at min(dt) or max(dt) (tests/test_velocity.py holds it to the full pass)."""
        own = dt is None
        dt = np.diff(t) if dt is None else dt
        dt_mean = float((t[-1] - t[0]) / (len(t) - 1))
        ends = np.array([dt.min(), dt.max()])
        jitter = float(np.max(np.abs(ends / dt_mean - 1.0)))
        return cls(dt_nom=median(dt, overwrite_input=own or scratch), dt_mean=dt_mean,
                   jitter=jitter)


#: From this many values :func:`median` looks in a bracket (below: ``np.median``).
MEDIAN_BRACKET_FROM = 8192


def median(x: FloatArray, *, overwrite_input: bool = False) -> float:
    """``float(np.median(x))`` of a 1-D float64 array: the same number, found by counting.

    The middle order statistics lie between two neighbouring values of the middle of an
    evenly strided sample: found by bisection over those values, one counting pass a step,
    then only the values strictly between the two are partitioned (a clock's intervals: a
    handful, often none). Where they are not in the sample's middle, or ``x`` holds a NaN,
    ``np.median`` itself; like it, the mean of the two middle values for an even length. The
    hour's 1.8M intervals: 18 -> 3 ms (a jittered clock's: 20 -> 7 ms). tests/test_velocity.py
    holds it equal to ``np.median``."""
    n = x.shape[0]
    if x.ndim != 1 or n < MEDIAN_BRACKET_FROM or np.isnan(x.min()):
        return float(np.median(x, overwrite_input=overwrite_input))
    k_lo, k_hi = (n - 1) // 2, n // 2  # the middle order statistics (equal for odd n)
    sample = np.sort(x[:: n // 1024])
    mid = sample.shape[0] // 2
    cand = np.unique(sample[max(mid - 48, 0): mid + 49])  # sorted, distinct
    at_most: dict[int, int] = {}  # candidate index -> count of x <= it
    lo, hi = 0, cand.shape[0]  # the first candidate c with count(x <= c) > k_hi: in [lo, hi]
    while lo < hi:
        j = (lo + hi) // 2
        at_most[j] = int(np.count_nonzero(x <= cand[j]))
        if at_most[j] > k_hi:
            hi = j
        else:
            lo = j + 1
    if lo == 0 or lo == cand.shape[0]:  # not between two of the sample's middle values
        return float(np.median(x, overwrite_input=overwrite_input))
    prev, c = cand[lo - 1], cand[lo]
    upto_prev = at_most[lo - 1]  # <= k_hi: the upper middle value is in (prev, c]
    below_c = int(np.count_nonzero(x < c))
    between = (np.sort(x[(x > prev) & (x < c)]) if below_c > upto_prev
               and k_lo < below_c else None)

    def value(k: int) -> Any:  # the k-th smallest value of x (0-based), for k <= k_hi
        if k < upto_prev:  # only k = k_lo = upto_prev - 1: the largest x <= prev, prev itself
            return prev
        if k >= below_c:
            return c
        assert between is not None
        return between[k - upto_prev]

    lo_v, hi_v = value(k_lo), value(k_hi)
    return float(lo_v) if k_lo == k_hi else float(np.mean(np.array([lo_v, hi_v])))


@dataclass(frozen=True)
class AxisRun:
    """States of one axis (physical units, rows (n, N)) and how they were computed.

    ``std_filter``/``std_smoother`` are the model's steady-state posterior / smoothed state
    stds (physical units; at dt_mean for regular sampling, else at dt_nom), a summary of the
    estimate's uncertainty.
    """

    filtered: FloatArray
    smoothed: FloatArray | None
    path: str
    transient: int
    std_filter: FloatArray
    std_smoother: FloatArray


def steady_at(n: int, q: float, r: float, dt: float) -> tuple[SteadyState, FloatArray]:
    """Steady-state matrices in per-step units for step dt, and the scaling D = diag(dt^i)."""
    return _steady_cached(n, q * dt ** (2 * n - 1), r), scaling(n, dt)


@lru_cache(maxsize=32)
def _steady_cached(n: int, q: float, r: float) -> SteadyState:
    # the axes usually share the noise: solve each DARE once
    return steady_state(n, q, r)


def run_axis(t: FloatArray, z: FloatArray, *, n: int, sigma_m: float, sigma_w: float,
             sampling: Sampling, smooth: bool, fast: bool, regular_tol: float,
             derivative_offset: int, keep_filtered: bool = True) -> AxisRun:
    """Kalman filter (and RTS smoother) of one measured axis z (N,) on clock t (N,).

    ``keep_filtered=False`` with ``smooth``: the filtered states are not kept (the steady-state
    path smooths them in place; ``filtered`` is then the smoothed states too)."""
    finite = np.isfinite(z)
    if not finite.any():
        raise DataError("an axis has no finite sample")
    r = sigma_m**2
    q = spectral_density(sigma_w, sampling.dt_nom)
    x0, P0 = prior(n, float(z[np.argmax(finite)]), derivative_offset)
    regular = sampling.jitter <= regular_tol
    dt_ss = sampling.dt_mean if regular else sampling.dt_nom
    ss, D = steady_at(n, q, r, dt_ss)
    std_f = np.sqrt(np.diag(ss.P_post)) / D
    std_s = np.sqrt(np.diag(ss.P_smooth)) / D

    if not fast:
        from dsreplay.velocity.kalman import filterpy_run  # filterpy: slow to import

        xf, xs = filterpy_run(t, z, n=n, q=q, r=r, x0=x0, P0=P0, smooth=smooth)
        xs_rows = None if xs is None else np.ascontiguousarray(xs.T)
        return AxisRun(np.ascontiguousarray(xf.T), xs_rows, "filterpy", len(z), std_f, std_s)

    from dsreplay.velocity import _loops  # numba, on first use

    N = len(z)
    if regular and bool(finite.all()):
        qs = q * sampling.dt_mean ** (2 * n - 1)
        xt0, Pt0 = D * x0, P0 * np.outer(D, D)
        M = int(_loops.riccati_settle(1.0, n, qs, r, Pt0, ss.P_prior, SETTLE_TOL, N))
        if M < N - 1:
            M = max(M, 1)
            ones = np.ones(M + 1)
            xh, Gh, _, _ = _loops.kf_forward(ones, np.ascontiguousarray(z[: M + 1]), n, qs, r,
                                             xt0, Pt0, smooth)
            # the model is invariant to a constant position offset c: filter z - c
            c = float(np.mean(z[M:]))
            zb = z[M:] - c
            x_prev = xh[M - 1].copy()
            x_prev[0] -= c
            xf_t = np.empty((n, N))
            xf_t[:, :M] = xh[:M].T
            _, y = steady_filter(ss, zb, x_prev, out=xf_t[:, M:])
            xs_t = None
            if smooth:
                head = np.array(xf_t[:, : M + 1].T, order="C")  # a copy, also for n = 1
                head[M, 0] += c
                in_place = not keep_filtered  # the filtered states are overwritten
                xs_t = xf_t if in_place else np.empty((n, N))
                steady_smoother(ss, xf_t[:, M:], y, out=xs_t[:, M:])
                xs_t[0, M:] += c
                end = xs_t[:, M].copy()
                xs_t[:, : M + 1] = _loops.rts_backward(ones, head, Gh, n, end, M).T
                xs_t /= D[:, None]
                if in_place:
                    return AxisRun(xs_t, xs_t, "steady-state", M, std_f, std_s)
            xf_t[0, M:] += c
            xf_t /= D[:, None]
            return AxisRun(xf_t, xs_t, "steady-state", M, std_f, std_s)

    # time-varying exact loop, in units of dt_nom
    dtt = np.empty(N)
    dtt[0] = 0.0
    dtt[1:] = np.diff(t) / sampling.dt_nom
    qs = q * sampling.dt_nom ** (2 * n - 1)
    D_nom = scaling(n, sampling.dt_nom)
    xt0, Pt0 = D_nom * x0, P0 * np.outer(D_nom, D_nom)
    xf_n, G, _, _ = _loops.kf_forward(dtt, np.ascontiguousarray(z), n, qs, r, xt0, Pt0, smooth)
    xs_n = _loops.rts_backward(dtt, xf_n, G, n, xf_n[N - 1], N - 1) if smooth else None
    return AxisRun(xf_n.T / D_nom[:, None], None if xs_n is None else xs_n.T / D_nom[:, None],
                   "time-varying", N, std_f, std_s)


def smoothed_velocity_into(t: FloatArray, z: FloatArray, out: FloatArray, *, n: int,
                           sigma_m: float, sigma_w: float, sampling: Sampling,
                           regular_tol: float, derivative_offset: int = 0
                           ) -> AxisRun | None:
    """The RTS-smoothed velocity of one axis written into ``out`` (N,), a view): of a
    position (``derivative_offset = 0``, the velocity is state 1) or of a measured velocity
    (1, state 0). Equal to ``run_axis(..., smooth=True, fast=True).smoothed[state]``
    (tests/test_velocity.py holds them bit-equal) but without the (n, N) state arrays: the
    steady-state path's passes fused in :func:`~dsreplay.velocity._loops.steady_velocity`.

    Returns the run's summary (``filtered``/``smoothed`` hold no samples), or None where the
    steady-state path does not apply (irregular clock, missing samples, a short record):
    then nothing is written and :func:`run_axis` is the way."""
    N = len(z)
    state = 1 - derivative_offset
    if (sampling.jitter > regular_tol or N < 2 or not np.isfinite(z[0])
            or derivative_offset not in (0, 1) or state >= n):
        return None
    r = sigma_m**2
    q = spectral_density(sigma_w, sampling.dt_nom)
    x0, P0 = prior(n, float(z[0]), derivative_offset)
    ss, D = steady_at(n, q, r, sampling.dt_mean)
    from dsreplay.velocity import _loops

    qs = q * sampling.dt_mean ** (2 * n - 1)
    xt0, Pt0 = D * x0, P0 * np.outer(D, D)
    M = int(_loops.riccati_settle(1.0, n, qs, r, Pt0, ss.P_prior, SETTLE_TOL, N))
    if M >= N - 1:
        return None
    M = max(M, 1)
    L = N - M
    if 2 * n >= L:
        return None
    c = float(np.mean(z[M:]))  # not finite: a sample of z[M:] is not (or an overflow)
    if not (np.isfinite(c) and np.isfinite(z[: M + 1]).all()):
        return None  # missing samples: the time-varying loop
    std_f = np.sqrt(np.diag(ss.P_post)) / D
    std_s = np.sqrt(np.diag(ss.P_smooth)) / D
    ones = np.ones(M + 1)
    xh, Gh, _, _ = _loops.kf_forward(ones, np.ascontiguousarray(z[: M + 1]), n, qs, r,
                                     xt0, Pt0, True)
    # steady_filter's first n innovations, from x_{-1} = x_prev (its own loop, as there)
    HF = ss.F[0]
    y = np.empty(L)
    x = xh[M - 1].copy()
    x[0] -= c
    for k in range(n):
        y[k] = (z[M + k] - c) - HF @ x
        x = ss.F @ x + ss.K * y[k]
    a, _ = transfer_polynomials(ss.A)
    zi = lfiltic(np.ones(1), a, y[n - 1::-1])
    powers = [np.linalg.matrix_power(ss.F, j) for j in range(n)]
    cj = np.array([float(Fj[0] @ ss.K) for Fj in powers], dtype=np.float64)
    O_inv = np.ascontiguousarray(np.linalg.inv(np.stack([Fj[0] for Fj in powers])))
    Lm = L - n + 1
    v = out[M:]
    ends = np.empty((n, 2))
    _loops.steady_velocity(z, M, c, y, a, zi, float(1.0 - ss.K[0]), cj,
                           O_inv, v, Lm, ends, state)
    x = ends[:, 1].copy()  # steady_filter's last n - 1 samples by the recursion
    for k in range(Lm, L):
        x = ss.F @ x + ss.K * y[k]
        v[k] = x[state]
    at, _ = transfer_polynomials(ss.A.T)
    num = np.ascontiguousarray(siso_numerators(ss.A.T, -ss.F[0] / ss.S, out=ss.P_post))
    first = np.empty(n)
    _loops.steady_velocity_back(y, num, at, v, np.ascontiguousarray(ends[:, 0]), first,
                                float(D[state]), state, c)
    end = first.copy()
    end[0] += c
    head = np.array(xh[: M + 1], order="C")  # the filter's states up to M, as run_axis has
    head[M] = ends[:, 0]
    head[M, 0] += c
    xs_head = _loops.rts_backward(ones, head, Gh, n, end, M)
    out[: M + 1] = xs_head[:, state] / D[state]
    return AxisRun(np.empty((n, 0)), np.empty((n, 0)), "steady-state", M, std_f, std_s)


def loglik_axis(t: FloatArray, z: FloatArray, *, n: int, sigma_m: float, sigma_w: float,
                dt_nom: float, derivative_offset: int) -> float:
    """Exact Gaussian log-likelihood of z under the model (time-varying loop, any sampling)."""
    from dsreplay.velocity import _loops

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
