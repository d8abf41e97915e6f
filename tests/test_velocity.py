"""Tests of the velocity layer (dsreplay.velocity) with real numbers.

Reference trajectory: an ellipse (semi-axes 0.10 m x 0.06 m) traversed at a constant 0.1 m/s,
sampled at 500 Hz, position noise 0.5 mm (typical F/T-arm pose noise), 20 s.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise, Q_discrete_white_noise
from hypothesis import given, settings
from hypothesis import strategies as st

from dsreplay.errors import ConfigError, DataError
from dsreplay.streams import Streams
from dsreplay.velocity import (
    VelocityConfig,
    _model,
    estimate_velocity,
    fill_velocity,
    filter_velocity,
    measurement_std_from_differences,
    steady,
)
from dsreplay.velocity.core import MEDIAN_BRACKET_FROM, Sampling, median, run_axis, steady_at

SPEED = 0.1
SIGMA = 5e-4
RATE = 500.0


def ellipse(t: np.ndarray, a: float = 0.10, b: float = 0.06, speed: float = SPEED
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration (N, 3) on an ellipse at constant speed (z = 0.3 m)."""
    th = np.linspace(0.0, 40 * np.pi, 400_001)
    ds = np.hypot(a * np.sin(th), b * np.cos(th))
    s = np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * np.diff(th))])
    theta = np.interp(speed * (t - t[0]), s, th)
    tang = np.stack([-a * np.sin(theta), b * np.cos(theta)], axis=1)
    norm = np.hypot(tang[:, 0], tang[:, 1])
    pos = np.stack([0.5 + a * np.cos(theta), 0.1 + b * np.sin(theta), np.full_like(t, 0.3)], 1)
    vel = np.zeros_like(pos)
    vel[:, :2] = speed * tang / norm[:, None]
    # centripetal acceleration v^2 kappa towards the centre of curvature
    kappa = a * b / norm**3
    nrm = np.stack([-b * np.cos(theta), -a * np.sin(theta)], axis=1)
    nrm /= np.hypot(nrm[:, 0], nrm[:, 1])[:, None]
    acc = np.zeros_like(pos)
    acc[:, :2] = speed**2 * kappa[:, None] * nrm
    return pos, vel, acc


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module")
def noisy_ellipse() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(42)
    t = np.arange(int(20 * RATE)) / RATE
    pos, vel, acc = ellipse(t)
    z = pos + SIGMA * rng.standard_normal(pos.shape)
    return t, z, pos, vel, acc


def test_ellipse_truth_is_consistent() -> None:
    t = np.arange(2000) / RATE
    pos, vel, acc = ellipse(t)
    assert np.allclose(np.linalg.norm(vel, axis=1), SPEED)
    assert np.allclose(np.gradient(pos, t, axis=0)[5:-5], vel[5:-5], atol=1e-6)
    assert np.allclose(np.gradient(vel, t, axis=0)[5:-5], acc[5:-5], atol=1e-5)


# --- accuracy on the known trajectory ----------------------------------------------------


def test_ellipse_cv_smoother_and_filter(noisy_ellipse):
    t, z, _, vel, _ = noisy_ellipse
    sm = estimate_velocity(t, z, VelocityConfig(model="cv", method="smoother"))
    fi = estimate_velocity(t, z, VelocityConfig(model="cv", method="filter"))
    assert sm.path == fi.path == "steady-state"
    e_sm, e_fi = rms(sm.velocity - vel), rms(fi.velocity - vel)
    # measured: smoother 2.7 mm/s, filter 6.9 mm/s (0.5 mm noise at 500 Hz)
    assert e_sm < 4e-3
    assert e_fi < 10e-3
    assert e_sm < 0.6 * e_fi
    # the model's steady-state velocity std (5.4 / 10.6 mm/s; it assumes white acceleration
    # of 1.5 m/s^2, more motion than this ellipse has) orders the two the same way
    assert np.all(sm.velocity_std < 0.6 * fi.velocity_std)
    assert np.all(e_sm < sm.velocity_std) and np.all(e_fi < fi.velocity_std)
    assert sm.acceleration is None
    assert sm.position is not None and rms(sm.position - z) < 1.2 * SIGMA


def test_ellipse_ca(noisy_ellipse):
    t, z, _, vel, acc = noisy_ellipse
    cv = estimate_velocity(t, z, VelocityConfig(model="cv"))
    ca = estimate_velocity(t, z, VelocityConfig(model="ca"))
    assert ca.acceleration is not None and ca.acceleration.shape == z.shape
    e_ca = rms(ca.velocity - vel)
    assert e_ca < 3e-3  # measured 2.1 mm/s
    assert e_ca < 1.5 * rms(cv.velocity - vel)
    # centripetal acceleration 0.1-0.28 m/s^2; its estimate is noisy (0.08 m/s^2 RMS) but
    # unbiased
    a_err = ca.acceleration[:, :2] - acc[:, :2]
    assert rms(a_err) < 0.15
    assert abs(float(np.mean(a_err))) < 0.02


def test_constant_acceleration_lag_cv_vs_ca() -> None:
    """A causal CV filter lags a constant acceleration by a fixed bias; CA tracks it exactly."""
    t = np.arange(5000) / RATE
    a = 1.0
    p = (0.2 + 0.5 * a * t**2)[:, None]
    v_true = a * t
    cv = estimate_velocity(t, p, VelocityConfig(model="cv", method="filter"))
    ca = estimate_velocity(t, p, VelocityConfig(model="ca", method="filter"))
    lag_cv = v_true[2000:] - cv.velocity[2000:, 0]
    lag_ca = v_true[2000:] - ca.velocity[2000:, 0]
    # steady-state CV bias: a constant velocity lag (here ~0.1 s worth of acceleration)
    assert np.ptp(lag_cv) < 1e-6 and 1e-3 < lag_cv.mean() < 0.2
    assert np.max(np.abs(lag_ca)) < 1e-8
    assert ca.acceleration is not None
    assert np.max(np.abs(ca.acceleration[2000:, 0] - a)) < 1e-6
    # the CV smoother removes most of the lag
    cvs = estimate_velocity(t, p, VelocityConfig(model="cv", method="smoother"))
    assert np.abs(v_true[100:-100] - cvs.velocity[100:-100, 0]).max() < 0.1 * lag_cv.mean()


def test_irregular_sampling_jitter_and_drops() -> None:
    rng = np.random.default_rng(7)
    n = int(20 * RATE)
    t = (np.arange(n) + rng.uniform(-0.25, 0.25, n)) / RATE
    keep = np.ones(n, dtype=bool)
    keep[rng.choice(np.arange(10, n - 10), 60, replace=False)] = False  # 0.6 % dropped
    keep[3000:3025] = False  # and a 50 ms gap
    t = t[keep]
    pos, vel, _ = ellipse(t)
    z = pos + SIGMA * rng.standard_normal(pos.shape)
    est = estimate_velocity(t, z, VelocityConfig())
    assert est.path == "time-varying"
    assert est.jitter > 0.4
    assert rms(est.velocity - vel) < 4e-3  # measured ~3.0 mm/s
    # around the 50 ms hole the exact per-step F, Q keep the estimate right; ignoring the
    # clock (one nominal step per sample) puts a velocity spike there
    near = np.abs(t - t[2990]) < 0.2
    t_fake = t[0] + np.arange(len(t)) * float(np.median(np.diff(t)))
    fake = estimate_velocity(t_fake, z, VelocityConfig())
    assert rms(est.velocity[near] - vel[near]) < 5e-3
    assert rms(fake.velocity[near] - vel[near]) > 3 * rms(est.velocity[near] - vel[near])


def test_missing_samples_as_nan(noisy_ellipse):
    t, z, _, vel, _ = noisy_ellipse
    z = z.copy()
    z[1000:1050, 0] = np.nan
    z[::97, 1] = np.nan
    est = estimate_velocity(t, z)
    assert est.axis_paths == ("time-varying", "time-varying", "steady-state")
    assert est.path == "mixed"
    assert np.all(np.isfinite(est.velocity))
    assert rms(est.velocity[:, :2] - vel[:, :2]) < 5e-3


# --- the fast paths equal filterpy ----------------------------------------------------------


def _rel_after_transient(a: np.ndarray, b: np.ndarray, scale: float, skip: int) -> float:
    return float(np.max(np.abs(a[skip:] - b[skip:]))) / scale


@pytest.mark.parametrize("model", ["cv", "ca"])
@pytest.mark.parametrize("method", ["filter", "smoother"])
def test_fast_equals_filterpy(noisy_ellipse, model, method):
    t, z, _, _, _ = noisy_ellipse
    t, z = t[:3000], z[:3000, :2]
    fast = estimate_velocity(t, z, VelocityConfig(model=model, method=method))
    ref = estimate_velocity(t, z, VelocityConfig(model=model, method=method, fast=False))
    assert fast.path == "steady-state" and ref.path == "filterpy"
    assert fast.transient < 1000
    skip = fast.transient
    assert fast.position is not None and ref.position is not None
    assert _rel_after_transient(fast.position, ref.position, 0.1, skip) < 1e-9
    assert _rel_after_transient(fast.velocity, ref.velocity, SPEED, skip) < 1e-9
    if model == "ca":
        assert fast.acceleration is not None and ref.acceleration is not None
        a_scale = float(np.max(np.abs(ref.acceleration)))
        assert _rel_after_transient(fast.acceleration, ref.acceleration, a_scale, skip) < 1e-9
    # the exact head makes it agree from the first sample too
    assert _rel_after_transient(fast.velocity, ref.velocity, SPEED, 0) < 1e-8


@pytest.mark.parametrize("model", ["rw", "cv"])
def test_filter_velocity_fast_equals_filterpy(noisy_ellipse, model):
    t, _, _, vel, _ = noisy_ellipse
    rng = np.random.default_rng(3)
    v_meas = vel[:2000, :2] + 0.005 * rng.standard_normal((2000, 2))
    fast = filter_velocity(t[:2000], v_meas, model=model)
    ref = filter_velocity(t[:2000], v_meas, VelocityConfig(fast=False), model=model)
    assert fast.path == "steady-state" and ref.path == "filterpy"
    assert _rel_after_transient(fast.velocity, ref.velocity, SPEED, fast.transient) < 1e-9


def test_time_varying_equals_filterpy_irregular_with_gaps() -> None:
    rng = np.random.default_rng(11)
    n = 2500
    t = np.cumsum(rng.uniform(0.5, 1.5, n)) / RATE
    t[1500:] += 0.05  # a 50 ms hole
    pos, _, _ = ellipse(t)
    z = pos[:, :2] + SIGMA * rng.standard_normal((n, 2))
    z[700:720, 0] = np.nan
    for model in ("cv", "ca"):
        for method in ("filter", "smoother"):
            cfg = VelocityConfig(model=model, method=method)
            fast = estimate_velocity(t, z, cfg)
            ref = estimate_velocity(t, z, dataclasses.replace(cfg, fast=False))
            assert fast.path == "time-varying"
            assert np.max(np.abs(fast.velocity - ref.velocity)) / SPEED < 1e-9


@pytest.mark.parametrize(("rate", "model", "process_std", "sigma"), [
    (1000.0, "ca", 1.0, 5e-4),     # heavy smoothing, poles close to 1
    (1000.0, "cv", 0.05, 1e-3),
    (100.0, "ca", 1e4, 1e-4),      # almost no smoothing
    (200.0, "cv", 100.0, 1e-4),
])
def test_steady_state_equals_exact_loop_extreme_settings(rate, model, process_std, sigma):
    """Steady-state path against the exact time-varying loop (itself tested against filterpy)."""
    rng = np.random.default_rng(5)
    n = 60_000
    t = np.arange(n) / rate
    pos, _, _ = ellipse(t)
    z = pos[:, 0] + sigma * rng.standard_normal(n)
    nst = 2 if model == "cv" else 3
    kw = dict(n=nst, sigma_m=sigma, sigma_w=process_std, sampling=Sampling.of(t), fast=True,
              derivative_offset=0)
    for smooth in (False, True):
        a = run_axis(t, z, smooth=smooth, regular_tol=1e-3, **kw)
        b = run_axis(t, z, smooth=smooth, regular_tol=-1.0, **kw)  # force the exact loop
        assert a.path == "steady-state" and b.path == "time-varying"
        xa = a.smoothed if smooth else a.filtered
        xb = b.smoothed if smooth else b.filtered
        assert xa is not None and xb is not None
        assert np.max(np.abs(xa[1] - xb[1])) / SPEED < 1e-9


def test_mbf_equals_rts_form() -> None:
    """The innovations-form steady smoother equals the RTS form xs = G xs' + (I - G F) x."""
    rng = np.random.default_rng(2)
    for n_states, q in ((2, 1e-4), (3, 1e-6)):
        ss = steady.steady_state(n_states, q, 1.0)
        z = np.cumsum(np.cumsum(0.01 * rng.standard_normal(5000))) + rng.standard_normal(5000)
        x_prev = np.zeros(n_states)
        xf, y = steady.steady_filter(ss, z, x_prev)
        # filtered states against the plain recursion
        x = x_prev.copy()
        for k in range(len(z)):
            x = ss.A @ x + ss.K * z[k]
            assert np.allclose(xf[:, k], x, rtol=0, atol=1e-9 * np.abs(z).max())
        a = steady.steady_smoother(ss, xf, y)
        b = steady.steady_smoother_rts(ss, xf)
        assert np.max(np.abs(a - b)) < 1e-9 * np.abs(z).max()


def test_lfilter_is_scipys_bit_for_bit() -> None:
    """steady.lfilter / lfiltic (the fit does not import scipy.signal) give scipy's numbers
    exactly: IIR with and without zi, b shorter / longer than a, a[0] != 1, FIR."""
    from scipy import signal

    rng = np.random.default_rng(7)
    x = np.cumsum(rng.standard_normal(20_000))
    ss = steady.steady_state(3, 1e-6, 1.0)
    a_char, _ = steady.transfer_polynomials(ss.A)
    cases = [(np.ones(1), a_char), (rng.standard_normal(4), a_char),
             (rng.standard_normal(2), np.array([2.0, -1.9, 0.95])),
             (rng.standard_normal(5), np.array([1.0, -0.5])), (rng.standard_normal(3), np.ones(1)),
             (rng.standard_normal(3), np.array([4.0]))]
    for b, a in cases:
        assert np.array_equal(steady.lfilter(b, a, x), signal.lfilter(b, a, x))
        y_past = rng.standard_normal(len(a) - 1)
        zi = steady.lfiltic(b, a, y_past)
        assert np.array_equal(zi, signal.lfiltic(b, a, y_past))
        if len(zi) == max(len(a), len(b)) - 1:
            assert np.array_equal(steady.lfilter(b, a, x, zi), signal.lfilter(b, a, x, zi=zi)[0])


def test_steady_state_matrices_solve_the_dare() -> None:
    for n_states in (1, 2, 3):
        ss, _ = steady_at(n_states, 2.0**2 * 0.002, SIGMA**2, 0.002)
        F, Q = ss.F, ss.Q
        H = _model.measurement_matrix(n_states)
        P = ss.P_prior
        S = float((H @ P @ H.T)[0, 0]) + SIGMA**2
        rhs = F @ P @ F.T - F @ P @ H.T @ H @ P @ F.T / S + Q
        assert np.allclose(P, rhs, rtol=1e-9, atol=0)
        assert np.allclose(ss.P_prior, F @ ss.P_post @ F.T + Q, rtol=1e-9)
        assert np.allclose(ss.G, ss.P_post @ F.T @ np.linalg.inv(ss.P_prior), rtol=1e-8)
        assert np.max(np.abs(np.linalg.eigvals(ss.A))) < 1.0


def test_q_matches_filterpy_and_scaling() -> None:
    dt, q = 0.002, 3.7
    for n_states in (2, 3):
        assert np.allclose(_model.process_noise(n_states, dt, q),
                           Q_continuous_white_noise(n_states, dt, q), rtol=1e-13)
    # q = sigma^2 dt_nom: the top state's variance per step equals filterpy's discrete Q
    sigma = 1.5
    Qc = _model.process_noise(2, dt, _model.spectral_density(sigma, dt))
    Qd = Q_discrete_white_noise(2, dt, var=sigma**2)
    assert np.isclose(Qc[1, 1], Qd[1, 1]) and np.isclose(Qc[0, 1], Qd[0, 1])


@settings(max_examples=15, deadline=None)
@given(offset=st.floats(-2.0, 2.0), scale=st.floats(0.2, 5.0), seed=st.integers(0, 2**16))
def test_linearity_and_offset_invariance(offset, scale, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(600) / 250.0
    z = np.cumsum(1e-3 * rng.standard_normal((600, 1)), axis=0)
    base = estimate_velocity(t, z)
    moved = estimate_velocity(t, scale * z + offset)
    assert np.allclose(moved.velocity, scale * base.velocity, rtol=0, atol=1e-9 * scale)
    assert base.position is not None and moved.position is not None
    assert np.allclose(moved.position, scale * base.position + offset, rtol=0,
                       atol=1e-9 * (abs(offset) + scale))


# --- noise estimation ----------------------------------------------------------------------


@pytest.mark.parametrize(("rate", "sigma"), [(100.0, 1e-4), (500.0, 5e-4), (1000.0, 1e-3),
                                             (500.0, 1e-4)])
def test_noise_estimation_recovers_measurement_std(rate, sigma):
    rng = np.random.default_rng(int(rate + 1e6 * sigma))
    t = np.arange(int(30 * rate)) / rate
    pos, vel, _ = ellipse(t, speed=0.3)  # faster than the reference: 0.3 m/s
    z = pos + sigma * rng.standard_normal(pos.shape)
    est = estimate_velocity(t, z, VelocityConfig(estimate_noise=True))
    assert est.noise_estimated
    assert np.all(np.abs(est.measurement_std / sigma - 1.0) < 0.3)  # measured: within 3 %
    assert np.all(np.isfinite(est.process_std)) and np.all(est.process_std > 0)
    default = estimate_velocity(t, z, VelocityConfig(measurement_std=sigma))
    # the estimated noise gives an estimate at least about as good as the defaults
    assert rms(est.velocity[:, :2] - vel[:, :2]) < 1.3 * rms(default.velocity[:, :2] - vel[:, :2])


def test_noise_estimators_smoother_spectrum_filter_likelihood(noisy_ellipse):
    t, z, _, vel, _ = noisy_ellipse
    sm = estimate_velocity(t, z, VelocityConfig(estimate_noise=True))
    fi = estimate_velocity(t, z, VelocityConfig(estimate_noise=True, method="filter"))
    assert sm.noise_estimator == "spectrum" and fi.noise_estimator == "likelihood"
    assert sm.info()["noise_estimator"] == "spectrum"
    # the slow ellipse needs much less process noise than the default 1.5 m/s^2: the estimate
    # takes the smoother from 2.7 to 0.9 mm/s and the filter from 6.9 to 5.4 mm/s (measured)
    assert np.all(sm.process_std[:2] < 0.5)
    assert rms(sm.velocity - vel) < 1.5e-3
    assert rms(fi.velocity - vel) < 6.2e-3
    # the still z axis gets (almost) no process noise
    assert sm.process_std[2] < 1e-2 * sm.process_std[0]
    explicit = estimate_velocity(t, z, VelocityConfig(estimate_noise=True,
                                                      noise_estimator="likelihood"))
    assert explicit.noise_estimator == "likelihood"


def test_noise_estimation_robust_to_bursts_and_irregular_clock() -> None:
    rng = np.random.default_rng(9)
    n = 15_000
    t = np.cumsum(rng.uniform(0.8, 1.2, n)) / RATE
    pos, _, _ = ellipse(t)
    z = pos[:, 0] + SIGMA * rng.standard_normal(n)
    z[5000:5003] += 0.01  # a 1 cm glitch
    assert abs(measurement_std_from_differences(z) / SIGMA - 1.0) < 0.1
    est = estimate_velocity(t, z, VelocityConfig(estimate_noise=True))
    assert est.path == "time-varying"
    assert abs(float(est.measurement_std[0]) / SIGMA - 1.0) < 0.3


# --- filter_velocity and fill_velocity -----------------------------------------------------


def test_filter_velocity_reduces_noise(noisy_ellipse):
    t, _, _, vel, _ = noisy_ellipse
    rng = np.random.default_rng(4)
    v_meas = vel + 0.005 * rng.standard_normal(vel.shape)
    for model, gain in (("rw", 0.45), ("cv", 0.3)):  # measured: 0.32 and 0.23
        est = filter_velocity(t, v_meas, model=model, measurement_std=0.005)
        assert est.source == "measured velocity" and est.position is None
        assert rms(est.velocity - vel) < gain * rms(v_meas - vel)
        assert (est.acceleration is None) == (model == "rw")


def _streams(t: np.ndarray, pos: np.ndarray, vel: np.ndarray | None) -> Streams:
    return Streams(t=t, position=pos, wrench=np.zeros((len(t), 6)), velocity=vel)


def test_fill_velocity_estimates_when_missing(noisy_ellipse):
    t, z, _, vel, _ = noisy_ellipse
    s = fill_velocity(_streams(t, z, None))
    assert s.velocity is not None and s.velocity.shape == (len(t), 3)
    assert rms(s.velocity - vel) < 4e-3
    info = s.info["velocity_estimation"]
    assert info["source"] == "position" and info["path"] == "steady-state"
    assert info["measured_velocity"] is False and "velocity_raw" not in s.extras
    assert len(info["measurement_std"]) == 3


def test_fill_velocity_keeps_or_replaces_measured(noisy_ellipse):
    t, z, _, vel, _ = noisy_ellipse
    rng = np.random.default_rng(8)
    measured = vel + 0.004 * rng.standard_normal(vel.shape)
    s = _streams(t, z, measured)
    kept = fill_velocity(s)
    assert kept.velocity is not None and np.array_equal(kept.velocity, measured)
    assert np.array_equal(kept.extras["velocity_raw"], measured)
    assert "velocity_filtered" not in kept.extras
    assert kept.info["velocity_estimation"]["source"] == "measured"

    filt = fill_velocity(s, VelocityConfig(filter_measured=True, measured_std=0.004))
    assert filt.velocity is not None and np.array_equal(filt.velocity, measured)
    assert rms(filt.extras["velocity_filtered"] - vel) < 0.5 * rms(measured - vel)
    assert filt.info["velocity_estimation"]["filtered_measured"]["source"] == "measured velocity"

    rep = fill_velocity(s, VelocityConfig(replace_measured=True))
    assert rep.velocity is not None and rms(rep.velocity - vel) < 4e-3
    assert np.array_equal(rep.extras["velocity_raw"], measured)
    assert rep.info["velocity_estimation"]["replaced_measured"] is True


def test_fill_velocity_all_nan_axis(noisy_ellipse):
    t, z, _, _, _ = noisy_ellipse
    z = z.copy()
    z[:, 2] = np.nan
    s = fill_velocity(_streams(t, z, None))
    assert s.velocity is not None
    assert np.all(np.isnan(s.velocity[:, 2])) and np.all(np.isfinite(s.velocity[:, :2]))
    assert s.info["velocity_estimation"]["axes_estimated"] == [0, 1]
    vm = s.velocity.copy()
    f = fill_velocity(_streams(t, z, vm), VelocityConfig(filter_measured=True))
    assert np.all(np.isnan(f.extras["velocity_filtered"][:, 2]))
    assert np.all(np.isfinite(f.extras["velocity_filtered"][:, :2]))
    assert f.info["velocity_estimation"]["filtered_measured"]["axes_filtered"] == [0, 1]


# --- errors --------------------------------------------------------------------------------


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"model": "cc"}, "velocity.model"),
    ({"method": "rts"}, "velocity.method"),
    ({"measurement_std": 0.0}, "velocity.measurement_std"),
    ({"measurement_std": -1e-3}, "velocity.measurement_std"),
    ({"measurement_std": float("nan")}, "velocity.measurement_std"),
    ({"measurement_std": "1e-3"}, "velocity.measurement_std"),
    ({"process_std": 0.0}, "velocity.process_std"),
    ({"process_std": float("inf")}, "velocity.process_std"),
    ({"estimate_noise": 1}, "velocity.estimate_noise"),
    ({"fast": "yes"}, "velocity.fast"),
    ({"regular_tol": 0.5}, "velocity.regular_tol"),
    ({"regular_tol": True}, "velocity.regular_tol"),
    ({"measured_model": "ca"}, "velocity.measured_model"),
    ({"measured_std": 0.0}, "velocity.measured_std"),
    ({"measured_process_std": -2.0}, "velocity.measured_process_std"),
    ({"replace_measured": None}, "velocity.replace_measured"),
    ({"noise_estimator": "mle"}, "velocity.noise_estimator"),
])
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ConfigError) as err:
        VelocityConfig(**kwargs)
    assert err.value.field == field
    assert str(err.value).startswith(field)


def test_config_from_mapping_and_defaults() -> None:
    cfg = VelocityConfig.from_mapping({"model": "ca", "measurement_std": 1, "process_std": 30})
    assert cfg.model == "ca" and cfg.measurement_std == 1.0 and cfg.process_std_value == 30.0
    assert VelocityConfig().process_std_value == 1.5
    assert VelocityConfig(model="ca").process_std_value == 50.0
    with pytest.raises(ConfigError) as err:
        VelocityConfig.from_mapping({"measurment_std": 1e-3})
    assert err.value.field == "velocity.measurment_std"
    with pytest.raises(ConfigError) as err:
        filter_velocity(np.arange(10.0), np.zeros(10), measurement_std=-1.0)
    assert err.value.field == "velocity.measured_std"
    with pytest.raises(ConfigError):
        estimate_velocity(np.arange(10.0), np.zeros(10), {"model": "cv"})  # type: ignore[arg-type]


def test_too_short_and_bad_inputs() -> None:
    with pytest.raises(DataError, match="at least"):
        estimate_velocity(np.arange(3.0), np.zeros(3))
    with pytest.raises(DataError, match="at least"):
        estimate_velocity(np.arange(4.0), np.zeros(4), VelocityConfig(model="ca"))
    with pytest.raises(DataError, match="estimate_noise"):
        estimate_velocity(np.arange(20.0), np.zeros(20), VelocityConfig(estimate_noise=True))
    with pytest.raises(DataError, match="finite"):
        z = np.zeros((10, 2))
        z[2:, 1] = np.nan
        estimate_velocity(np.arange(10.0), z)
    with pytest.raises(DataError, match="shape"):
        estimate_velocity(np.arange(10.0), np.zeros((9, 3)))
    with pytest.raises(DataError, match="increasing"):
        estimate_velocity(np.array([0.0, 1.0, 1.0, 2.0, 3.0]), np.zeros(5))
    with pytest.raises(DataError, match="infinite"):
        estimate_velocity(np.arange(10.0), np.full(10, np.inf))
    # the minimum length works: CV needs 4 samples
    est = estimate_velocity(np.arange(4.0) / 100, np.arange(4.0) * 0.01)
    assert est.velocity.shape == (4, 1)
    assert np.allclose(est.velocity, 1.0, atol=1e-3)


# --- the fit's fused path (velocity only) against the library's steady-state path -----------


@pytest.mark.parametrize(("rate", "model", "process_std", "sigma"), [
    (500.0, "cv", None, 5e-4),     # the fit's defaults
    (1000.0, "cv", 0.05, 1e-3),
    (200.0, "cv", 100.0, 1e-4),    # almost no smoothing
    (500.0, "ca", None, 5e-4),     # the general (n = 3) loops
    (1000.0, "ca", 1.0, 5e-4),
])
def test_smoothed_velocity_into_equals_run_axis(rate, model, process_std, sigma):
    """core.smoothed_velocity_into (fused passes, written into a strided column) gives the
    very numbers of run_axis's smoothed velocity (steady_filter + steady_smoother)."""
    from dsreplay.velocity.core import smoothed_velocity_into

    rng = np.random.default_rng(11)
    n = 40_000
    t = np.arange(n) / rate + 1e3
    pos, _, _ = ellipse(t)
    z = pos + sigma * rng.standard_normal(pos.shape)
    cfg = VelocityConfig(model=model, process_std=process_std)
    nst = 2 if model == "cv" else 3
    sampling = Sampling.of(t)
    out = np.full((n, 3), np.nan)
    for j in range(2):
        kw = dict(n=nst, sigma_m=sigma, sigma_w=cfg.process_std_value, sampling=sampling)
        ref = run_axis(t, z[:, j], smooth=True, fast=True, regular_tol=1e-3, derivative_offset=0,
                       keep_filtered=False, **kw)
        got = smoothed_velocity_into(t, z[:, j], out[:, j], regular_tol=1e-3, **kw)
        assert got is not None and ref.smoothed is not None
        assert np.array_equal(out[:, j], ref.smoothed[1])
        assert (got.path, got.transient) == (ref.path, ref.transient)
        assert np.array_equal(got.std_smoother, ref.std_smoother)
    assert np.isnan(out[:, 2]).all()  # only its own column written


def test_smoothed_velocity_into_declines_where_the_steady_path_does_not_apply(noisy_ellipse):
    """Irregular clocks, missing samples and short records are left to run_axis (nothing is
    written)."""
    from dsreplay.velocity.core import smoothed_velocity_into

    t, z, *_ = noisy_ellipse
    kw = dict(n=2, sigma_m=SIGMA, sigma_w=1.0, regular_tol=1e-3)
    out = np.full(len(t), 7.0)
    jitter = t + np.random.default_rng(0).uniform(-0.1, 0.1, len(t)) / RATE
    assert smoothed_velocity_into(jitter, z[:, 0], out, sampling=Sampling.of(jitter), **kw) is None
    for k in (0, 5, len(t) // 2, len(t) - 1):  # in the exact head, in the steady part, last
        gap = z[:, 0].copy()
        gap[k] = np.nan
        assert smoothed_velocity_into(t, gap, out, sampling=Sampling.of(t), **kw) is None
    short = t[:5]
    assert smoothed_velocity_into(short, z[:5, 0], out[:5], sampling=Sampling.of(short),
                                  **kw) is None
    assert (out == 7.0).all()


@pytest.mark.parametrize("threads", [False, True])
def test_fill_velocity_equals_the_full_estimate(noisy_ellipse, monkeypatch, threads):
    """fill_velocity (the fit's velocity-only path) equals estimate_velocity's velocity to the
    bit, with a gap in one axis (that axis through the time-varying loop) and without, with
    the axes in one thread and in one thread each."""
    from dsreplay.velocity import api

    monkeypatch.setattr(api, "PARALLEL_SAMPLES", 1000 if threads else 10**12)
    t, z, *_ = noisy_ellipse
    gap = z.copy()
    gap[300, 1] = np.nan
    for zz in (z, gap):
        ref = estimate_velocity(t, zz)
        got = fill_velocity(_streams(t, zz, None))
        assert np.array_equal(got.velocity, ref.velocity)
        info = got.info["velocity_estimation"]
        assert info["axis_paths"] == list(ref.axis_paths)
        assert info["transient_samples"] == ref.transient


@given(st.integers(0, 2**32 - 1), st.floats(0.0, 0.3))
@settings(max_examples=40, deadline=None)
def test_sampling_jitter_from_the_extremes(seed, spread):
    """Sampling.of's jitter (from min and max of dt) and median equal the full passes."""
    rng = np.random.default_rng(seed)
    dt = 0.002 * (1.0 + spread * rng.uniform(-1.0, 1.0, 501))
    t = np.concatenate([[5.0], 5.0 + np.cumsum(dt)])
    s = Sampling.of(t)
    d = np.diff(t)
    mean = float((t[-1] - t[0]) / (len(t) - 1))
    assert s.jitter == float(np.max(np.abs(d / mean - 1.0)))
    assert s.dt_nom == float(np.median(d))
    s2 = Sampling.of(t, d.copy(), scratch=True)
    assert s2 == s


@pytest.mark.parametrize(("model", "sigma", "process_std"), [
    ("cv", 5e-3, None),    # the default measured-velocity model
    ("rw", 5e-3, None),    # one state (the generic loops)
    ("cv", 1e-3, 10.0),
])
def test_smoothed_velocity_into_a_measured_velocity(noisy_ellipse, model, sigma, process_std):
    """A measured velocity (derivative_offset = 1: the velocity is state 0, the one offset
    by c): the fused passes equal run_axis's smoothed state 0 to the bit."""
    from dsreplay.velocity.core import smoothed_velocity_into

    t, _, _, vel, _ = noisy_ellipse
    rng = np.random.default_rng(3)
    v = vel + sigma * rng.standard_normal(vel.shape) + 0.02
    cfg = VelocityConfig(measured_model=model, measured_std=sigma,
                         measured_process_std=process_std)
    nst = 1 if model == "rw" else 2
    sampling = Sampling.of(t)
    out = np.full(v.shape, np.nan)
    for j in range(3):
        kw = dict(n=nst, sigma_m=sigma, sigma_w=cfg.measured_process_std_value,
                  sampling=sampling, derivative_offset=1)
        ref = run_axis(t, v[:, j], smooth=True, fast=True, regular_tol=1e-3,
                       keep_filtered=False, **kw)
        got = smoothed_velocity_into(t, v[:, j], out[:, j], regular_tol=1e-3, **kw)
        assert got is not None and ref.smoothed is not None
        assert np.array_equal(out[:, j], ref.smoothed[0])
        assert (got.path, got.transient) == (ref.path, ref.transient)


def test_fill_velocity_filters_a_measured_velocity_as_filter_velocity(noisy_ellipse):
    """fill_velocity's filtered measured velocity (velocity only, fused) is
    filter_velocity's (the full estimate) to the bit, with its provenance."""
    t, z, _, vel, _ = noisy_ellipse
    v = vel + 5e-3 * np.random.default_rng(8).standard_normal(vel.shape)
    v[:, 2] = np.nan  # an axis without samples: not filtered
    cfg = VelocityConfig(filter_measured=True)
    got = fill_velocity(_streams(t, z, v), cfg)
    ref = filter_velocity(t, v[:, :2], cfg)
    filtered = got.extras["velocity_filtered"]
    assert np.array_equal(filtered[:, :2], ref.velocity)
    assert np.isnan(filtered[:, 2]).all()
    info = got.info["velocity_estimation"]["filtered_measured"]
    assert info["axis_paths"] == list(ref.axis_paths) == ["steady-state", "steady-state"]
    assert info["transient_samples"] == ref.transient
    assert ref.acceleration is not None  # the full estimate keeps its acceleration


def test_measured_velocity_only_equals_the_full_filter(noisy_ellipse):
    """api._from_measured(full=False) (the fused passes on a measured velocity) gives
    filter_velocity's velocity to the bit: ready for fill_velocity (see its comment)."""
    from dsreplay.velocity import api

    t, _, _, vel, _ = noisy_ellipse
    v = vel + 5e-3 * np.random.default_rng(9).standard_normal(vel.shape)
    for model in ("cv", "rw"):
        cfg = VelocityConfig(measured_model=model)
        fast = api._from_measured(t, v, cfg, full=False)
        ref = filter_velocity(t, v, cfg)
        assert np.array_equal(fast.velocity, ref.velocity)
        assert fast.info() == ref.info()


def _median_cases(seed: int, kind: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(MEDIAN_BRACKET_FROM, 6 * MEDIAN_BRACKET_FROM))
    if kind == 0:  # a logged clock: stamps on a 128 ns grid, two clusters of intervals
        t = np.round((np.arange(n + 1) * 0.002 + rng.normal(0, 2e-7, n + 1)) / 1.28e-7)
        return np.diff(t * 1.28e-7)
    if kind == 1:  # a jittered clock, every interval distinct
        return 0.002 * (1.0 + rng.uniform(0.0, 0.3) * rng.uniform(-1.0, 1.0, n))
    if kind == 2:  # a few values, repeated
        return rng.choice(rng.normal(size=int(rng.integers(1, 6))), n)
    if kind == 3:  # two values, the middle between them for an even length
        return rng.permutation(np.r_[np.zeros(n // 2), np.ones(n - n // 2)])
    if kind == 4:  # periodic: the strided sample sees one phase only
        return np.tile(rng.normal(size=1024), n // 1024 + 1)[:n]
    x = rng.normal(size=n)  # outliers and a NaN
    x[rng.integers(0, n, 5)] = [1e300, -1e300, np.inf, -np.inf, 0.0]
    if seed % 2:
        x[rng.integers(0, n)] = np.nan
    return x


@given(st.integers(0, 2**32 - 1), st.integers(0, 5))
@settings(max_examples=120, deadline=None)
def test_median_equals_np_median(seed, kind):
    """Sampling.of's median (counting passes in a bracket) is np.median's number, on logged,
    jittered, repeated, two-valued, periodic and outlier/NaN inputs of even and odd length."""
    x = _median_cases(seed, kind)
    want = float(np.median(x))
    got = median(x.copy())
    assert got == want or (np.isnan(got) and np.isnan(want)), (got, want)
    assert median(x[1:]) == float(np.median(x[1:])) or np.isnan(want)


def test_median_of_the_hour_clock_and_small_inputs():
    """The bracket's own path on a clock like the hour's (stamps on a 128 ns grid: the middle
    value is not the strided sample's middle one), and np.median itself below the bracket's
    size or for all-equal values."""
    t = np.round(np.arange(400_001) * 0.002 / 1.28e-7 + np.sin(np.arange(400_001))) * 1.28e-7
    dt = np.diff(t)
    assert len(np.unique(dt)) > 2
    assert median(dt) == float(np.median(dt))
    assert median(dt[:-1]) == float(np.median(dt[:-1]))
    for x in (np.arange(7.0), np.ones(MEDIAN_BRACKET_FROM * 2), np.array([3.0, 1.0])):
        assert median(x) == float(np.median(x))


def test_fill_velocity_still_refuses_infinite_or_overflowing_positions(noisy_ellipse):
    """fill_velocity sums the positions once for the finite check: an infinite sample is
    refused as estimate_velocity refuses it, and finite values whose sum overflows pass."""
    t, z, *_ = noisy_ellipse
    bad = z.copy()
    bad[10, 0] = np.inf
    with pytest.raises(DataError, match="infinite"):
        fill_velocity(_streams(t, bad, None))
    big = z + 1e307  # finite, the sum overflows: the full checks say it is fine
    with np.errstate(all="ignore"):
        got = fill_velocity(_streams(t, big, None))
    with np.errstate(all="ignore"):
        want = estimate_velocity(t, big).velocity
    assert np.array_equal(got.velocity, want, equal_nan=True)
