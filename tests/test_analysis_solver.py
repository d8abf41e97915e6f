"""The batch estimate's Levenberg-Marquardt solver against scipy's ``least_squares`` (the
reference): the same minimum on bounded problems with a known optimum, and the same Theta*
(within 0.05 of its half-width), model and alpha on many generated polishing logs.

The logs come from tests/truthgen.py (its own DS, Eq. 8 human, law and lag); the reference
is scipy's trust-region reflective solver, which shares no code with the solver under test.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import truthgen
from scipy.optimize import least_squares

from dsreplay.analysis import estimate as est
from dsreplay.analysis._lsq import bounded_lm
from dsreplay.ds.registry import make_task

TASK = make_task("polishing", {}, ("x", "y"))


@pytest.fixture
def solver() -> Iterator[dict[str, str]]:
    before = dict(est.SOLVER)
    yield est.SOLVER
    est.SOLVER.clear()
    est.SOLVER.update(before)


@pytest.mark.parametrize("seed", range(8))
def test_lm_finds_scipys_minimum_with_active_bounds(seed: int) -> None:
    """y = p0 exp(-p1 t) + p2 sin(p3 t) + noise, boxes that cut the truth on some seeds (an
    active bound): both solvers stop at the same point."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, 400)
    truth = np.array([2.0, 0.7, 0.5, 3.0]) * rng.uniform(0.7, 1.3, 4)
    y = truth[0] * np.exp(-truth[1] * t) + truth[2] * np.sin(truth[3] * t)
    y = y + rng.normal(0.0, 0.05, t.size)

    def fun(p: np.ndarray) -> np.ndarray:
        return np.asarray(p[0] * np.exp(-p[1] * t) + p[2] * np.sin(p[3] * t) - y)

    def jac(p: np.ndarray) -> np.ndarray:
        e = np.exp(-p[1] * t)
        return np.column_stack((e, -p[0] * t * e, np.sin(p[3] * t), p[2] * t * np.cos(p[3] * t)))

    lo = np.array([0.0, 0.0, 0.0, 2.5])
    hi = np.array([5.0, 2.0, truth[2] * (0.4 if seed % 2 else 2.0), 3.5])
    x0 = np.array([1.0, 0.3, 0.1, 2.9])
    ref = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                        tr_solver="exact")
    got = bounded_lm(fun, jac, x0, lo, hi)
    assert got.success
    # the same point, to 0.05 of the 95 % half-width (the free parameters' i.i.d. one)
    free = (ref.x > lo + 1e-6) & (ref.x < hi - 1e-6)
    jf = ref.jac[:, free]
    cov = np.linalg.inv(jf.T @ jf) * (2 * ref.cost / (t.size - 4))
    half = 1.96 * np.sqrt(np.diag(cov))
    assert np.all(np.abs(got.x[free] - ref.x[free]) <= 0.05 * half)
    np.testing.assert_allclose(got.x[~free], ref.x[~free], rtol=0, atol=1e-6)
    assert abs(0.5 * got.fun @ got.fun - ref.cost) <= 1e-7 * ref.cost
    if seed % 2:  # p2's upper bound cuts the truth: active at the solution
        assert got.x[2] == pytest.approx(hi[2], abs=1e-6)


@pytest.mark.parametrize("seed", range(12))
def test_estimate_is_the_same_with_either_solver(seed: int, solver: dict[str, str]) -> None:
    """Random intents, alphas, noise and lags: the same model, alpha (fitted or not) and
    Theta* within 0.05 of its half-width whichever solver fits."""
    rng = np.random.default_rng(100 + seed)
    intent = {"cx": -0.46 + rng.uniform(-0.03, 0.03), "cy": 0.04 + rng.uniform(-0.03, 0.03),
              "a": rng.uniform(0.09, 0.15), "b": rng.uniform(0.05, 0.09),
              "phi": rng.uniform(-0.8, 0.8)}
    if seed % 4 == 1:  # an intent the robot already nearly has: alpha is not identifiable
        intent = {"cx": -0.5 + rng.uniform(-0.002, 0.002), "cy": rng.uniform(-0.002, 0.002),
                  "a": 0.1, "b": 0.1, "phi": 0.0}
    case = truthgen.polishing_case(intent=intent, duration=14.0, rate=100.0,
                                   interactions=[(1.0, 13.0)], epsilon=1.5, window=5.0,
                                   samples=10, dt=0.05, alpha=float(rng.uniform(0.3, 0.9)),
                                   noise_std=float(rng.uniform(0.001, 0.005)),
                                   lag_tau=0.05 if seed % 3 == 0 else 0.0, seed=seed)
    s = (case.t >= 1.0) & (case.t <= 13.0)
    out = {}
    for name in ("scipy", "lm"):
        solver["name"] = name
        out[name] = est.estimate_theta_star(
            TASK, TASK.parameters, case.x[s], case.xdot[s], case.theta[s],
            np.zeros(int(s.sum()), dtype=np.int64), case.theta[s][-1], t=case.t[s])
    ref, got = out["scipy"], out["lm"]
    assert got.model == ref.model
    assert got.alpha_fitted == ref.alpha_fitted
    # an ellipse as (a, b, phi) or (b, a, phi + pi/2) is the same field: on a near-circle
    # (phi not identifiable) either solver may stop at either; compared in canonical form
    def swapped(theta: np.ndarray) -> bool:
        return bool(TASK.canonical(theta)[2] != theta[2])

    ref_order = [0, 1, 3, 2, 4] if swapped(ref.theta_star) else [0, 1, 2, 3, 4]
    order = ([0, 1, 3, 2, 4] if swapped(got.theta_star) != swapped(ref.theta_star)
             else [0, 1, 2, 3, 4])
    assert np.all(np.abs(TASK.canonical(got.theta_star) - TASK.canonical(ref.theta_star))
                  <= 0.05 * ref.theta_star_ci[ref_order])
    np.testing.assert_allclose(got.theta_star_ci[order], ref.theta_star_ci, rtol=0.02)
    if ref.alpha_fitted:
        assert abs(got.alpha - ref.alpha) <= 0.05 * ref.alpha_ci
