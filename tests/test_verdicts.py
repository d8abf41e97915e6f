"""Verdicts against what Theta(t) really did, on logs of the independent generator
(tests/truthgen.py: its own DS, Eq. 8 human and law), through ``dsreplay.fitting.fit``.

Each case writes a log whose embedded config is the generator's own law, so the replay
reproduces the generator's Theta(t) (tested in test_truthgen.py); each verdict is checked
against the generator's Theta(t) and intent, never against dsreplay's own numbers alone.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from truthgen import LOWER, NAMES, UPPER, Case, polishing_case, write_case

from dsreplay.fitting.pipeline import fit

THETA0 = {"a": 0.12, "b": 0.08}
INTENT = {"cx": -0.47, "cy": 0.03, "a": 0.13, "b": 0.07, "phi": 0.2}
SPAN = UPPER - LOWER
TOL = 0.02  # analysis.settle_tolerance (normalised)


def _case(tmp_path: Path, name: str, sets: dict[str, Any] | None = None,
          **kw: Any) -> tuple[Case, dict[str, Any]]:
    args: dict[str, Any] = dict(intent=INTENT, theta0=THETA0, duration=32.0,
                                interactions=[(2.0, 30.0)], epsilon=8.0, window=1.0,
                                samples=5, dt=0.05)
    args.update(kw)
    case = polishing_case(**args)
    path = write_case(case, tmp_path / f"{name}.mcap")
    return case, fit(path, sets=sets).results


def _dist_u(theta: np.ndarray, intent: np.ndarray) -> np.ndarray:
    """|theta - intent| per parameter, in the law's normalised units."""
    return np.asarray(np.abs(theta - intent) / SPAN)


def test_converged(tmp_path: Path) -> None:
    case, res = _case(tmp_path, "converged")
    (seg,) = res["segments"]
    # the generator's Theta(t) reached the intent within the tolerance, well before the end
    t_in = 20.0
    assert np.all(_dist_u(case.theta_at(t_in), case.intent) < TOL)
    assert np.all(_dist_u(case.theta_at(30.0), case.intent) < TOL)
    assert seg["convergence"]["status"] == "converged", seg["convergence"]["reason"]
    assert seg["converged"] is True
    assert 0.0 < seg["convergence_time"] < t_in - 2.0
    assert all(p["status"] == "converged" for p in seg["convergence"]["parameters"])
    assert seg["estimate"]["at_bound"] == []
    assert seg["convergence"]["cost_end"] <= 1e-6


def test_stalled_epsilon_too_small(tmp_path: Path) -> None:
    case, res = _case(tmp_path, "stalled", epsilon=0.02)
    (seg,) = res["segments"]
    start = _dist_u(case.theta0, case.intent)
    end = _dist_u(case.theta_at(30.0), case.intent)
    # the generator's Theta barely moved: a, b and phi covered under a third of the way
    assert np.all(end[2:] > 0.66 * start[2:])
    cv = seg["convergence"]
    assert cv["status"] == "stalled" and seg["converged"] is False
    assert seg["convergence_time"] is None
    assert "epsilon = 0.02 is too small" in cv["reason"]
    stalled = {p["name"] for p in cv["parameters"] if p["status"] == "stalled"}
    assert {"a", "b"} <= stalled


def test_still_converging_short_segment(tmp_path: Path) -> None:
    case, res = _case(tmp_path, "converging", duration=10.0, interactions=[(2.0, 8.0)],
                      epsilon=1.5)
    (seg,) = res["segments"]
    start = _dist_u(case.theta0, case.intent)
    end = _dist_u(case.theta_at(8.0), case.intent)
    # the generator's Theta approached the intent fast but had not arrived when the human let go
    assert end.sum() < 0.5 * start.sum()
    assert np.any(end > TOL)
    cv = seg["convergence"]
    assert cv["status"] == "converging" and seg["converged"] is False
    moving = [p for p in cv["parameters"] if p["status"] == "converging"]
    assert moving
    for p in moving:
        i = NAMES.index(p["name"])
        assert p["distance"] == pytest.approx(abs(case.theta_at(8.0)[i] - case.intent[i]),
                                              rel=0.2, abs=1e-3)
        assert p["time_needed_fitted"] is not None or p["time_needed_eq12"] is not None
        assert (p["time_needed_eq12"] or p["time_needed_fitted"]) < 60.0


def test_intent_outside_the_bounds(tmp_path: Path) -> None:
    case, res = _case(tmp_path, "bound", intent={**INTENT, "cx": -0.8})
    (seg,) = res["segments"]
    # the generator's law pushed cx against its lower bound and left it there
    assert case.theta_at(30.0)[0] == pytest.approx(LOWER[0])
    assert "cx" in seg["estimate"]["at_bound"]
    assert seg["theta_star_ci"][0] is None
    assert seg["converged"] is False and seg["convergence"]["status"] != "converged"
    assert "cx on its bound: the intent lies outside [min, max]" in seg["convergence"]["reason"]


def test_still_human_hold(tmp_path: Path) -> None:
    case, res = _case(tmp_path, "hold", holds=[(8.0, 30.0)])
    (seg,) = res["segments"]
    held = (case.t > 8.0) & (case.t <= 30.0)
    assert np.ptp(case.x[held], axis=0).max() == 0.0  # the generator really held still
    pe = seg["pe"]
    # the average over the segment reaches into the motion before the hold and looks fine
    assert pe["average"]["rank"] >= 3
    # Eq. 13 fails: the worst window lies in the hold, where at most m = 2 directions move
    assert pe["satisfied"] is False and pe["rank"] <= 2
    assert pe["worst_window"][0] >= 8.0 and pe["window"] == pytest.approx(1.0)
    assert seg["converged"] is False
    # a human holding still is no Eq. 8 human: the fit says so, naming its residual figure
    assert any("segments[0].estimate.rms_residual" in w for w in res["warnings"])


def test_under_the_gate_explains_itself(tmp_path: Path) -> None:
    case, res = _case(tmp_path, "gate", force=8.0, k_h=0.0)
    assert not case.gate.any()  # the generator's law never adapted
    assert res["segments"] == []
    (w,) = [w for w in res["warnings"] if w.startswith("no interaction segment")]
    assert "adaptation.force_threshold = 10 N" in w
    peak = float(np.linalg.norm(case.force, axis=1).max())
    assert f"largest force seen: {peak:.3g} N" in w


def test_not_adapted(tmp_path: Path) -> None:
    sets = {"task": {"params": {n: {"adapt": False} for n in NAMES}}}
    _, res = _case(tmp_path, "fixed", sets=sets, duration=8.0, interactions=[(2.0, 6.0)])
    (seg,) = res["segments"]
    assert seg["adapted"] == []
    assert seg["convergence"]["status"] == "not adapted"
    assert seg["converged"] is False and seg["convergence_time"] is None
    assert np.allclose(res["theta_final"], res["theta0"])


def test_hyper_parameters_far_from_the_log(tmp_path: Path) -> None:
    _, res = _case(tmp_path, "far", sets={"adaptation": {"epsilon": 0.5}}, duration=6.0,
                   interactions=[(1.0, 5.0)])
    assert any(w.startswith("adaptation.epsilon = 0.5 is far from the log's own 8.0")
               for w in res["warnings"])


def test_workspace_outside_the_bounds(tmp_path: Path) -> None:
    # the robot polishes around cx = -0.5; bounds that exclude it cannot express the motion
    sets = {"task": {"params": {"cx": {"init": -0.25, "min": -0.3, "max": -0.1}}}}
    _, res = _case(tmp_path, "workspace", sets=sets, duration=6.0, interactions=[(1.0, 5.0)])
    assert any("outside task.params.cx = [-0.3, -0.1]" in w for w in res["warnings"])


def test_wrench_bias_is_named(tmp_path: Path) -> None:
    case = polishing_case(intent=INTENT, theta0=THETA0, duration=8.0,
                          interactions=[(2.0, 5.0)], epsilon=8.0, window=1.0, samples=5,
                          dt=0.05)
    biased = replace(case, force=case.force + np.array([3.0, -2.0, -4.0]))
    res = fit(write_case(biased, tmp_path / "bias.mcap")).results
    assert any("streams.wrench_bias" in w for w in res["warnings"])
