"""The batch estimate's shortcuts against their reference paths.

- alpha's pretest (:data:`dsreplay.analysis.estimate.ALPHA_PRETEST`): alpha fixed first and
  fitted jointly only where one Gauss-Newton step from there says its interval may be narrow
  enough to keep, against the reference (alpha always fitted jointly first, then fixed where
  its interval is too wide). Where the reference keeps alpha, the same estimate, bit for bit;
  where it does not, the same verdict (alpha not identifiable) and Theta* within 0.05 of its
  half-width, both covering the intent of tests/truthgen.py (its own DS, Eq. 8 human and law).
- :func:`dsreplay.analysis.estimate.savgol_at` reads evenly spaced windows through a strided
  view: the same numbers as the gathered copy (the reference, ``GATHER["on"]``).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import truthgen

from dsreplay.analysis import estimate as est
from dsreplay.ds.registry import make_task

TASK = make_task("polishing", {}, ("x", "y"))


@pytest.fixture
def pretest() -> Iterator[dict[str, float | None]]:
    before = dict(est.ALPHA_PRETEST)
    yield est.ALPHA_PRETEST
    est.ALPHA_PRETEST.clear()
    est.ALPHA_PRETEST.update(before)


def _fit(case: truthgen.Case, solves: list[int]) -> est.BatchEstimate:
    """The estimate over the case's interaction, ``solves`` counting the solver's runs."""
    s = (case.t >= 1.0) & (case.t <= case.t[-1] - 1.0)
    return est.estimate_theta_star(TASK, TASK.parameters, case.x[s], case.xdot[s],
                                   case.theta[s], np.zeros(int(s.sum()), dtype=np.int64),
                                   case.theta[s][-1], t=case.t[s])


@pytest.fixture
def solves(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The number of the solver's runs so far (the real solver, counted)."""
    calls = [0]
    real = est.bounded_lm

    def counted(*args: Any, **kw: Any) -> Any:
        calls[0] += 1
        return real(*args, **kw)

    monkeypatch.setattr(est, "bounded_lm", counted)
    return calls


def _case(seed: int, identifiable: bool) -> truthgen.Case:
    rng = np.random.default_rng(500 + seed)
    if identifiable:  # an intent away from the robot's start: the blend shows alpha
        intent = {"cx": -0.46 + rng.uniform(-0.03, 0.03), "cy": 0.04 + rng.uniform(-0.03, 0.03),
                  "a": rng.uniform(0.09, 0.15), "b": rng.uniform(0.05, 0.09),
                  "phi": rng.uniform(-0.8, 0.8)}
    else:  # the robot starts with the intent: f(x; Theta*) - f(x; Theta_r) ~ 0, no alpha
        intent = {"cx": -0.48 + rng.uniform(-0.03, 0.03), "cy": 0.03 + rng.uniform(-0.03, 0.03),
                  "a": rng.uniform(0.11, 0.15), "b": rng.uniform(0.05, 0.08),
                  "phi": rng.uniform(-0.8, 0.8)}
    return truthgen.polishing_case(intent=intent, theta0=None if identifiable else intent,
                                   duration=16.0, rate=100.0,
                                   interactions=[(1.0, 15.0)],
                                   epsilon=1.5 if identifiable else 0.01, window=5.0,
                                   samples=10, dt=0.05, alpha=float(rng.uniform(0.3, 0.9)),
                                   noise_std=float(rng.uniform(0.001, 0.005)) if identifiable
                                   else 0.02,
                                   lag_tau=0.05 if seed % 3 == 0 else 0.0, seed=seed)


@pytest.mark.parametrize("fixed_first", [False, True])
@pytest.mark.parametrize("seed", range(6))
def test_pretest_keeps_an_identifiable_alpha_bit_for_bit(
        seed: int, fixed_first: bool, pretest: dict[str, float | None], solves: list[int],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The robot's Theta moves in these segments: the joint fit comes first as on the
    reference path; with ``fixed_first`` (ALPHA_MOVED = inf) the fit with alpha fixed comes
    first, the pretest lets the joint fit run, and it is the same fit."""
    if fixed_first:
        monkeypatch.setattr(est, "ALPHA_MOVED", float("inf"))
    case = _case(seed, identifiable=True)
    pretest["factor"] = None
    ref = _fit(case, solves)
    runs = solves[0]
    pretest["factor"] = 3.0
    got = _fit(case, solves)
    assert solves[0] - runs == runs + (1 if fixed_first else 0)  # one more: alpha fixed
    assert ref.alpha_fitted and got.alpha_fitted
    assert abs(ref.alpha - case.alpha) <= max(ref.alpha_ci, 0.02)
    for key in ("theta_star", "theta_star_ci", "theta_star_ci_iid"):
        assert np.array_equal(getattr(got, key), getattr(ref, key), equal_nan=True), key
    assert (got.alpha, got.alpha_ci, got.model, got.lag_wald) == (
        ref.alpha, ref.alpha_ci, ref.model, ref.lag_wald)


@pytest.mark.parametrize("seed", range(6))
def test_pretest_skips_an_unidentifiable_alpha(
        seed: int, pretest: dict[str, float | None], solves: list[int]) -> None:
    case = _case(seed, identifiable=False)
    pretest["factor"] = None
    ref = _fit(case, solves)
    runs = solves[0]
    pretest["factor"] = 3.0
    got = _fit(case, solves)
    assert not ref.alpha_fitted and not got.alpha_fitted
    assert "alpha not identifiable" in got.message and got.alpha == ref.alpha == 1.0
    assert got.model == ref.model
    assert solves[0] - runs < runs  # the joint fit was not run
    ci = ref.theta_star_ci
    assert np.all(np.abs(got.theta_star - ref.theta_star)[:2] <= 0.05 * ci[:2])
    # the centre of the intent (truthgen's) within two half-widths of both (a human with
    # 2 cm/s of velocity noise)
    for e in (ref, got):
        assert np.all(np.abs(e.theta_star[:2] - case.intent[:2]) <= 2 * e.theta_star_ci[:2])


def test_alpha_pretest_is_on_by_default() -> None:
    assert est.ALPHA_PRETEST["factor"] == 3.0


@pytest.mark.parametrize(("n", "stride", "window"), [(3000, 2, 0.3), (12000, 6, 0.3),
                                                     (999, 1, 0.05), (400, 7, 1.0),
                                                     (20, 3, 0.3)])
def test_savgol_view_equals_the_gather(n: int, stride: int, window: float) -> None:
    rng = np.random.default_rng(n)
    xdot = np.cumsum(rng.normal(size=(n, 3)), axis=0) * 1e-3
    at = np.arange(0, n, stride)
    filters = ((1, 2), (0, 2), (0, 4))
    try:
        est.GATHER["on"] = True
        ref = est.savgol_at(xdot, 0.002, window, filters, at)
        ref_all = est.savgol_at(xdot, 0.002, window, filters)
    finally:
        est.GATHER["on"] = False
    got = est.savgol_at(xdot, 0.002, window, filters, at)
    got_all = est.savgol_at(xdot, 0.002, window, filters)
    for a, b in zip(ref + ref_all, got + got_all, strict=True):
        assert np.array_equal(a, b)
