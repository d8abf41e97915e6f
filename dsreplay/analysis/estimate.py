"""Offline batch estimate of the intended Theta* over a segment (Eq. 8), with calibrated intervals.

Human models. ``"eq8"`` is Eq. 8 as printed: xdot_r = (1 - alpha) f(x; Theta_r(t))
+ alpha f(x; Theta*) + eta, with Theta_r(t) the robot's own parameters during the segment
(logged, or the replay's). ``"eq8-lag"`` is the impedance-controlled robot's version: a human
pushing with K_h (f* - xdot) against the damping D of Eq. 2, the robot's operational-space
mass M and the tool's sliding friction gives M xddot + (D + K_h) xdot + mu N v/|v|
= D f(x; Theta_r) + K_h f*, i.e.

    xdot_r + T xddot_r + c v/|v| - b = (1 - alpha) f(x; Theta_r) + alpha f(x; Theta*) + eta,

with alpha = K_h / (D + K_h), T = tau I + (a symmetric traceless anisotropy: M is not
isotropic) = M / (D + K_h), c = mu N / (D + K_h) [m/s] and b a constant drift [m/s] (a press
or a posture torque leaking into the plane). It is fitted as an equation error: xddot_r and
the friction direction v/|v| come from Savitzky-Golay filters of the velocity over
``accel_window`` seconds (symmetric: no lag of their own; wide: the acceleration is the
motion's, not the response to the human's force noise, which the residual also contains and
which would bias tau towards 0). Theta* (the adapted parameters of the modes active in the
segment), alpha and the lag terms are found by bounded nonlinear least squares (a small
Levenberg-Marquardt solver, :func:`dsreplay.analysis._lsq.bounded_lm`, with scipy's
trust-region reflective as its reference and fallback; exact Jacobian columns for the linear
terms) on every k-th sample, at most ``max_samples``. The first and last ``edge`` seconds
(the human's onset and release, where the blend is ramping and which look like a lag) are
left out, and so are samples whose Eq. 8 residual is an outlier (``outlier_sigma`` robust
standard deviations).

Model choice (``model="auto"``): the lag model is used when its lag and friction terms
(tau, the anisotropy, c) are jointly significant: a Wald test with the HAC covariance below
against the chi^2 95 % quantile; otherwise Eq. 8. The Hausman-type statistic
(Theta*_lag - Theta*_eq8)^T V_lag^-1 (...) is reported beside it (``hausman``): large when
Eq. 8's Theta* is biased by the lag. The drift is not part of the test (on an attractor it is
indistinguishable from a shift of the target). A cheap test comes first: one Gauss-Newton step
of the lag model from the Eq. 8 fit (its lag terms are linear) gives a one-step Wald
statistic; where that is below ``LAG_PRETEST`` (a tenth) of the quantile, the lag model is not
fitted (``lag_wald`` is then the one-step statistic and ``hausman`` null).

The force model (``"force"``, needs ``wrench``: the F/T force on the DS axes). On a
torque-controlled arm the velocity is the response of the arm to every force on it, and some
of those are in neither Eq. 2 nor the lag model: the arm's configuration-dependent
operational-space dynamics (on the physics engine the task-space Coriolis/centripetal force
Lambda Jdot qdot averages 0.85 N, which is the lag model's drift, and the inertia Lambda_xx
varies by 17 kg along one orbit). Their constant and second-harmonic parts mimic a shift of
the centre (a limit cycle's centre is identified by exactly those), so there the lag model's
centre is off by 0.2-1.5 mm with every noise source switched off, and the robot's own orbit
under the human is offset from the intent by 0.3-0.85 mm alike (the law's Theta by 0.4-2 mm).
The human's force does not pass through the arm:

    F = K_h (f(x; Theta*) - xdot) + F_0 + m xddot + mu v/|v| + eta

(F_0 the sensor's bias and any press leaking into the plane, m the tool below the sensor, mu
its sliding friction). xdot is the quartic Savitzky-Golay smoothing of the velocity (raw
noise in a regressor biases K_h towards 0). With a wrench, ``model="auto"`` uses the force
model when the lag test finds the robot's dynamics in the velocity (a kinematic log, whose
velocity is Eq. 8 itself, keeps Eq. 8); ``force_hausman`` compares the two Theta*.

Intervals (``ci_method="hac"``). The residuals are serially correlated (velocities smoothed at
hundreds of Hz, a human whose force noise has a correlation time; taking every k-th sample does
not make them independent), so the covariance is the sandwich A^-1 Omega A^-1 with A = J^T J
and Omega the long-run covariance of the per-sample scores s_t = J_t^T r_t. Omega is the
Newey-West (Bartlett kernel) estimate after VAR(1) prewhitening of the scores (Andrews and
Monahan 1992, Econometrica 60:953), with the bandwidth of Andrews' (1991, Econometrica 59:817)
AR(1) plug-in rule, 1.1447 (a(1) n)^(1/3), on the whitened scores. A HAC sandwich was chosen
over a moving-block bootstrap because it costs one Jacobian instead of hundreds of refits, and
prewhitening because the scores are nearly unit-root at these sampling rates, where the plain
Bartlett kernel is known to under-cover. Half-widths use Student's t with n_eff - 1 degrees of
freedom, n_eff = n var_iid / var_hac per parameter (with a handful of effective samples the
variance estimate is itself uncertain). ``ci_method="iid"`` gives the classical
s^2 (J^T J)^-1 for comparison (``theta_star_ci_iid`` always holds it). Where alpha is not
identifiable (its interval spans more than ``alpha_max_ci``) it is fixed at ``alpha_fallback``
(1: the human's motion fully expresses the intent). Eq. 8 sees alpha only through
f(x; Theta*) - f(x; Theta_r(t)): once the robot's Theta is near the intent that column
vanishes (52 of the 60 segments of bench_fit's hour). So where the robot's Theta barely
moved in the segment (``ALPHA_MOVED``), the fit with alpha fixed comes first, and alpha is
fitted jointly only where one Gauss-Newton step of the joint model from there gives it a
half-width within ``ALPHA_PRETEST`` times ``alpha_max_ci`` (:func:`_alpha_pretest`); the
joint fit starts where it always did, so a kept alpha gives the same estimate bit for bit.

Residual diagnostics report the structure the intervals had to absorb: the lag-1
autocorrelation, the Ljung-Box Q statistic and its p-value, the effective sample size and the
correlation of the Eq. 8 residual with the acceleration (a lag the model misses shows there).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from dsreplay.analysis._lsq import LSQResult, bounded_lm
from dsreplay.ds._kernels import POLISHING
from dsreplay.ds.base import Task, compiled_ready
from dsreplay.ds.params import Parameters
from dsreplay.errors import ConfigError, DataError

FloatArray = NDArray[np.float64]

Z95 = 1.959963984540054
HumanModel = Literal["eq8", "eq8-lag", "force"]
CIMethod = Literal["hac", "iid"]
#: Largest tau the lag model may take [s].
TAU_MAX = 0.5
#: Largest sliding-friction velocity |c| the lag model may take [m/s].
FRICTION_MAX = 0.05
#: Below this smoothed speed the tool counts as still (no sliding friction) [m/s].
MOVING_SPEED = 0.01
#: Largest constant velocity drift |b| per axis the lag model may take [m/s].
DRIFT_MAX = 0.05
#: Spectral radius cap of the VAR(1) prewhitening filter (Andrews-Monahan's adjustment).
PREWHITEN_MAX = 0.97
#: Bounds of the human's gain K_h in the force model [N s/m].
K_H_RANGE = (1.0, 1e5)
#: The lag model is not fitted where the one-step Wald statistic of its lag terms (from the
#: Eq. 8 fit) is below this fraction of the chi^2 95 % quantile: on 140 fits of the coverage
#: logs the one-step statistic was at least 0.2 times the fitted model's, and at least 0.21
#: times the quantile wherever the fitted model's exceeded it.
LAG_PRETEST = 0.1
#: alpha's joint fit is skipped where the one-step 95 % half-width of alpha
#: (:func:`_alpha_pretest`, from the fit with alpha fixed) exceeds this multiple of
#: ``alpha_max_ci`` (None: alpha always fitted jointly first, the reference path). Wherever
#: the joint fit kept alpha (79 fits: the 70 coverage logs, the sample, the hour's 8), the
#: one-step half-width was at most 0.74 (0.56-3.7 times the fit's own, near 1 mostly): 3
#: (a threshold of 1.5 at the default 0.5) leaves twice that. On the hour it skips 50 of
#: the 52 joint fits alpha would not keep.
ALPHA_PRETEST: dict[str, float | None] = {"factor": 3.0}
#: The pretest's order: the joint fit still comes first where the robot's Theta_r(t) moved
#: by more than this fraction of a parameter's range in the segment (f(x; Theta*) -
#: f(x; Theta_r(t)) then changes with t and cannot vanish: alpha is mostly identifiable, as
#: in every coverage log, the sample and the hour's first segments); only the order (and so
#: the cost) depends on it, not which alpha is kept.
ALPHA_MOVED = 0.01
#: The fits' solver: ``"lm"`` (:func:`dsreplay.analysis._lsq.bounded_lm`, scipy's
#: ``least_squares`` where it does not converge) or ``"scipy"`` (``least_squares``, trust-region
#: reflective, dense steps: the reference).
SOLVER = {"name": "lm"}
#: The batch fit's samples per segment at most (every k-th sample: :func:`fit_stride`).
MAX_SAMPLES = 2000


@dataclass(frozen=True)
class ResidualDiagnostics:
    """Structure in the residuals of the chosen model (at the fitted samples).

    Attributes:
        lag1_autocorrelation: mean over axes of the residuals' lag-1 autocorrelation.
        ljung_box_q, ljung_box_lags, ljung_box_p: Ljung-Box portmanteau test of whiteness.
        effective_samples: n times the smallest ratio, over the fitted parameters, of the
            i.i.d. variance to the HAC variance.
        acceleration_correlation: correlation of the Eq. 8 residual with xddot (pooled axes).
        bandwidth: the Newey-West bandwidth used [samples].
    """

    lag1_autocorrelation: float
    ljung_box_q: float
    ljung_box_lags: int
    ljung_box_p: float
    effective_samples: float
    acceleration_correlation: float
    bandwidth: int

    def as_dict(self) -> dict[str, Any]:
        return {k: _finite(getattr(self, k)) for k in self.__dataclass_fields__}


def _finite(v: Any) -> Any:
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


@dataclass(frozen=True)
class BatchEstimate:
    """Theta* over a segment, in ``param_names`` order.

    ``theta_star`` holds the estimate for the fitted parameters and the segment-end value
    elsewhere; ``theta_star_ci`` the 95% half-widths (NaN where not fitted). ``model`` is the
    human model used (``"eq8"`` or ``"eq8-lag"``, with ``tau`` [s]); ``ci_method`` how the
    intervals were computed.
    """

    theta_star: FloatArray
    theta_star_ci: FloatArray
    fitted: NDArray[np.bool_]
    alpha: float
    alpha_ci: float
    alpha_fitted: bool
    rms_residual: float
    n_samples: int
    success: bool
    message: str
    model: str = "eq8"
    tau: float = 0.0
    tau_ci: float = float("nan")
    friction: float = 0.0
    friction_ci: float = float("nan")
    drift: FloatArray = field(default_factory=lambda: np.zeros(0))
    tau_anisotropy: FloatArray = field(default_factory=lambda: np.zeros(0))
    lag_wald: float = float("nan")
    hausman: float = float("nan")
    ci_method: str = "hac"
    diagnostics: ResidualDiagnostics | None = None
    theta_star_ci_iid: FloatArray = field(default_factory=lambda: np.zeros(0))
    k_h: float = float("nan")
    k_h_ci: float = float("nan")
    force_offset: FloatArray = field(default_factory=lambda: np.zeros(0))
    force_rms_velocity: float = float("nan")
    force_hausman: float = float("nan")

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "alpha": _finite(self.alpha), "alpha_ci": _finite(self.alpha_ci),
            "alpha_fitted": self.alpha_fitted,
            "rms_residual": _finite(self.rms_residual), "n_samples": self.n_samples,
            "success": self.success, "message": self.message,
            "model": self.model, "tau": _finite(self.tau), "tau_ci": _finite(self.tau_ci),
            "friction": _finite(self.friction), "friction_ci": _finite(self.friction_ci),
            "drift": [float(v) for v in self.drift],
            "tau_anisotropy": [float(v) for v in self.tau_anisotropy],
            "lag_wald": _finite(self.lag_wald),
            "hausman": _finite(self.hausman),
            "ci_method": self.ci_method,
            "theta_star_ci_iid": [_finite(float(v)) for v in self.theta_star_ci_iid],
            "k_h": _finite(self.k_h), "k_h_ci": _finite(self.k_h_ci),
            "force_offset": [float(v) for v in self.force_offset],
            "force_rms_velocity": _finite(self.force_rms_velocity),
            "force_hausman": _finite(self.force_hausman),
        }
        out["residuals"] = self.diagnostics.as_dict() if self.diagnostics is not None else None
        return out


_ONE_THREAD = {"on": False}  # inside one_blas_thread already


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS and LAPACK on one thread in the body (threadpoolctl): the analysis' matrices are
    small (thousands of rows, tens of columns), where OpenBLAS' threads cost more than they
    give (an SVD of 3500 x 17 takes 13 ms on two threads of a busy 2-core machine, 1.3 ms on
    one). Nested uses limit once."""
    try:
        from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]
    except ImportError:  # a declared dependency; without it, BLAS as configured
        threadpool_limits = None
    if _ONE_THREAD["on"] or threadpool_limits is None:
        yield
        return
    # the limit reaches the BLAS libraries loaded when it is set: scipy's own OpenBLAS comes
    # with scipy.linalg (which the velocity stage's gains import anyway; the fits' solver is
    # numpy's, scipy.optimize only its fallback)
    import scipy.linalg  # noqa: F401

    _ONE_THREAD["on"] = True
    try:
        with threadpool_limits(1, user_api="blas"):
            yield
    finally:
        _ONE_THREAD["on"] = False


def solve_bounded(resid: Any, jac: Any, z0: FloatArray, lo: FloatArray, hi: FloatArray,
                  nc: int) -> LSQResult:
    """min 1/2 ||resid(z)||^2 over lo <= z <= hi with :data:`SOLVER`'s solver. The first
    ``nc`` parameters are Theta*'s: where the Levenberg-Marquardt solver stops with one of
    them on a bound (a local minimum a Gauss-Newton step can jump to from a poor start, where
    trust-region reflective reflects off the bound; or the intent outside the bounds) or does
    not converge, scipy's solver decides from z0."""
    if SOLVER["name"] == "lm":
        res = bounded_lm(resid, jac, z0, lo, hi)
        width = np.where(np.isfinite(hi[:nc] - lo[:nc]), hi[:nc] - lo[:nc], 1.0)
        near = np.minimum(res.x[:nc] - lo[:nc], hi[:nc] - res.x[:nc]) <= 1e-3 * width
        if res.success and not np.any(near):
            return res
    from scipy.optimize import least_squares  # here: importing scipy.optimize costs 0.3 s

    sp = least_squares(resid, z0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                       tr_solver="exact")
    return LSQResult(np.asarray(sp.x, dtype=np.float64), np.asarray(sp.fun, dtype=np.float64),
                     np.asarray(sp.jac, dtype=np.float64), bool(sp.success), str(sp.message),
                     int(sp.nfev), int(sp.njev or 0))


# --------------------------------------------------------------------------- covariance


def _andrews_bandwidth(e: FloatArray) -> int:
    """Andrews (1991) AR(1) plug-in bandwidth for the Bartlett kernel: 1.1447 (a(1) n)^(1/3)."""
    n = e.shape[0]
    num = den = 0.0
    for c in range(e.shape[1]):
        y = e[:, c]
        d = float(y[:-1] @ y[:-1])
        if d <= 0:
            continue
        rho = float(np.clip((y[1:] @ y[:-1]) / d, -0.97, 0.97))
        s2 = float(np.mean((y[1:] - rho * y[:-1]) ** 2))
        num += 4 * rho**2 * s2**2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += s2**2 / (1 - rho) ** 4
    a1 = num / den if den > 0 else 0.0
    return int(min(n - 1, max(1, np.ceil(1.1447 * (a1 * n) ** (1 / 3)))))


def _bartlett(e: FloatArray, bw: int) -> FloatArray:
    """Newey-West long-run sum: sum_t e_t e_t^T + sum_l (1 - l/(bw+1)) (G_l + G_l^T)."""
    omega = e.T @ e
    for lag in range(1, bw + 1):
        g = e[lag:].T @ e[:-lag]
        omega += (1.0 - lag / (bw + 1.0)) * (g + g.T)
    return np.asarray(omega, dtype=np.float64)


def hac_long_run(scores: FloatArray) -> tuple[FloatArray, int]:
    """Long-run sum of the scores (n, q): VAR(1)-prewhitened Newey-West, recoloured.

    Returns Omega (q, q) with Var(sum_t s_t) ~ Omega, and the bandwidth used.
    """
    s = scores
    q = s.shape[1]
    s0, s1 = s[:-1], s[1:]
    gram = s0.T @ s0
    try:
        phi = (s1.T @ s0) @ np.linalg.pinv(gram)
    except np.linalg.LinAlgError:
        phi = np.zeros((q, q))
    sv = np.linalg.svd(phi, compute_uv=False)
    if sv.size and sv[0] > PREWHITEN_MAX:
        u, d, vt = np.linalg.svd(phi)
        phi = (u * np.minimum(d, PREWHITEN_MAX)) @ vt
    e = s1 - s0 @ phi.T
    bw = _andrews_bandwidth(e)
    omega_e = _bartlett(e, bw)
    back = np.linalg.pinv(np.eye(q) - phi)
    return np.asarray(back @ omega_e @ back.T, dtype=np.float64), bw


def sandwich_cov(jac: FloatArray, resid: FloatArray, m: int,
                 method: CIMethod = "hac") -> tuple[FloatArray, FloatArray, int]:
    """Covariance of a least-squares estimate: (HAC or i.i.d., i.i.d., bandwidth).

    ``jac`` (n*m, q) and ``resid`` (n*m,) are stacked sample by sample, m values each.
    """
    nq = jac.shape[1]
    n = resid.size // m
    bread = np.linalg.pinv(jac.T @ jac, rcond=1e-12)
    dof = max(1, resid.size - nq)
    cov_iid = bread * float(resid @ resid) / dof
    if method == "iid" or n < 8:
        return cov_iid, cov_iid, 0
    scores = np.einsum("tdq,td->tq", jac.reshape(n, m, nq), resid.reshape(n, m))
    omega, bw = hac_long_run(scores)
    cov = bread @ omega @ bread * (resid.size / dof)
    return np.asarray(cov, dtype=np.float64), cov_iid, bw


# --------------------------------------------------------------------------- diagnostics


#: ``{"compiled": False}``: :func:`ljung_box`'s sums by numpy (the reference) instead of
#: :func:`dsreplay.ds._compiled.ljung_box_sum` (the same numbers; tested).
LJUNG_BOX = {"compiled": True}


def ljung_box(r: FloatArray, lags: int) -> tuple[float, float]:
    """Ljung-Box Q over ``lags`` lags (mean over the columns of r) and its chi^2 p-value."""
    n = r.shape[0]
    rc = r - r.mean(axis=0)
    var = np.sum(rc**2, axis=0)
    var = np.where(var > 0, var, 1.0)
    # (one column: numpy sums it pairwise, as a contiguous array; more: row by row)
    if LJUNG_BOX["compiled"] and rc.ndim == 2 and 2 <= rc.shape[1] < 9 and lags < n and (
            compiled_ready()):
        from dsreplay.ds._compiled import ljung_box_sum  # the same sums, compiled

        q = float(ljung_box_sum(np.ascontiguousarray(rc, dtype=np.float64),
                                np.ascontiguousarray(var, dtype=np.float64), int(lags)))
    else:
        q = 0.0
        for k in range(1, lags + 1):
            rho = np.sum(rc[k:] * rc[:-k], axis=0) / var
            q += float(np.mean(rho**2)) / (n - k)
    q *= n * (n + 2)
    from scipy.special import chdtrc  # chi^2 survival function (scipy.stats' chi2.sf)

    return q, float(chdtrc(lags, q))


def _lag1(r: FloatArray) -> float:
    rc = r - r.mean(axis=0)
    den = np.sum(rc**2, axis=0)
    ok = den > 0
    if not ok.any():
        return float("nan")
    return float(np.mean(np.sum(rc[1:] * rc[:-1], axis=0)[ok] / den[ok]))


def _corr(a: FloatArray, b: FloatArray) -> float:
    a = a.ravel() - a.mean()
    b = b.ravel() - b.mean()
    den = float(np.sqrt((a @ a) * (b @ b)))
    return float(a @ b) / den if den > 0 else float("nan")


# --------------------------------------------------------------------------- the fit


def sample_period(t: FloatArray | None, x: FloatArray, xdot: FloatArray) -> float:
    """The sampling period: from t, else the least-squares fit of x[k+1] - x[k] = dt xdot."""
    if t is not None and t.size > 1:
        d = np.diff(t)
        d = d[d > 0]
        if d.size:
            return float(np.median(d))
    dx = np.diff(x, axis=0)
    vm = 0.5 * (xdot[1:] + xdot[:-1])
    den = float(np.sum(vm * vm))
    return float(np.sum(dx * vm) / den) if den > 0 else 1.0


@lru_cache(maxsize=32)
def _savgol_fit(w: int, order: int) -> FloatArray:
    """(order+1, w): the least-squares polynomial of degree ``order`` through a window of ``w``
    samples, in u = k / (w // 2) (in [-1, 1]: a well-conditioned Vandermonde matrix)."""
    vander = (np.arange(w, dtype=np.float64)[:, None] / max(w // 2, 1) - 1.0) ** np.arange(
        order + 1)
    fit = np.linalg.pinv(vander)
    fit.flags.writeable = False
    return np.asarray(fit, dtype=np.float64)


def savgol_weights(w: int, order: int, deriv: int, delta: float,
                   k0: NDArray[np.int64]) -> FloatArray:
    """Savitzky-Golay weights (len(k0), w): row i gives the ``deriv``-th derivative, at
    offset ``k0[i]`` from the centre of a window of ``w`` samples (odd), of the polynomial of
    degree ``order`` fitted by least squares to the window (Savitzky and Golay 1964; the
    centre row is scipy.signal.savgol_coeffs', the others its ``mode="interp"`` edges)."""
    half = max(w // 2, 1)
    powers = np.arange(order + 1)
    # d^deriv/du^deriv u^p at u0: p! / (p - deriv)! u0^(p - deriv)
    falling = np.array([float(np.prod(np.arange(p - deriv + 1, p + 1))) if p >= deriv
                        else 0.0 for p in powers])
    expo = np.maximum(powers - deriv, 0)
    basis = falling * (np.asarray(k0, dtype=np.float64)[:, None] / half) ** expo
    return np.asarray(basis @ _savgol_fit(w, order) / (half * delta) ** deriv,
                      dtype=np.float64)


def acceleration(xdot: FloatArray, dt: float, window: float, deriv: int = 1,
                 order: int = 2, at: NDArray[np.int64] | None = None) -> FloatArray:
    """xddot (deriv=1) or the smoothed xdot (deriv=0): Savitzky-Golay of polynomial ``order``
    (quadratic by default), ``window`` seconds (odd, >= 5 samples); the first and last half
    window from the polynomial fitted to the first and last window (scipy.signal.savgol_filter's
    ``mode="interp"``). ``at`` (increasing): the samples where it is wanted (default all),
    each computed from its own window only."""
    return savgol_at(xdot, dt, window, ((deriv, order),), at)[0]


def savgol_at(xdot: FloatArray, dt: float, window: float,
              filters: tuple[tuple[int, int], ...],
              at: NDArray[np.int64] | None = None) -> list[FloatArray]:
    """:func:`acceleration` for several (deriv, order) ``filters`` of one window, from one
    gathering of the windows at the samples ``at``."""
    n = xdot.shape[0]
    idx = np.arange(n) if at is None else np.asarray(at, dtype=np.int64)
    out: list[FloatArray | None] = [None] * len(filters)
    groups: dict[int, list[int]] = {}
    for i, (deriv, order) in enumerate(filters):
        w = round(window / dt) | 1
        w = max(order + 3, 5, min(w, n if n % 2 else n - 1))
        if w > n or n < 5:
            full = (np.asarray(np.gradient(xdot, dt, axis=0), dtype=np.float64) if deriv
                    else xdot.copy())
            out[i] = full[idx]
        else:
            groups.setdefault(w, []).append(i)
    for w, members in groups.items():
        half = w // 2
        start = np.clip(idx - half, 0, n - w)
        k0 = idx - start - half  # < 0 in the first half window, > 0 in the last, else 0
        view = np.lib.stride_tricks.sliding_window_view(xdot, w, axis=0)  # (n - w + 1, m, w)
        inner = np.flatnonzero(k0 == 0)  # contiguous: one weight vector for all of them
        a, b = (int(inner[0]), int(inner[-1]) + 1) if inner.size else (0, 0)
        edge = np.r_[0:a, b:idx.size]
        centre = np.stack([savgol_weights(w, filters[i][1], filters[i][0], dt,
                                          np.zeros(1, dtype=np.int64))[0] for i in members],
                          axis=1)  # (w, filters)
        mid = _windows_at(view, start[a:b], GATHER["on"]) @ centre  # (inner, m, filters)
        for j, i in enumerate(members):
            res = np.empty((idx.size, xdot.shape[1]))
            res[a:b] = mid[:, :, j]
            if edge.size:
                res[edge] = np.einsum("imw,iw->im", view[start[edge]], savgol_weights(
                    w, filters[i][1], filters[i][0], dt, k0[edge]))
            out[i] = res
    return [o for o in out if o is not None]


#: ``{"on": True}``: :func:`savgol_at` gathers its windows into a copy (the reference path)
#: instead of reading them through a strided view where their starts are evenly spaced.
GATHER = {"on": False}


def _windows_at(view: FloatArray, start: NDArray[np.int64], gather: bool) -> FloatArray:
    """The windows ``view[start]`` (k, m, w): a strided view where ``start`` is an arithmetic
    progression (the fit's every stride-th sample: no copy of k w m values, the same numbers
    in the products; tested), else (or with ``gather``) the gathered copy."""
    if not gather and start.size > 1:
        step = int(start[1] - start[0])
        if step > 0 and bool(np.all(np.diff(start) == step)):
            return view[int(start[0]):int(start[-1]) + 1:step]
    return np.asarray(view[start], dtype=np.float64)


def traceless_basis(m: int) -> FloatArray:
    """A basis (k, m, m) of the symmetric traceless m x m matrices (k = m(m+1)/2 - 1)."""
    out = []
    for i in range(m - 1):
        e = np.zeros((m, m))
        e[i, i], e[i + 1, i + 1] = 1.0, -1.0
        out.append(e)
    for i in range(m):
        for j in range(i + 1, m):
            e = np.zeros((m, m))
            e[i, j] = e[j, i] = 1.0
            out.append(e)
    return np.asarray(out, dtype=np.float64).reshape(-1, m, m)


def chi2_quantile(p: float, df: int) -> float:
    """The chi^2 quantile: 2 P^-1(df/2, p), P the regularised lower incomplete gamma function
    (scipy.stats' chi2.ppf)."""
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(df / 2.0, p))


def lag_wald(beta: FloatArray, cov: FloatArray) -> float:
    """Wald statistic beta^T cov^-1 beta of the lag model's (tau, c) against (0, 0)."""
    return float(beta @ np.linalg.pinv(cov) @ beta)


def velocity_batch(task: Task, x: FloatArray, thetas: FloatArray,
                   modes: NDArray[np.int64]) -> FloatArray:
    """f(x; Theta_k) (k, N, m) for each row of ``thetas`` (k, p): the forward differences'
    DS calls in one. The built-in DS broadcast over a leading axis of Theta (one vectorised
    call per mode, the same numbers as one call per row; the polishing DS, whose formula makes
    twenty-odd passes, row by row over each mode's samples: (N,) temporaries instead of
    (k, N) ones, 1.5x faster on the fit's 2000 samples); any other DS is called per row."""
    k, (n, m) = thetas.shape[0], x.shape
    if task.kernel is not None:
        out = np.empty((k, n, m))
        one = modes.size > 0 and bool(np.all(modes == modes[0]))
        rows = task.kernel == POLISHING
        for md in (modes[:1] if one else np.unique(modes)):
            sel = slice(None) if one else modes == md
            xs = x[sel]
            if rows:
                for j in range(k):
                    out[j, sel] = task.velocity(xs, thetas[j], int(md))
                continue
            v = np.asarray(task.velocity(xs, thetas[:, None, :], int(md)))
            if v.shape != out[:, sel].shape:
                break
            out[:, sel] = v
        else:
            return out
    return np.stack([np.asarray(task.velocity_modes(x, th, modes), dtype=np.float64)
                     for th in thetas])


def difference_columns(task: Task, x: FloatArray, thetas: FloatArray,
                       modes: NDArray[np.int64], f0: FloatArray, scale: float,
                       dz: FloatArray, out: FloatArray) -> None:
    """The forward-difference columns of a Jacobian: out[:, j] = (scale * (f(x; thetas[j])
    - f0)).ravel() / dz[j] for the k rows of ``thetas`` (out: (N m, k)). The polishing DS
    in one mode by one compiled loop (:meth:`~dsreplay.ds.polishing.PolishingDS.
    difference_columns`: the same numbers, no (k, N, m) arrays; tested), else
    :func:`velocity_batch` and numpy."""
    k = thetas.shape[0]
    if (DIFFERENCES["compiled"] and task.kernel == POLISHING and modes.size
            and bool(np.all(modes == modes[0]))):
        mode = task.modes[int(modes[0])]
        fn = getattr(mode.ds, "difference_columns", None)
        if fn is not None and fn(x, thetas[:, list(mode.index)], f0, float(scale), dz, out):
            return
    f_moved = velocity_batch(task, x, thetas, modes)
    out[...] = ((scale * (f_moved - f0)).reshape(k, -1) / dz[:, None]).T


#: ``{"compiled": False}``: :func:`difference_columns` by :func:`velocity_batch` and numpy
#: (the reference) for every DS.
DIFFERENCES = {"compiled": True}


@dataclass(frozen=True)
class _Fit:
    z: FloatArray
    fun: FloatArray
    jac: FloatArray
    success: bool
    message: str
    cov: FloatArray
    cov_iid: FloatArray
    bandwidth: int
    fit_alpha: bool
    fit_lag: bool
    alpha: float
    m: int
    alpha_column: FloatArray | None = None  # f(x; Theta*) - f(x; Theta_r) (n*m,), see run

    def half(self, cov: FloatArray | None = None) -> FloatArray:
        """95 % half-widths: Student t with the effective sample size's degrees of freedom
        (n var_iid / var_hac - 1, per parameter) for the HAC covariance, else normal."""
        c = self.cov if cov is None else cov
        sd = np.sqrt(np.maximum(np.diag(c), 0.0))
        if cov is not None:
            return np.asarray(Z95 * sd, dtype=np.float64)
        n = float(self.fun.size)
        ratio = np.diag(self.cov_iid) / np.maximum(np.diag(self.cov), 1e-300)
        dof = np.clip(n * np.minimum(ratio, 1.0) / self.m - 1.0, 1.0, None)
        from scipy.special import stdtrit  # Student t quantile (scipy.stats' t.ppf)

        return np.asarray(stdtrit(dof, 0.975) * sd, dtype=np.float64)


@dataclass(frozen=True)
class _ForceFit:
    fit: _Fit
    k_h: float
    k_h_ci: float
    rms_velocity: float


def _force_fit(task: Task, x: FloatArray, vsm: FloatArray, xddot: FloatArray, vhat: FloatArray,
               force: FloatArray, modes: NDArray[np.int64], cols: NDArray[np.int64],
               theta_of: Any, scaling: tuple[FloatArray, ...], method: CIMethod) -> _ForceFit:
    """The force model: F = K_h (f(x; Theta*) - xdot) + F_0 + m xddot + mu v/|v| + eta.

    The human's own force (the F/T reading on the DS axes) against their intended velocity,
    with F_0 a constant (the sensor's bias, a press leaking into the plane), m the tool's mass
    below the sensor and mu the sliding friction of the tool [N]. Unlike Eq. 8 it does not
    pass through the robot's dynamics, so forces on the arm that the impedance model of Eq. 2
    does not contain (task-space Coriolis and posture terms) do not bias Theta*. xdot is the
    smoothed velocity (raw velocity noise in a regressor would bias K_h towards 0).
    """
    z_kin, offset, span, lower, upper = scaling
    nc = cols.size
    m = x.shape[1]
    nk = x.shape[0]
    eye = np.eye(m)
    const = np.concatenate([np.broadcast_to(eye, (nk, m, m)), xddot[:, :, None],
                            vhat[:, :, None]], axis=2).reshape(nk * m, -1)
    # K_h and the linear terms by least squares at the kinematic Theta* (the start)
    f0 = task.velocity_modes(x, theta_of(z_kin), modes) - vsm
    design = np.concatenate([f0.reshape(-1, 1), const], axis=1)
    lin, *_ = np.linalg.lstsq(design, force.ravel(), rcond=None)
    k0 = float(np.clip(lin[0], K_H_RANGE[0] * 2, K_H_RANGE[1] / 2))

    last: list[tuple[FloatArray, FloatArray]] = []  # (z, f*) of the latest residual

    def f_star_at(z: FloatArray, th: FloatArray) -> FloatArray:
        """f(x; Theta*(z)): the residual's, reused by the Jacobian at the same z."""
        if last and np.array_equal(last[0][0], z):
            return last[0][1]
        f = task.velocity_modes(x, th, modes)
        last[:] = [(z.copy(), f)]
        return f

    def resid(z: FloatArray) -> FloatArray:
        fs = f_star_at(z, theta_of(z))
        return np.asarray((z[nc] * (fs - vsm)).ravel() + const @ z[nc + 1:] - force.ravel(),
                          dtype=np.float64)

    def jac(z: FloatArray) -> FloatArray:
        th = theta_of(z)
        fs = f_star_at(z, th)
        out = np.empty((nk * m, z.size))
        dz = 1.5e-8 * np.maximum(1.0, np.abs(z[:nc]))
        moved = np.tile(th, (nc, 1))
        moved[np.arange(nc), cols] += dz * span
        difference_columns(task, x, moved, modes, fs, z[nc], dz, out[:, :nc])
        out[:, nc] = (fs - vsm).ravel()
        out[:, nc + 1:] = const
        return out

    lo = np.concatenate(((lower - offset) / span, [K_H_RANGE[0]], np.full(m + 2, -np.inf)))
    hi = np.concatenate(((upper - offset) / span, [K_H_RANGE[1]], np.full(m + 2, np.inf)))
    z0 = np.clip(np.concatenate((z_kin, [k0], lin[1:])), lo, hi)
    res = solve_bounded(resid, jac, z0, lo, hi, nc)
    cov, cov_iid, bw = sandwich_cov(res.jac, res.fun, m, method)
    fit = _Fit(np.asarray(res.x, dtype=np.float64), np.asarray(res.fun, dtype=np.float64),
               np.asarray(res.jac, dtype=np.float64), bool(res.success), str(res.message),
               cov, cov_iid, bw, False, False, float("nan"), m)
    k_h = float(res.x[nc])
    rms_v = float(np.sqrt(np.mean(res.fun ** 2))) / max(k_h, 1e-12)
    return _ForceFit(fit, k_h, float(fit.half()[nc]), rms_v)


def _lag_pretest(base: _Fit, xddot: FloatArray, vhat: FloatArray, aniso: FloatArray,
                 method: CIMethod) -> float:
    """The Wald statistic of the lag terms (tau, c, the anisotropy) after one Gauss-Newton
    step of the lag model from the Eq. 8 fit ``base`` (the lag terms are linear: the step is
    a least-squares fit of base's residual on their columns beside base's Jacobian), with
    the HAC covariance there. A cheap stand-in for the lag model's own Wald statistic."""
    m = base.m
    nk = xddot.shape[0]
    lin = np.concatenate(
        [-xddot[:, :, None], -vhat[:, :, None], np.broadcast_to(np.eye(m), (nk, m, m)),
         -np.einsum("td,kde->tek", xddot, aniso)], axis=2).reshape(nk * m, -1)
    jac = np.concatenate((base.jac, lin), axis=1)
    step, *_ = np.linalg.lstsq(jac, -base.fun, rcond=None)
    resid = base.fun + jac @ step
    cov, _, _ = sandwich_cov(jac, resid, m, method)
    i0 = base.jac.shape[1]
    idx = np.r_[i0, i0 + 1, np.arange(i0 + 2 + m, jac.shape[1])]
    return lag_wald(step[idx], cov[np.ix_(idx, idx)])


def _one_step(jac: FloatArray, fun: FloatArray, m: int, index: int,
              method: CIMethod) -> tuple[float, float]:
    """One Gauss-Newton step from a point with residual ``fun`` (n*m,) and Jacobian ``jac``
    (n*m, q): parameter ``index``'s step and its 95 % half-width there (the fits'
    :func:`sandwich_cov` at the stepped residual, and :meth:`_Fit.half`)."""
    step = np.asarray(np.linalg.lstsq(jac, -fun, rcond=None)[0], dtype=np.float64)
    resid = fun + jac @ step
    cov, cov_iid, bw = sandwich_cov(jac, resid, m, method)
    moved = _Fit(step, resid, jac, True, "", cov, cov_iid, bw, True, False, 1.0, m)
    return float(step[index]), float(moved.half()[index])


def _alpha_pretest(fixed: _Fit, method: CIMethod) -> float:
    """alpha's 95 % half-width after one Gauss-Newton step of the joint model (Theta*, alpha)
    from the fit ``fixed`` with alpha held at a: a cheap stand-in for the joint fit's own
    (0, i.e. fit alpha jointly, where ``fixed`` has no alpha column or a is not positive).

    Eq. 8 identifies alpha only through its column f(x; Theta*) - f(x; Theta_r(t)), the
    robot's field against the intent's: where the robot's Theta is already near Theta* the
    column vanishes and alpha's interval is wide whatever the noise. The step is the
    least-squares fit of ``fixed``'s residual on that column beside its Jacobian, the
    covariance the same HAC sandwich (and Student t) as the fit's. At a, Theta*'s field
    absorbs the blend: a f(Theta*_a) ~ alpha f(Theta*) + (a - alpha) f(Theta_r), so the
    column is alpha / a times the joint model's and the half-width a / alpha times its; it is
    scaled back by the one-step alpha (clipped to alpha's bounds)."""
    col = fixed.alpha_column
    if col is None or not fixed.alpha > 0:
        return 0.0
    jac = np.concatenate((fixed.jac, col[:, None]), axis=1)
    step, half = _one_step(jac, fixed.fun, fixed.m, jac.shape[1] - 1, method)
    a = fixed.alpha
    alpha1 = float(np.clip(a + step, 1e-3, 1.0))
    return half * alpha1 / a


def fit_stride(n: int, max_samples: int) -> int:
    """The batch fit's stride over a segment of ``n`` samples: it uses every stride-th sample
    (rows 0, stride, 2 stride, ...), at most ``max_samples`` of them."""
    return -(-n // max_samples)


def _at_fit_samples(a: Any, n: int, stride: int, name: str) -> Any:
    """``a`` at the fit's samples: every ``stride``-th row of an ``n``-row array, or ``a``
    itself when it holds those rows only (``len(range(0, n, stride))`` rows)."""
    rows = np.shape(a)[0] if np.ndim(a) else -1
    if rows == n:
        return a[::stride] if stride > 1 else a
    if rows == len(range(0, n, stride)):
        return a
    raise DataError(f"{name} must have a row per sample of x ({n}) or per sample the fit uses "
                    f"({len(range(0, n, stride))}), has {rows}")


def estimate_theta_star(task: Task, params: Parameters, x: FloatArray, xdot: FloatArray,
                        theta_robot: FloatArray, modes: NDArray[np.int64],
                        theta_guess: FloatArray, *, alpha: float | str = "fit",
                        max_samples: int = MAX_SAMPLES, alpha_max_ci: float = 0.5,
                        alpha_fallback: float = 1.0, t: FloatArray | None = None,
                        model: str = "auto", ci_method: str = "hac",
                        accel_window: float = 0.3, outlier_sigma: float = 6.0,
                        edge: float = 1.0, wrench: FloatArray | None = None) -> BatchEstimate:
    """Fit Eq. 8 (or Eq. 8 with the impedance lag) to one segment's samples (BLAS on one
    thread: :func:`one_blas_thread`).

    x, xdot (N, m), theta_robot (N, p), modes (N,) (or theta_robot and modes at the fit's
    samples only: every :func:`fit_stride`-th row); t (N,) the sample times (without them the
    sampling period is inferred from x and xdot). ``model``: ``"auto"`` (the lag model when
    tau's interval excludes 0), ``"eq8"``, ``"eq8-lag"`` or ``"force"``; ``ci_method``:
    ``"hac"`` or ``"iid"``. ``wrench`` (N, m): the measured force on the DS axes (the F/T
    reading in the DS frame), for the force model.
    """
    with one_blas_thread():
        return _estimate(task, params, x, xdot, theta_robot, modes, theta_guess, alpha,
                         max_samples, alpha_max_ci, alpha_fallback, t, model, ci_method,
                         accel_window, outlier_sigma, edge, wrench)


def _estimate(task: Task, params: Parameters, x: FloatArray, xdot: FloatArray,
              theta_robot: FloatArray, modes: NDArray[np.int64], theta_guess: FloatArray,
              alpha: float | str, max_samples: int, alpha_max_ci: float,
              alpha_fallback: float, t: FloatArray | None, model: str, ci_method: str,
              accel_window: float, outlier_sigma: float, edge: float,
              wrench: FloatArray | None) -> BatchEstimate:
    """:func:`estimate_theta_star`'s body."""
    if model not in ("auto", "eq8", "eq8-lag", "force"):
        raise ConfigError("model", f"must be auto, eq8, eq8-lag or force, got {model!r}")
    if model == "force" and wrench is None:
        raise ConfigError("model", "the force model needs the wrench (pass wrench=...)")
    if wrench is not None and np.shape(wrench) != np.shape(x):
        raise DataError(f"wrench must have the shape of x {np.shape(x)}, "
                        f"has {np.shape(wrench)}")
    if wrench is not None and not np.all(np.isfinite(wrench)):
        if model == "force":
            raise DataError("the force model needs a finite wrench at every sample of the "
                            "segment (the log's wrench has gaps or is absent)")
        wrench = None  # no force model where the log has no (complete) wrench
    if ci_method not in ("hac", "iid"):
        raise ConfigError("ci_method", f"must be hac or iid, got {ci_method!r}")
    n = x.shape[0]
    if n < 10:
        raise DataError(f"a segment needs at least 10 samples for the batch estimate, has {n}")
    m = x.shape[1]
    dt = sample_period(t, x, xdot)
    stride = fit_stride(n, max_samples)  # every stride-th sample: at most max_samples
    h = stride * dt
    at = np.arange(0, n, stride)  # the filters below only where the fit uses them
    # xddot and, for the friction direction, the smoothed motion (zero where the tool is
    # nearly still, so that it does not follow the velocity's own noise)
    xddot, vsm = savgol_at(xdot, dt, accel_window, ((1, 2), (0, 2)), at)
    speed = np.linalg.norm(vsm, axis=1, keepdims=True)
    vhat = np.where(speed > MOVING_SPEED, vsm / np.maximum(speed, 1e-12), 0.0)
    force = None if wrench is None else np.asarray(wrench, dtype=np.float64)[::stride]
    xdot_all = xdot
    theta_robot, modes = (_at_fit_samples(theta_robot, n, stride, "theta_robot"),
                          _at_fit_samples(modes, n, stride, "modes"))
    if stride > 1:
        x, xdot = x[::stride], xdot[::stride]
    cols_set: set[int] = set()
    for md in np.unique(modes):
        for i in task.modes[int(md)].index:
            if params.adapt[i]:
                cols_set.add(i)
    cols = np.array(sorted(cols_set), dtype=np.int64)
    theta_guess = np.clip(theta_guess, params.lower, params.upper)
    if cols.size == 0:
        return BatchEstimate(theta_guess.copy(), np.full(params.p, np.nan),
                             np.zeros(params.p, dtype=bool), float("nan"), float("nan"), False,
                             float("nan"), int(x.shape[0]), False, "no adapted parameter",
                             model="eq8", ci_method=ci_method,
                             theta_star_ci_iid=np.full(params.p, np.nan))
    f_robot = task.velocity_modes(x, theta_robot, modes)
    span = np.where(np.isfinite(params.span), params.span, 1.0)
    finite_lo = bool(np.all(np.isfinite(params.lower[cols])))
    offset = params.lower[cols] if finite_lo else np.zeros(cols.size)
    nc = cols.size
    method: CIMethod = "iid" if ci_method == "iid" else "hac"

    def theta_of(z: FloatArray) -> FloatArray:
        th = theta_guess.copy()
        th[cols] = offset + z[:nc] * span[cols]
        return th

    # The human's onset and release (the blend ramping between 0 and alpha while the motion
    # turns from f(x; Theta_r) to the blend, which looks like a lag) are left out: ``edge``
    # seconds at either end, at most a tenth of the segment each.
    keep = np.ones(x.shape[0], dtype=bool)
    aniso = traceless_basis(m)
    n_edge = min(round(edge / h), x.shape[0] // 10)
    if n_edge > 0:
        keep[:n_edge] = False
        keep[-n_edge:] = False
    want_alpha = alpha == "fit"
    a_val = 1.0 if want_alpha else float(alpha)

    def run(fit_alpha: bool, alpha_value: float, fit_lag: bool,
            start: FloatArray | None) -> _Fit:
        xk, xdk, xddk, mk, frk, vk = (x[keep], xdot[keep], xddot[keep], modes[keep],
                                      f_robot[keep], vhat[keep])
        nz = nc + int(fit_alpha)
        last: list[tuple[FloatArray, FloatArray]] = []  # (z, f*) of the latest residual

        def f_star_at(z: FloatArray, th: FloatArray) -> FloatArray:
            """f(x; Theta*(z)): the residual's, reused by the Jacobian at the same z."""
            if last and np.array_equal(last[0][0], z):
                return last[0][1]
            f = task.velocity_modes(xk, th, mk)
            last[:] = [(z.copy(), f)]
            return f

        def resid(z: FloatArray) -> FloatArray:
            a = z[nc] if fit_alpha else alpha_value
            f_star = f_star_at(z, theta_of(z))
            r = (1.0 - a) * frk + a * f_star - xdk
            if fit_lag:  # Eq. 8 with the impedance lag, sliding friction and a drift
                r = (r - z[nz] * xddk - z[nz + 1] * vk + z[nz + 2:nz + 2 + m]
                     - xddk @ np.tensordot(z[nz + 2 + m:], aniso, axes=1))
            return np.asarray(r.ravel(), dtype=np.float64)

        nk = xk.shape[0]
        eye = np.eye(m)
        lin: FloatArray | None = None
        if fit_lag:  # the columns of the terms linear in z (constant)
            lin = np.concatenate(
                [-xddk[:, :, None], -vk[:, :, None], np.broadcast_to(eye, (nk, m, m)),
                 -np.einsum("td,kde->tek", xddk, aniso)], axis=2).reshape(nk * m, -1)

        def jac(z: FloatArray) -> FloatArray:
            """Forward differences for Theta* (one DS call each), exact for the rest."""
            a = z[nc] if fit_alpha else alpha_value
            th = theta_of(z)
            f_star = f_star_at(z, th)
            out = np.empty((nk * m, z.size))
            dz = 1.5e-8 * np.maximum(1.0, np.abs(z[:nc]))
            moved = np.tile(th, (nc, 1))
            moved[np.arange(nc), cols] += dz * span[cols]
            difference_columns(task, xk, moved, mk, f_star, a, dz, out[:, :nc])
            if fit_alpha:
                out[:, nc] = (f_star - frk).ravel()
            if lin is not None:
                out[:, nz:] = lin
            return out

        z0 = (theta_guess[cols] - offset) / span[cols]
        lo = (params.lower[cols] - offset) / span[cols]
        hi = (params.upper[cols] - offset) / span[cols]
        if fit_alpha:
            z0, lo, hi = np.append(z0, 0.8), np.append(lo, 1e-3), np.append(hi, 1.0)
        if fit_lag:
            na = aniso.shape[0]
            z0 = np.concatenate((z0, [0.01, 0.0], np.zeros(m + na)))
            lo = np.concatenate((lo, [0.0, -FRICTION_MAX], np.full(m, -DRIFT_MAX),
                                 np.full(na, -TAU_MAX)))
            hi = np.concatenate((hi, [TAU_MAX, FRICTION_MAX], np.full(m, DRIFT_MAX),
                                 np.full(na, TAU_MAX)))
        if start is not None:  # warm start from a fit of the nested model
            k = min(start.size, nc + int(fit_alpha))
            z0[:k] = start[:k]
        z0 = np.clip(z0, lo, hi)
        res = solve_bounded(resid, jac, z0, lo, hi, nc)
        cov, cov_iid, bw = sandwich_cov(res.jac, res.fun, m, method)
        # alpha's column of Eq. 8 at the solution, f(x; Theta*) - f(x; Theta_r), for the
        # pretest of a fit with alpha fixed (the residual's DS call, reused where cached)
        col = (None if fit_alpha or factor is None else
               (f_star_at(res.x, theta_of(res.x)) - frk).ravel())
        return _Fit(np.asarray(res.x, dtype=np.float64), np.asarray(res.fun, dtype=np.float64),
                    np.asarray(res.jac, dtype=np.float64), bool(res.success), str(res.message),
                    cov, cov_iid, bw, fit_alpha, fit_lag, alpha_value, m, col)

    factor = ALPHA_PRETEST["factor"] if want_alpha else None

    kept: list[bool] = []  # alpha kept by the fits so far
    # how far the robot's Theta moved in the segment (a fraction of the range)
    u_r = theta_robot[:, cols] / span[cols]
    moved = float(np.max(np.ptp(u_r, axis=0))) if u_r.shape[0] else 0.0

    def fit_model(fit_lag: bool, start: FloatArray | None = None) -> _Fit:
        f = _fit_model(fit_lag, start)
        kept.append(f.fit_alpha)
        return f

    def _fit_model(fit_lag: bool, start: FloatArray | None) -> _Fit:
        if factor is not None and (not kept[-1] if kept else moved <= ALPHA_MOVED):
            # alpha fixed first (where the fit before did not keep alpha, or for the first
            # fit, where the robot's Theta barely moved: ALPHA_MOVED), then fitted jointly
            # only where one Gauss-Newton step from there says its interval may be narrow
            # enough to keep (_alpha_pretest)
            fixed = run(False, alpha_fallback, fit_lag, start)
            if not _alpha_pretest(fixed, method) <= factor * alpha_max_ci:
                return fixed
            # the joint fit from the same start as the reference path's (from the one-step
            # point it may settle in another local minimum: a/b swapped, 1e3 half-widths)
            f = run(True, a_val, fit_lag, start)
            return f if f.half()[nc] <= alpha_max_ci else fixed
        f = run(want_alpha, a_val, fit_lag, start)
        if want_alpha and not f.half()[nc] <= alpha_max_ci:
            # alpha fixed, from the fit with alpha's Theta* (10 % fewer evaluations on the
            # hour's 60 segments, Theta* within 1e-4 of its half-width)
            f = run(False, alpha_fallback, fit_lag, f.z[:nc] if start is None else start)
        return f

    base = fit_model(False)
    # Other transients are outliers of Eq. 8: samples whose residual norm lies more than
    # ``outlier_sigma`` robust standard deviations (1.4826 MAD) above the median are left out
    # and Eq. 8 refitted.
    norm = np.linalg.norm(base.fun.reshape(-1, m), axis=1)
    med = float(np.median(norm))
    mad = 1.4826 * float(np.median(np.abs(norm - med)))
    out = norm > med + outlier_sigma * max(mad, 1e-12)
    if 0 < out.sum() < 0.2 * norm.size:
        keep[np.flatnonzero(keep)[out]] = False
        base = fit_model(False, base.z)
    chosen, lag = base, None
    wald = hausman = force_hausman = float("nan")
    pre = (_lag_pretest(base, xddot[keep], vhat[keep], aniso, method) if model == "auto"
           else float("inf"))
    if model == "auto" and pre < LAG_PRETEST * chi2_quantile(0.95, 2 + aniso.shape[0]):
        wald = pre  # far from significant: Eq. 8, without fitting the lag model
    elif model in ("auto", "eq8-lag", "force"):
        lag = fit_model(True, base.z)
        i0 = nc + int(lag.fit_alpha)
        idx = np.r_[i0, i0 + 1, np.arange(i0 + 2 + m, lag.z.size)]
        wald = lag_wald(lag.z[idx], lag.cov[np.ix_(idx, idx)])
        hausman = lag_wald(lag.z[:nc] - base.z[:nc], lag.cov[:nc, :nc])
        if model in ("eq8-lag", "force") or wald > chi2_quantile(0.95, idx.size):
            chosen = lag
    kin = chosen
    frc: _ForceFit | None = None
    if force is not None and (model == "force" or (model == "auto" and kin is lag)):
        # the force model's velocity: quartic smoothing (the quadratic one shrinks the cycle's
        # velocity by (omega w)^4 / ..., which K_h (f* - xdot) turns into a bias of a and b)
        vsm4 = acceleration(xdot_all, dt, accel_window, deriv=0, order=4, at=at)
        frc = _force_fit(task, x[keep], vsm4[keep], xddot[keep], vhat[keep], force[keep],
                         modes[keep], cols, theta_of, (kin.z[:nc], offset, span[cols],
                                                       params.lower[cols], params.upper[cols]),
                         method)
        # The stated criterion: the force model replaces the kinematic one when the Wald
        # test above found the robot's dynamics in the velocity (the lag model chosen: the
        # velocity is a body's response to forces, and forces on the arm that Eq. 2 does
        # not contain bias Theta* through it, while the human's force does not pass
        # through the arm) and the force fit converged. K_h need not be significant: once
        # Theta_r nears Theta* the guidance K_h (f* - xdot) fades, K_h and Theta* become
        # harder to tell apart and the sandwich widens Theta*'s intervals honestly. The
        # Hausman-type statistic of the two Theta* (V_force + V_kinematic) is reported
        # beside it (``force_hausman``).
        diff = frc.fit.z[:nc] - kin.z[:nc]
        force_hausman = lag_wald(diff, frc.fit.cov[:nc, :nc] + kin.cov[:nc, :nc])
        if model == "auto" and not frc.fit.success:
            frc = None
    use_lag = chosen is lag
    nz = nc + int(chosen.fit_alpha)
    half = chosen.half()
    half_iid = chosen.half(chosen.cov_iid)
    theta = theta_of(chosen.z)
    ci_full = np.full(params.p, np.nan)
    ci_full[cols] = half[:nc] * span[cols]
    ci_iid = np.full(params.p, np.nan)
    ci_iid[cols] = half_iid[:nc] * span[cols]
    fitted = np.zeros(params.p, dtype=bool)
    fitted[cols] = True
    if chosen.fit_alpha:
        a_out, a_ci = float(chosen.z[nc]), float(half[nc])
    else:
        a_out, a_ci = chosen.alpha, (0.0 if not want_alpha else float("nan"))
    r = chosen.fun.reshape(-1, m)
    nn = r.shape[0]
    var_ratio = np.diag(chosen.cov_iid)[:nc] / np.maximum(np.diag(chosen.cov)[:nc], 1e-300)
    lags = int(max(1, min(20, nn // 10)))
    q, p_lb = ljung_box(r, lags)
    diag = ResidualDiagnostics(
        lag1_autocorrelation=_lag1(r), ljung_box_q=q, ljung_box_lags=lags, ljung_box_p=p_lb,
        effective_samples=float(nn * min(1.0, float(np.min(var_ratio)))),
        acceleration_correlation=_corr(base.fun, xddot[keep]), bandwidth=chosen.bandwidth)
    rms = float(np.sqrt(np.mean(chosen.fun**2)))
    msg = chosen.message
    force_fields: dict[str, Any] = {"force_hausman": force_hausman}
    model_name = "eq8-lag" if use_lag else "eq8"
    if frc is not None:
        fh = frc.fit.half()
        theta = theta_of(frc.fit.z)
        ci_full[cols] = fh[:nc] * span[cols]
        ci_iid[cols] = frc.fit.half(frc.fit.cov_iid)[:nc] * span[cols]
        model_name = "force"
        force_fields = {"k_h": frc.k_h, "k_h_ci": frc.k_h_ci,
                        "force_offset": frc.fit.z[nc + 1:nc + 1 + m].copy(),
                        "force_rms_velocity": frc.rms_velocity}
        r = frc.fit.fun.reshape(-1, m)
        q, p_lb = ljung_box(r, lags)
        diag = ResidualDiagnostics(
            lag1_autocorrelation=_lag1(r), ljung_box_q=q, ljung_box_lags=lags,
            ljung_box_p=p_lb, effective_samples=diag.effective_samples,
            acceleration_correlation=diag.acceleration_correlation,
            bandwidth=frc.fit.bandwidth)
    if want_alpha and not chosen.fit_alpha:
        msg += f"; alpha not identifiable, fixed at {alpha_fallback}"
    return BatchEstimate(
        theta, ci_full, fitted, a_out, a_ci, chosen.fit_alpha, rms, nn, chosen.success, msg,
        model=model_name,
        tau=float(chosen.z[nz]) if use_lag else 0.0,
        tau_ci=float(half[nz]) if use_lag else float("nan"),
        friction=float(chosen.z[nz + 1]) if use_lag else 0.0,
        friction_ci=float(half[nz + 1]) if use_lag else float("nan"),
        drift=chosen.z[nz + 2:nz + 2 + m].copy() if use_lag else np.zeros(m),
        tau_anisotropy=chosen.z[nz + 2 + m:].copy() if use_lag else np.zeros(0),
        lag_wald=wald,
        hausman=hausman,
        ci_method=method, diagnostics=diag, theta_star_ci_iid=ci_iid, **force_fields)
