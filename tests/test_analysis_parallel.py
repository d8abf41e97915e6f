"""The segments' batch estimates in forked workers equal the serial ones exactly."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dsreplay.analysis.analyze import AnalysisConfig, analyze
from dsreplay.analysis.segments import Segment
from dsreplay.errors import ConfigError
from dsreplay.fitting.pipeline import fit

SAMPLE = Path(__file__).resolve().parent.parent / "datasets" / "polishing.mcap"


def test_workers_give_identical_estimates() -> None:
    fr = fit(SAMPLE)
    cfg = fr.config.analysis
    segs = [Segment(5.0, 18.0), Segment(18.5, 31.0), Segment(31.5, 44.5)]
    serial = analyze(fr.task, fr.streams, fr.replay, replace(cfg, workers=1), segments=segs)
    forked = analyze(fr.task, fr.streams, fr.replay, replace(cfg, workers=2), segments=segs)
    assert len(serial.segments) == 3
    n_est = 0
    for a, b in zip(serial.segments, forked.segments, strict=True):
        assert (a.estimate is None) == (b.estimate is None)
        if a.estimate is not None and b.estimate is not None:
            n_est += 1
            np.testing.assert_array_equal(a.estimate.theta_star, b.estimate.theta_star)
            np.testing.assert_array_equal(a.estimate.theta_star_ci, b.estimate.theta_star_ci)
            assert a.estimate.rms_residual == b.estimate.rms_residual
        assert a.convergence == b.convergence or repr(a.convergence) == repr(b.convergence)
    assert n_est >= 2


def test_workers_must_be_a_small_integer() -> None:
    with pytest.raises(ConfigError, match=r"analysis\.workers"):
        AnalysisConfig(workers=-1)
    with pytest.raises(ConfigError, match=r"analysis\.workers"):
        AnalysisConfig(workers=True)
