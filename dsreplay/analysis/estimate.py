"""Offline batch estimate of the intended Theta* over a segment (Eq. 8).

The human is modelled as in Eq. 8: xdot_r = (1 - alpha) f(x; Theta_r(t)) + alpha f(x; Theta*)
+ eta, with Theta_r(t) the robot's own parameters during the segment (logged, or the replay's
when the robot adapted with the same law). Theta* (the adapted parameters of the modes active
in the segment) and alpha are found by bounded nonlinear least squares (scipy), seeing the
whole segment at once; confidence intervals come from the Jacobian at the solution.
Where alpha is not identifiable (its interval spans more than ``alpha_max_ci``) it is fixed at
``alpha_fallback`` (1: the human's motion fully expresses the intent) and the fit repeated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from dsreplay.ds.base import Task
from dsreplay.ds.params import Parameters
from dsreplay.errors import DataError

FloatArray = NDArray[np.float64]

Z95 = 1.959963984540054


@dataclass(frozen=True)
class BatchEstimate:
    """Theta* over a segment, in ``param_names`` order.

    ``theta_star`` holds the estimate for the fitted parameters and the segment-end value
    elsewhere; ``theta_star_ci`` the 95% half-widths (NaN where not fitted).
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

    def as_dict(self) -> dict[str, Any]:
        return {
            "alpha": self.alpha, "alpha_ci": self.alpha_ci, "alpha_fitted": self.alpha_fitted,
            "rms_residual": self.rms_residual, "n_samples": self.n_samples,
            "success": self.success, "message": self.message,
        }


def _ci(jac: FloatArray, resid: FloatArray, n_par: int) -> FloatArray:
    dof = max(1, resid.size - n_par)
    s2 = float(resid @ resid) / dof
    jtj = jac.T @ jac
    try:
        cov = np.linalg.pinv(jtj, rcond=1e-12) * s2
    except np.linalg.LinAlgError:
        return np.full(n_par, np.inf)
    d = np.diag(cov)
    return np.asarray(Z95 * np.sqrt(np.maximum(d, 0.0)), dtype=np.float64)


def estimate_theta_star(task: Task, params: Parameters, x: FloatArray, xdot: FloatArray,
                        theta_robot: FloatArray, modes: NDArray[np.int64],
                        theta_guess: FloatArray, *, alpha: float | str = "fit",
                        max_samples: int = 2000, alpha_max_ci: float = 0.5,
                        alpha_fallback: float = 1.0) -> BatchEstimate:
    """Fit Eq. 8 to one segment's samples: x, xdot (N, m), theta_robot (N, p), modes (N,)."""
    n = x.shape[0]
    if n < 10:
        raise DataError(f"a segment needs at least 10 samples for the batch estimate, has {n}")
    if n > max_samples:
        sel = np.linspace(0, n - 1, max_samples).round().astype(int)
        x, xdot, theta_robot, modes = x[sel], xdot[sel], theta_robot[sel], modes[sel]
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
                             float("nan"), int(x.shape[0]), False, "no adapted parameter")
    f_robot = task.velocity_modes(x, theta_robot, modes)
    span = np.where(np.isfinite(params.span), params.span, 1.0)

    def run(fit_alpha: bool, alpha_value: float) -> tuple[Any, FloatArray]:
        def model(z: FloatArray) -> FloatArray:
            th = theta_guess.copy()
            th[cols] = params.lower[cols] + z[: cols.size] * span[cols] if np.all(
                np.isfinite(params.lower[cols])) else z[: cols.size] * span[cols]
            a = z[-1] if fit_alpha else alpha_value
            f_star = task.velocity_modes(x, th, modes)
            return np.asarray(((1.0 - a) * f_robot + a * f_star - xdot).ravel(),
                              dtype=np.float64)

        finite_lo = bool(np.all(np.isfinite(params.lower[cols])))
        z0 = ((theta_guess[cols] - params.lower[cols]) / span[cols] if finite_lo
              else theta_guess[cols] / span[cols])
        lo = ((params.lower[cols] - params.lower[cols]) / span[cols] if finite_lo
              else params.lower[cols] / span[cols])
        hi = ((params.upper[cols] - params.lower[cols]) / span[cols] if finite_lo
              else params.upper[cols] / span[cols])
        if fit_alpha:
            z0 = np.append(z0, 0.8)
            lo = np.append(lo, 1e-3)
            hi = np.append(hi, 1.0)
        z0 = np.clip(z0, lo, hi)
        res = least_squares(model, z0, bounds=(lo, hi), method="trf", x_scale="jac")
        ci = _ci(res.jac, res.fun, z0.size)
        return res, ci

    fit_alpha = alpha == "fit"
    a_val = 1.0 if fit_alpha else float(alpha)
    res, ci = run(fit_alpha, a_val)
    alpha_fitted = fit_alpha
    a_out = float(res.x[-1]) if fit_alpha else a_val
    a_ci = float(ci[-1]) if fit_alpha else 0.0
    if fit_alpha and not a_ci <= alpha_max_ci:
        res, ci = run(False, alpha_fallback)
        alpha_fitted = False
        a_out, a_ci = alpha_fallback, float("nan")
    finite_lo = bool(np.all(np.isfinite(params.lower[cols])))
    theta = theta_guess.copy()
    z = res.x[: cols.size]
    theta[cols] = (params.lower[cols] + z * span[cols]) if finite_lo else z * span[cols]
    ci_full = np.full(params.p, np.nan)
    ci_full[cols] = ci[: cols.size] * span[cols]
    fitted = np.zeros(params.p, dtype=bool)
    fitted[cols] = True
    rms = float(np.sqrt(np.mean(res.fun**2)))
    msg = str(res.message) + ("" if alpha_fitted or not fit_alpha else
                              f"; alpha not identifiable, fixed at {alpha_fallback}")
    return BatchEstimate(theta, ci_full, fitted, a_out, a_ci, alpha_fitted, rms,
                         int(x.shape[0]), bool(res.success), msg)
