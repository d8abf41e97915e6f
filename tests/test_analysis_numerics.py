"""The analysis' numerical building blocks against truths of their own: the Savitzky-Golay
filter against the calculus of polynomials (a least-squares polynomial of degree >= d through
a polynomial of degree d is that polynomial, at the edges too) and against scipy.signal; the
batched DS calls against one call per Theta; the chi^2 and t quantiles against printed tables;
and the import of dsreplay.analysis without scipy's heavy subpackages.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from dsreplay.analysis.estimate import _Fit, acceleration, chi2_quantile, velocity_batch
from dsreplay.ds.base import DynamicalSystem, single_mode_task
from dsreplay.ds.params import Parameters
from dsreplay.ds.registry import make_task


@pytest.mark.parametrize("order", [2, 4])
def test_savgol_is_exact_on_polynomials(order: int) -> None:
    """xdot a polynomial of degree ``order`` in t: the smoothing returns it and the derivative
    its derivative at every sample, the first and last half window included."""
    dt, n = 0.002, 1200
    t = np.arange(n) * dt
    c = np.array([[0.3, -1.0, 2.0, 0.5, -0.7], [-0.1, 0.4, -3.0, 1.2, 0.2]])[:, :order + 1]
    xdot = np.stack([np.polynomial.polynomial.polyval(t, ci) for ci in c], axis=1)
    dxdot = np.stack([np.polynomial.polynomial.polyval(
        t, np.polynomial.polynomial.polyder(ci)) for ci in c], axis=1)
    smooth = acceleration(xdot, dt, 0.3, deriv=0, order=order)
    np.testing.assert_allclose(smooth, xdot, rtol=0, atol=1e-12 * np.abs(xdot).max())
    if order == 2:
        acc = acceleration(xdot, dt, 0.3, deriv=1, order=order)
        np.testing.assert_allclose(acc, dxdot, rtol=0, atol=1e-9 * np.abs(dxdot).max())


def test_savgol_matches_scipy_and_at_selects_samples() -> None:
    """Quadratic smoothing and derivative as scipy.signal.savgol_filter (mode "interp") on
    noise; ``at`` gives the full result's samples, each from its own window."""
    from scipy.signal import savgol_filter

    rng = np.random.default_rng(3)
    dt = 0.002
    for n in (9, 151, 152, 3001):
        xdot = np.cumsum(rng.normal(size=(n, 2)), axis=0)
        w = min(151, n if n % 2 else n - 1)
        for deriv in (0, 1):
            ref = savgol_filter(xdot, w, 2, deriv=deriv, delta=dt, axis=0)
            got = acceleration(xdot, dt, 0.3, deriv=deriv)
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11 * np.abs(ref).max())
            at = np.arange(0, n, 7)
            np.testing.assert_array_equal(acceleration(xdot, dt, 0.3, deriv=deriv, at=at),
                                          got[at])


def test_velocity_batch_equals_one_call_per_theta() -> None:
    """The forward differences' DS calls in one: bitwise the per-Theta calls, for the polishing
    DS, a multi-mode pick-and-place task and a user DS (called per row)."""
    rng = np.random.default_rng(5)
    polish = make_task("polishing", {}, ("x", "y"))
    pick = make_task("pickplace", {}, ("x", "y", "z"))

    class Swirl(DynamicalSystem):  # a user DS that does not broadcast over Theta's rows
        name = "swirl"
        param_names = ("k",)
        dim = 2

        def __call__(self, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
            k = float(np.asarray(theta).reshape(-1)[0])
            return np.stack((-k * x[..., 1], k * x[..., 0]), axis=-1)

    params = Parameters(("k",), np.array([1.0]), np.array([0.1]), np.array([5.0]),
                        np.array([True]))
    swirl = single_mode_task("swirl", Swirl(), params, ("x", "y"))
    for task, modes in ((polish, np.zeros(400, dtype=np.int64)),
                        (pick, rng.integers(0, len(pick.modes), 400)),
                        (swirl, np.zeros(400, dtype=np.int64))):
        p = task.parameters
        lo = np.where(np.isfinite(p.lower), p.lower, -1.0)
        hi = np.where(np.isfinite(p.upper), p.upper, 1.0)
        thetas = lo + (hi - lo) * rng.uniform(0.2, 0.8, (4, p.p))
        x = rng.normal(-0.4, 0.1, (400, task.dim))
        got = velocity_batch(task, x, thetas, modes)
        ref = np.stack([task.velocity_modes(x, th, modes) for th in thetas])
        assert got.shape == ref.shape
        np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("compiled", [False, True])
def test_sliding_and_worst_window_pe_equal_the_plain_gathers(compiled: bool,
                                                             monkeypatch: pytest.MonkeyPatch
                                                             ) -> None:
    """Eq. 13's windows from slices of the cumulative sums (no copy of the information
    matrices): bitwise the plain gathers (c[hi] - c[lo]) / (hi - lo) over a copy of the
    chosen blocks and numpy's eigenvalues (the reference path), or those to rounding (the
    compiled eigenvalues: within 1e-12 of the largest), for logs shorter and longer than the
    window and parameter subsets; the worst window's Gram is the smallest lambda_min's,
    bitwise, on both paths."""
    import numba  # noqa: F401  (the suite's JIT path: the kernel costs no start-up then)

    from dsreplay.analysis import pe
    from dsreplay.analysis.pe import sliding_pe, worst_window

    monkeypatch.setitem(pe.EIGEN, "compiled", compiled)
    assert pe._compiled_eigen() == compiled

    def same(got: np.ndarray, want: np.ndarray, top: np.ndarray) -> None:
        if compiled:
            assert np.all(np.abs(got - want) <= 1e-12 * np.abs(top))
        else:
            np.testing.assert_array_equal(got, want)

    rng = np.random.default_rng(3)
    for u, cols, window in ((0, np.arange(5), 1.0), (3, np.arange(5), 2.0),
                            (39, np.array([0, 2, 4]), 2.0), (41, np.arange(5), 2.0),
                            (300, np.array([3, 1]), 0.7), (300, np.arange(5), 100.0)):
        a = rng.normal(size=(u, 5, 2))
        info = a @ np.swapaxes(a, 1, 2)
        t = np.arange(u) * 0.05
        got = sliding_pe(t, info, cols, window)
        sub = info[:, cols][:, :, cols]
        c = np.concatenate([np.zeros((1, cols.size, cols.size)), np.cumsum(sub, axis=0)])
        lag = max(1, round(window / 0.05))
        hi = np.arange(1, u + 1)
        lo = np.maximum(0, hi - lag)
        g = (c[hi] - c[lo]) / (hi - lo)[:, None, None]
        w = np.linalg.eigvalsh(0.5 * (g + np.swapaxes(g, 1, 2)))
        top = w[:, -1] if u else np.zeros(0)
        same(got["min_eigenvalue"], w[:, 0] if u else np.zeros(0), top)
        same(got["max_eigenvalue"], top, top)
        np.testing.assert_array_equal(got["rank"], np.sum(w > 1e-2 * np.maximum(
            top, 0.0)[:, None], axis=1) * (top > 0) if u else np.zeros(0))
        if u < 3:
            continue
        i0 = u // 4
        ww = worst_window(t, info, cols, float(t[i0]), float(t[-1]), window, ordered=True)
        assert ww is not None
        n = u - i0
        k = int(min(n, lag))
        cs = np.concatenate([np.zeros((1, cols.size, cols.size)),
                             np.cumsum(sub[i0:], axis=0)])
        gs = (cs[np.arange(n - k + 1) + k] - cs[:n - k + 1]) / k
        gs = 0.5 * (gs + np.swapaxes(gs, 1, 2))
        best = int(np.argmin(np.linalg.eigvalsh(gs)[:, 0]))
        np.testing.assert_array_equal(ww.gram, gs[best])
        assert ww.t_start == t[i0 + best] and ww.windows == n - k + 1


def test_compiled_window_eigenvalues_are_numpys() -> None:
    """:func:`dsreplay.ds._compiled.gram_eigvalsh` (Householder + implicit QL) against
    numpy.linalg.eigvalsh (LAPACK's dsyevd) on the symmetric part of the windows' matrices:
    within 1e-12 of the largest eigenvalue, for 1 to 17 parameters, rank-deficient and zero
    windows (exact zeros stay zeros), asymmetric sums, a range of 1e12 between the
    eigenvalues, magnitudes near over- and underflow; windows with a NaN go to numpy (which
    raises, as on the reference path)."""
    from dsreplay.analysis.pe import _cumulative, _symmetric, window_eigvalsh

    rng = np.random.default_rng(11)
    for q, rows, scale in ((1, 2, 1.0), (2, 1, 1.0), (3, 2, 1.0), (5, 2, 1.0), (5, 7, 1e150),
                           (5, 7, 1e-150), (9, 3, 1.0), (17, 20, 1.0)):
        u = 400
        a = rng.normal(size=(u, rows, q)) * np.logspace(0, -6, q)  # a 1e12 range in G
        info = np.einsum("tki,tkj->tij", a, a) * scale
        info[:40] = 0.0  # windows of nothing
        info[200] += 1e-9 * scale * rng.normal(size=(q, q))  # not exactly symmetric
        c = _cumulative(info, np.arange(q))
        hi = np.arange(1, u + 1)
        lo = np.maximum(0, hi - 25)
        div = (hi - lo).astype(np.float64)
        got = window_eigvalsh(c, lo, hi, div)
        g = (c[hi] - c[lo]) / div[:, None, None]
        want = np.linalg.eigvalsh(_symmetric(g))
        top = np.max(np.abs(want), axis=1, keepdims=True)
        assert np.all(np.abs(got - want) <= 1e-12 * top), q
        assert np.all(np.diff(got, axis=1) >= 0)
        np.testing.assert_array_equal(got[:40], 0.0)
    c[300, 0, 0] = np.nan  # the windows over update 300 go to numpy, which refuses them
    g = (c[hi] - c[lo]) / div[:, None, None]
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.eigvalsh(_symmetric(g))
    with pytest.raises(np.linalg.LinAlgError):
        window_eigvalsh(c, lo, hi, div)


def test_quantiles_match_the_tables() -> None:
    """chi^2 (0.95) and Student t (0.975) quantiles as printed in the statistical tables."""
    table = {1: 3.841459, 2: 5.991465, 4: 9.487729, 8: 15.507313}
    for df, q in table.items():
        assert chi2_quantile(0.95, df) == pytest.approx(q, abs=1e-6)
    fit = _Fit(np.zeros(1), np.zeros(12), np.zeros((12, 1)), True, "", np.eye(1) * 4.0,
               np.eye(1) * 4.0, 0, False, False, 1.0, 1)
    # n = 12 residuals, m = 1, var ratio 1: 11 degrees of freedom, t_0.975(11) = 2.200985
    assert fit.half()[0] == pytest.approx(2.0 * 2.200985, abs=1e-5)


def test_importing_the_analysis_leaves_scipy_heavy_parts_out() -> None:
    """scipy.optimize (0.3 s), scipy.stats (0.7 s) and scipy.signal (0.6 s) are not imported
    with dsreplay.analysis: a fit imports scipy.optimize when it runs."""
    code = ("import sys, dsreplay.analysis; "
            "print(sorted(m for m in ('scipy.optimize', 'scipy.stats', 'scipy.signal') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]", f"importing dsreplay.analysis imported {out}"


def test_compiled_ljung_box_sums_are_numpys_to_the_bit(monkeypatch: pytest.MonkeyPatch
                                                       ) -> None:
    """The Ljung-Box sums compiled (ds._compiled.ljung_box_sum) give numpy's numbers exactly:
    2 and 3 columns (one column stays on numpy, which sums it pairwise), white and correlated
    residuals, a constant column, 1 to 20 lags."""
    import numba  # noqa: F401  (the suite's JIT path: the kernel costs no start-up then)

    from dsreplay.analysis import estimate

    rng = np.random.default_rng(21)
    cases = [rng.normal(size=(1749, 2)), np.cumsum(rng.normal(size=(600, 3)), axis=0),
             rng.normal(size=(50, 1)) * 1e-7, np.column_stack((rng.normal(size=300),
                                                               np.full(300, 2.0)))]
    for r in cases:
        for lags in (1, 5, 20):
            monkeypatch.setitem(estimate.LJUNG_BOX, "compiled", False)
            ref = estimate.ljung_box(r, lags)
            monkeypatch.setitem(estimate.LJUNG_BOX, "compiled", True)
            assert estimate.ljung_box(r, lags) == ref


def test_compiled_difference_columns_are_numpys_to_the_bit(monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    """The Jacobian's forward-difference columns of the polishing DS by one compiled loop
    (ds._compiled.polishing_differences) are numpy's on velocity_batch's calls, bit for bit:
    into a column block of a wider matrix, degenerate points, another DS's constants."""
    import numba  # noqa: F401

    from dsreplay.analysis import estimate
    from dsreplay.ds.polishing import PolishingDS

    rng = np.random.default_rng(22)
    for task in (make_task("polishing", {}, ("x", "y")),
                 single_mode_task("polishing", PolishingDS(omega=2, velocity_limit=0.1),
                                  make_task("polishing", {}, ("x", "y")).parameters,
                                  ("x", "y"))):
        x = rng.normal(-0.45, 0.1, (900, 2))
        theta = np.array([-0.45, 0.03, 0.12, 0.08, 0.4])
        x[7] = theta[:2]  # at the centre (r floored)
        f0 = task.velocity_modes(x, theta, np.zeros(900, dtype=np.int64))
        dz = 1.5e-8 * np.maximum(1.0, rng.uniform(0.0, 2.0, 5))
        moved = np.tile(theta, (5, 1))
        moved[np.arange(5), np.arange(5)] += dz * rng.uniform(0.1, 1.0, 5)
        modes = np.zeros(900, dtype=np.int64)
        for scale in (1.0, np.float64(0.37)):
            outs = []
            for compiled in (False, True):
                monkeypatch.setitem(estimate.DIFFERENCES, "compiled", compiled)
                out = np.full((1800, 8), np.nan)
                estimate.difference_columns(task, x, moved, modes, f0, scale, dz, out[:, 1:6])
                outs.append(out)
            np.testing.assert_array_equal(outs[1], outs[0])
            assert np.isnan(outs[1][:, [0, 6, 7]]).all()


@pytest.mark.parametrize("lag_tau", [0.0, 0.08])
def test_compiled_paths_give_the_reference_estimate_to_the_bit(
        lag_tau: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """The batch estimate with its compiled paths (the polishing DS at one parameter set,
    the difference columns, the Ljung-Box sums) and with numpy's (the reference) on a
    tests/truthgen.py log: Eq. 8, its lag model and the force model (a wrench given),
    identical to the bit."""
    import numba  # noqa: F401
    import truthgen

    from dsreplay.analysis import estimate
    from dsreplay.ds import polishing

    task = make_task("polishing", {}, ("x", "y"))
    case = truthgen.polishing_case(
        intent={"cx": -0.46, "cy": 0.04, "a": 0.14, "b": 0.07, "phi": 0.4}, duration=12.0,
        rate=200.0, interactions=[(1.0, 11.0)], epsilon=1.5, window=5.0, samples=10,
        dt=0.05, alpha=0.6, noise_std=0.003, lag_tau=lag_tau, seed=3)
    s = (case.t >= 1.0) & (case.t <= 11.0)
    n = int(s.sum())
    wrench = 300.0 * (case.xdot[s] - case.x[s] * 0.0) + np.random.default_rng(4).normal(
        0.0, 0.5, (n, 2))
    got = []
    for compiled in (False, True):
        monkeypatch.setitem(estimate.DIFFERENCES, "compiled", compiled)
        monkeypatch.setitem(estimate.LJUNG_BOX, "compiled", compiled)
        monkeypatch.setattr(polishing, "_one_set", polishing._one_set if compiled else (
            lambda x, theta: False))
        got.append([estimate.estimate_theta_star(
            task, task.parameters, case.x[s], case.xdot[s], case.theta[s],
            np.zeros(n, dtype=np.int64), case.theta[s][-1], t=case.t[s], wrench=w, model=m)
            for m, w in (("auto", None), ("eq8-lag", None), ("force", wrench))])
    for ref, est in zip(got[0], got[1], strict=True):
        assert json.dumps(est.as_dict()) == json.dumps(ref.as_dict())
        for name in ("theta_star", "theta_star_ci", "theta_star_ci_iid", "drift"):
            np.testing.assert_array_equal(getattr(est, name), getattr(ref, name))
