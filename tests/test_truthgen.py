"""The independent generator (tests/truthgen.py) against dsreplay: two implementations of
the polishing DS and of Eqs. 4-7 must agree on the generator's own log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from truthgen import NAMES, field_polishing, polishing_case, write_case

from dsreplay.adaptation.replay import replay
from dsreplay.fitting.config import resolve
from dsreplay.streams.load import StreamConfig, load_streams

INTENT = {"cx": -0.45, "cy": 0.05, "a": 0.12, "b": 0.08, "phi": 0.3}


def _replay_log(path: Path, config: dict):  # type: ignore[no-untyped-def]
    streams, _ = load_streams(path, StreamConfig(pose="/lwr/ee_pose", twist="/lwr/ee_twist",
                                                 wrench="/lwr/ft_sensor", axes=("x", "y")))
    cfg = resolve([config], None, None)
    task = cfg.build_task(("x", "y"))
    return task, replay(task, streams, cfg.hyper, task.parameters, engine="reference")


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_law_agrees_with_replay_on_its_log(tmp_path: Path, fmt: str) -> None:
    case = polishing_case(intent=INTENT, duration=12.0, interactions=[(2.0, 10.0)],
                          epsilon=1.0, window=1.0, samples=5, dt=0.05, noise_std=0.002,
                          seed=3)
    assert case.gate.sum() > 100  # the human really pushed above the gate
    moved = np.abs(case.theta_updates[-1] - case.theta0).max()
    assert moved > 0.005  # and Theta really adapted
    path = write_case(case, tmp_path / ("c.mcap" if fmt == "mcap" else "c.bag"), fmt)
    _, r = _replay_log(path, case.config())
    assert np.allclose(r.t, case.t_updates, atol=1e-9)
    np.testing.assert_allclose(r.theta, case.theta_updates, rtol=0, atol=1e-10)
    np.testing.assert_allclose(r.cost, case.cost, rtol=1e-9, atol=1e-14)
    np.testing.assert_array_equal(r.gate, case.gate)


def test_field_agrees_with_dsreplay() -> None:
    from dsreplay.ds.polishing import PolishingDS

    rng = np.random.default_rng(0)
    x = rng.uniform([-0.8, -0.3], [-0.2, 0.3], (500, 2))
    th = rng.uniform([-0.7, -0.2, 0.04, 0.04, -1.5], [-0.3, 0.2, 0.2, 0.2, 1.5], (500, 5))
    np.testing.assert_allclose(field_polishing(x, th), PolishingDS()(x, th), atol=1e-14)


def test_eq8_holds_on_the_log() -> None:
    case = polishing_case(intent=INTENT, duration=6.0, interactions=[(1.0, 5.0)],
                          epsilon=1.0, window=1.0, samples=5, dt=0.05, alpha=0.6)
    inside = (case.t >= 1.0) & (case.t <= 5.0)
    model = 0.4 * field_polishing(case.x, case.theta) + 0.6 * field_polishing(
        case.x, case.intent[None, :])
    np.testing.assert_allclose(case.xdot[inside], model[inside], atol=1e-15)
    np.testing.assert_allclose(case.xdot[~inside], field_polishing(case.x, case.theta)[~inside],
                               atol=1e-15)
    assert np.all(np.linalg.norm(case.force[inside], axis=1) > 10.0)
    assert np.all(np.linalg.norm(case.force[~inside], axis=1) < 10.0)
    assert case.truth["segments"][0]["expressed"] == list(NAMES)


def test_no_adapt_and_hold() -> None:
    case = polishing_case(intent=INTENT, duration=4.0, interactions=[(1.0, 3.0)],
                          holds=[(2.0, 3.0)], epsilon=1.0, window=1.0, samples=5, dt=0.05,
                          adapt=False)
    assert np.all(case.theta == case.theta0)
    held = (case.t > 2.0) & (case.t <= 3.0)
    assert np.all(case.xdot[held] == 0.0)
    assert np.ptp(case.x[held], axis=0).max() == 0.0
