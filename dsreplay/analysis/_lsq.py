"""A small bounded Levenberg-Marquardt solver for the batch estimate's dense fits.

The estimate's problems are small and dense (thousands of residuals, 6-17 parameters, box
bounds): there scipy's ``least_squares`` (trust-region reflective) spends about 1 ms per
iteration in its own bookkeeping, an SVD of the whole Jacobian per step, and importing
``scipy.optimize`` costs 0.2-0.3 s of a command's start-up. This solver works on the normal
equations (q x q) instead: Levenberg-Marquardt with Marquardt's column scaling (the
Jacobian's column norms, the largest seen so far: scipy's ``x_scale="jac"``), Nielsen's
damping update (Madsen, Nielsen and Tingleff 2004, "Methods for non-linear least squares
problems", Alg. 3.16), and the bounds by an active set (a parameter on a bound whose
gradient points out of the box is held there for the step) and projection of the step onto
the box. It stops by scipy's ``ftol``/``xtol``/``gtol`` rules. scipy's ``least_squares``
stays the reference (``solver="scipy"`` in :func:`dsreplay.analysis.estimate`'s fits); a
test holds both to the same minimum.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
TAU = 1e-3


@dataclass(frozen=True)
class LSQResult:
    """The solution (scipy's ``OptimizeResult`` fields that the estimate reads)."""

    x: FloatArray
    fun: FloatArray
    jac: FloatArray
    success: bool
    message: str
    nfev: int
    njev: int


def bounded_lm(fun: Callable[[FloatArray], FloatArray],
               jac: Callable[[FloatArray], FloatArray], x0: FloatArray, lower: FloatArray,
               upper: FloatArray, *, ftol: float = 1e-8, xtol: float = 1e-8,
               gtol: float = 1e-8, max_nfev: int | None = None) -> LSQResult:
    """Minimise 1/2 ||fun(x)||^2 over lower <= x <= upper (``jac`` the Jacobian of ``fun``).

    Termination as scipy's ``least_squares``: ``ftol`` (the cost fell by less than ftol times
    itself in a step that the model predicted well), ``xtol`` (the step shorter than
    xtol (xtol + ||x||)), ``gtol`` (the scaled projected gradient below gtol); ``success``
    False when ``max_nfev`` (default 100 per parameter) evaluations did not reach one.
    """
    x = np.clip(np.asarray(x0, dtype=np.float64), lower, upper)
    n = x.size
    limit = 100 * n if max_nfev is None else max_nfev
    r = np.asarray(fun(x), dtype=np.float64)
    jm = np.asarray(jac(x), dtype=np.float64)
    nfev = njev = 1
    cost = 0.5 * float(r @ r)
    scale = np.sqrt(np.einsum("ij,ij->j", jm, jm))
    scale[scale == 0] = 1.0  # a column that is 0 here: unit scale (scipy's rule)
    mu = -1.0  # set from the first normal matrix
    nu = 2.0
    message, success = "the maximum number of function evaluations is exceeded.", False
    while nfev < limit:
        g = jm.T @ r
        hess = jm.T @ jm
        held = ((x <= lower) & (g > 0)) | ((x >= upper) & (g < 0))
        free = ~held
        if not np.all(np.isfinite(g)):
            message = "the residual or the Jacobian is not finite."
            break
        if float(np.max(np.abs(g[free]) / scale[free], initial=0.0)) <= gtol * max(
                float(np.sqrt(2.0 * cost)), 1e-300):
            message, success = "`gtol` termination condition is satisfied.", True
            break
        d2 = scale[free] ** 2
        h = hess[np.ix_(free, free)]
        if mu < 0:
            mu = TAU * float(np.max(np.diag(h) / d2, initial=1.0))
        h_damped = h + np.diag(mu * d2)
        try:
            step_free = np.linalg.solve(h_damped, -g[free])
        except np.linalg.LinAlgError:
            mu *= nu
            nu *= 2.0
            continue
        trial = x.copy()
        trial[free] += step_free
        if np.any((trial > upper) | (trial < lower)):
            # a step across a bound is shortened along its direction to stop short of the
            # first bound it meets (0.995 of the way, scipy trf's step-back: the parameter
            # stays free to come back), or projected onto the box where the step-back would
            # leave less than a thousandth of it
            s_free = trial - x
            with np.errstate(divide="ignore", invalid="ignore"):
                room = np.where(s_free > 0, (upper - x) / s_free,
                                np.where(s_free < 0, (lower - x) / s_free, np.inf))
            frac = float(np.min(room))
            trial = (x + 0.995 * frac * s_free if frac > 1e-3
                     else np.clip(trial, lower, upper))
        step = trial - x
        step_norm = float(np.linalg.norm(step))
        if step_norm <= xtol * (xtol + float(np.linalg.norm(x))):
            message, success = "`xtol` termination condition is satisfied.", True
            break
        r_new = np.asarray(fun(trial), dtype=np.float64)
        nfev += 1
        cost_new = 0.5 * float(r_new @ r_new)
        predicted = -(float(g @ step) + 0.5 * float(step @ hess @ step))
        actual = cost - cost_new
        if np.isfinite(cost_new) and actual > 0 and predicted > 0:
            ratio = actual / predicted
            x, r, cost_old, cost = trial, r_new, cost, cost_new
            jm = np.asarray(jac(x), dtype=np.float64)
            njev += 1
            scale = np.maximum(scale, np.sqrt(np.einsum("ij,ij->j", jm, jm)))
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * ratio - 1.0) ** 3)
            nu = 2.0
            if actual < ftol * cost_old and ratio > 0.25:
                message, success = "`ftol` termination condition is satisfied.", True
                break
        else:
            mu *= nu
            nu *= 2.0
    return LSQResult(x, r, jm, success, message, nfev, njev)
