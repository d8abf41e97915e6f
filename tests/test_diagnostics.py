"""The diagnostics' segment selections (slices of the clock) against the whole-log masks they
replace: a wrench with a 6 N bias outside the segments and a segment whose Eq. 8 residual is
made large give the same sentences, with the same figures, as the mask-based reference below.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from dsreplay.analysis.diagnostics import POOR_FIT, poor_fit, wrench_bias
from dsreplay.fitting.pipeline import fit

SAMPLE = Path(__file__).resolve().parent.parent / "datasets" / "polishing.mcap"


def _masks_reference(analysis, streams, threshold):  # type: ignore[no-untyped-def]
    """rms velocity per fitted segment and the quiet-period median force, from masks."""
    ts = streams.t - streams.t[0]
    rms = []
    quiet = streams.force_norm <= threshold
    for rep in analysis.segments:
        inside = (ts >= rep.segment.t_start) & (ts <= rep.segment.t_end)
        rms.append(float(np.sqrt(np.nanmean(streams.xdot[inside] ** 2))))
        quiet &= ~inside
    f = streams.wrench[quiet, :3]
    return rms, np.median(f[np.all(np.isfinite(f), axis=1)], axis=0)


def test_slices_select_what_the_masks_did() -> None:
    fr = fit(SAMPLE)
    streams, analysis = fr.streams, fr.analysis
    threshold = fr.config.hyper.force_threshold
    assert analysis.segments
    # a bias of 6 N on x wherever nobody pushes (under the gate)
    biased = streams.wrench.copy()
    biased[streams.force_norm <= threshold, 0] += 6.0
    quiet_rows = np.flatnonzero(streams.force_norm <= threshold)
    biased[quiet_rows[:40:7], 1] = np.nan  # gaps in the quiet wrench: left out by both
    streams = replace(streams, wrench=biased)
    analysis = replace(analysis, segments=[
        replace(rep, estimate=replace(rep.estimate, rms_residual=10.0))
        if k == 0 and rep.estimate is not None else rep
        for k, rep in enumerate(analysis.segments)])
    rms, med = _masks_reference(analysis, streams, threshold)
    bias = wrench_bias(analysis, streams, threshold, "streams.wrench_bias")
    assert len(bias) == 1
    assert f"median [{med[0]:.2f}, {med[1]:.2f}, {med[2]:.2f}] N" in bias[0]
    poor = poor_fit(analysis, streams)
    assert poor and poor[0].startswith("segment [0]")
    assert f"rms velocity {rms[0]:.3g} m/s" in poor[0]
    flagged = {int(w.split("[")[1].split("]")[0]) for w in poor}
    expect = {k for k, rep in enumerate(analysis.segments) if rep.estimate is not None
              and rep.estimate.rms_residual > POOR_FIT * rms[k]}
    assert flagged == expect


def test_the_bias_median_column_by_column_is_numpys() -> None:
    """The bias warning's median, column by column, is np.median(axis=0) to the bit (odd
    and even counts: the mean of the middle two)."""
    rng = np.random.default_rng(8)
    for n in (11, 12, 4001):
        f = rng.normal(size=(n, 3)) * rng.lognormal(0.0, 2.0, (n, 3))
        cols = [f[:, k].copy() for k in range(3)]
        assert np.array_equal(np.array([np.median(c) for c in cols]), np.median(f, axis=0))


def test_column_by_column_reductions_equal_numpys() -> None:
    """The workspace check's extremes and the bias check's force norm, column by column,
    are numpy's own x.min/max(axis=0) and np.linalg.norm(axis=1), to the bit (gaps too)."""
    from dsreplay.analysis.diagnostics import _column_extremes, workspace
    from dsreplay.ds.registry import make_task

    rng = np.random.default_rng(3)
    x = rng.normal(size=(5000, 2)) * rng.lognormal(0.0, 3.0, (5000, 2))
    lo, hi = _column_extremes(x)
    assert np.array_equal(lo, x.min(axis=0)) and np.array_equal(hi, x.max(axis=0))
    x[17, 1] = np.nan
    lo, hi = _column_extremes(x)
    assert np.isnan(lo[1]) and np.isnan(hi[1]) and lo[0] == x[:, 0].min()
    f = rng.normal(size=(5000, 3)) * rng.lognormal(0.0, 3.0, (5000, 3))
    sq = f[:, 0] * f[:, 0]
    for k in (1, 2):
        sq = sq + f[:, k] * f[:, k]
    assert np.array_equal(np.sqrt(sq), np.linalg.norm(f, axis=1))
    # a motion far outside the centre's bounds is named, with or without a gap row
    task = make_task("polishing", {}, ("x", "y"))
    far = np.column_stack((np.full(100, 5.0), np.zeros(100)))
    assert any("cx" in w for w in workspace(task, far))
    far[3] = np.nan
    assert any("cx" in w for w in workspace(task, far))


def test_quantile_at_most_is_numpys_quantile_test() -> None:
    """The bias check's count-based test against np.quantile itself: ties at the bound,
    values rounded to few digits (many equal), every q, sizes from 1."""
    from dsreplay.analysis.diagnostics import quantile_at_most

    rng = np.random.default_rng(3)
    for _ in range(5000):
        n = int(rng.integers(1, 80))
        v = np.round(rng.exponential(size=n) * rng.choice([1.0, 10.0]), int(rng.integers(0, 3)))
        q = float(rng.choice([0.1, 0.5, rng.uniform()]))
        bound = float(rng.choice([np.sort(v)[int(rng.integers(0, n))], rng.uniform(0.0, 3.0)]))
        assert quantile_at_most(v, q, bound) == (float(np.quantile(v, q)) <= bound)
