"""Shared fixtures: short kinematic interaction logs with a known truth."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from dsreplay.adaptation import Hyperparameters
from dsreplay.ds import make_task
from dsreplay.sim.kinematic import KinematicConfig, KinematicLog, interactions, simulate_kinematic

# the suite runs numba's JIT kernels (tests/test_aot.py and tests/test_startup.py turn the
# kernels compiled ahead of time on where they test them: dsreplay.aot)
os.environ.setdefault("DSREPLAY_AOT", "0")

EXTERNAL = Path(__file__).resolve().parent.parent.parent / "shared" / "external"

POLISH_STAR = (-0.45, 0.08, 0.10, 0.14, 0.5)


def pickplace_star() -> np.ndarray:
    star = make_task("pickplace").parameters.init.copy()
    star[0:3] = [-0.50, -0.10, 0.40]
    star[6:9] = [-0.65, 0.28, 0.42]
    return star


@pytest.fixture(scope="session")
def polishing_log() -> KinematicLog:
    task = make_task("polishing")
    hyper = Hyperparameters(epsilon=1.0)
    cfg = KinematicConfig(duration=70.0, interactions=interactions([(5.0, 65.0)], POLISH_STAR),
                          hyper=hyper, seed=1)
    return simulate_kinematic(task, cfg)


@pytest.fixture(scope="session")
def pickplace_log() -> KinematicLog:
    task = make_task("pickplace")
    hyper = Hyperparameters(epsilon=5.0, samples=1, window=0.0)
    star = pickplace_star()
    its = (interactions([(1.0, 14.0)], star, mode="pick")
           + interactions([(14.0, 30.0)], star, mode="place"))
    cfg = KinematicConfig(duration=40.0, interactions=its, hyper=hyper, seed=2)
    return simulate_kinematic(task, cfg)
