"""Replay over kinematic logs: fast == reference == online, recovery of Theta*, gating."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import POLISH_STAR, pickplace_star

from dsreplay.adaptation import Hyperparameters, replay
from dsreplay.ds import ellipse_errors, make_task
from dsreplay.errors import ConfigError, DataError
from dsreplay.sim.kinematic import KinematicConfig, KinematicLog, interactions, simulate_kinematic
from dsreplay.streams import Streams


def _short(log: KinematicLog, seconds: float) -> Streams:
    s = log.streams
    n = int(seconds * 500)
    return Streams(s.t[:n], s.position[:n], s.wrench[:n], s.velocity[:n], s.axes)  # type: ignore[index]


@pytest.mark.parametrize("cost", ["per-sample", "mean-error"])
@pytest.mark.parametrize("normalize", [True, False])
def test_fast_kernel_matches_reference_polishing(polishing_log: KinematicLog, cost: str,
                                                 normalize: bool) -> None:
    task = make_task("polishing")
    hyper = Hyperparameters(epsilon=1.0 if normalize else 0.2, cost=cost,  # type: ignore[arg-type]
                            normalize=normalize)
    s = _short(polishing_log, 20.0)
    fast = replay(task, s, hyper, engine="fast")
    ref = replay(task, s, hyper, engine="reference")
    assert fast.engine == "fast" and ref.engine == "reference"
    assert np.max(np.abs(fast.theta - ref.theta0)) > 1e-3  # it really adapted
    for name in ("theta", "error", "cost", "grad", "S", "info"):
        assert np.allclose(getattr(fast, name), getattr(ref, name), rtol=1e-9, atol=1e-12), name
    assert np.array_equal(fast.gate, ref.gate)


def test_fast_kernel_matches_reference_pickplace(pickplace_log: KinematicLog) -> None:
    task = make_task("pickplace")
    hyper = Hyperparameters(epsilon=5.0, samples=1, window=0.0)
    fast = replay(task, pickplace_log.streams, hyper, engine="fast")
    ref = replay(task, pickplace_log.streams, hyper, engine="reference")
    assert np.array_equal(fast.mode, ref.mode)
    assert len(np.unique(fast.mode)) == 3
    assert np.allclose(fast.theta, ref.theta, rtol=1e-9, atol=1e-12)
    assert np.allclose(fast.info, ref.info, rtol=1e-9, atol=1e-12)  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", ["polishing", "pickplace"])
def test_per_update_step_fast_reference_and_online_agree(
        kind: str, polishing_log: KinematicLog, pickplace_log: KinematicLog) -> None:
    """``step = "per-update"``: the numba kernel, the numpy law and the online adapter give
    the same Theta(t), and it equals per-second with epsilon / dt."""
    from dsreplay.adaptation import OnlineAdapter

    log = polishing_log if kind == "polishing" else pickplace_log
    task = make_task(kind)
    extra = {} if kind == "polishing" else {"samples": 1, "window": 0.0}
    per_update = Hyperparameters(epsilon=0.05 if kind == "polishing" else 0.25, dt=0.05,
                                 step="per-update", **extra)  # type: ignore[arg-type]
    per_second = per_update.replace(epsilon=per_update.epsilon / 0.05, step="per-second")
    s = _short(log, 12.0)
    fast = replay(task, s, per_update, engine="fast")
    ref = replay(task, s, per_update, engine="reference")
    sec = replay(task, s, per_second, engine="fast")
    assert np.max(np.abs(fast.theta - fast.theta0)) > 1e-3  # it really adapted
    assert np.allclose(fast.theta, ref.theta, rtol=1e-9, atol=1e-12)
    assert np.allclose(fast.theta, sec.theta, rtol=1e-9, atol=1e-12)
    online = OnlineAdapter(task, per_update)
    for i in range(s.t.size):
        online.push(float(s.t[i]), s.x[i], s.xdot[i], float(s.force_norm[i]))
    assert np.allclose(online.theta, fast.theta_final, rtol=1e-9, atol=1e-10)


def test_replay_reproduces_the_online_law(polishing_log: KinematicLog) -> None:
    task = make_task("polishing")
    r = replay(task, polishing_log.streams, Hyperparameters(epsilon=1.0))
    # the log holds the Theta in force at each sample, before that tick's update
    online = r.theta_at(polishing_log.streams.t - 1e-6)
    assert np.max(np.abs(online - polishing_log.theta_online)) < 1e-9


def test_polishing_recovers_intent(polishing_log: KinematicLog) -> None:
    from dsreplay.analysis import analyze

    task = make_task("polishing")
    r = replay(task, polishing_log.streams, Hyperparameters(epsilon=1.0))
    err = ellipse_errors(r.theta_final, POLISH_STAR)
    assert err["centre"] < 0.01 and err["axes"] < 0.01
    an = analyze(task, polishing_log.streams, r)
    assert len(an.segments) == 1
    seg = an.segments[0]
    assert seg.segment.t_start == pytest.approx(5.0, abs=0.5)
    assert seg.segment.t_end == pytest.approx(65.0, abs=0.5)
    assert seg.convergence.converged
    assert seg.estimate is not None
    batch = ellipse_errors(seg.estimate.theta_star, POLISH_STAR)
    assert batch["centre"] <= max(err["centre"], 1e-3) and batch["axes"] <= max(err["axes"], 1e-3)
    assert batch["centre"] < 0.002 and batch["axes"] < 0.002
    assert np.all(seg.estimate.theta_star_ci < 0.01)
    # the truth lies within a few confidence half-widths (CI from the Jacobian)
    assert np.all(np.abs(seg.estimate.theta_star - POLISH_STAR) < 5 * seg.estimate.theta_star_ci
                  + 1e-4)
    # the segment average excites all 5 (Eq. 13's worst window, seg.pe, is H1's verdict)
    assert seg.pe_average is not None
    assert seg.pe_average.satisfied and seg.pe_average.rank == 5


def test_pickplace_recovers_targets_and_only_active_ds_adapts(
        pickplace_log: KinematicLog) -> None:
    from dsreplay.analysis import analyze

    task = make_task("pickplace")
    star = pickplace_star()
    r = replay(task, pickplace_log.streams, Hyperparameters(epsilon=5.0, samples=1, window=0.0))
    assert np.linalg.norm(r.theta_final[0:3] - star[0:3]) < 0.01
    assert np.linalg.norm(r.theta_final[6:9] - star[6:9]) < 0.01
    assert np.array_equal(r.theta_final[3:6], r.theta0[3:6])  # the fixed via point
    # only the active DS adapts: while pick is active, place does not move and vice versa
    d = np.diff(np.vstack([r.theta0, r.theta]), axis=0)
    pick_active = r.mode == 0
    place_active = r.mode == 2
    assert np.all(d[pick_active][:, 6:9] == 0) and np.all(d[place_active][:, 0:3] == 0)
    assert np.abs(d[pick_active][:, 0:3]).sum() > 0 and np.abs(d[place_active][:, 6:9]).sum() > 0
    # the kinematic human blends the velocity on every axis: each target expressed in full
    truth = pickplace_log.truth["segments"]
    assert [ts["expressed"] for ts in truth] == [["pick.x", "pick.y", "pick.z"],
                                                 ["place.x", "place.y", "place.z"]]
    assert set(truth[0]["gate_time"]) == {"pick"} and set(truth[1]["gate_time"]) == {"place"}
    an = analyze(task, pickplace_log.streams, r)
    assert [s.adapted for s in an.segments] == [["pick.x", "pick.y", "pick.z"],
                                               ["place.x", "place.y", "place.z"]]
    for seg, sl in zip(an.segments, (slice(0, 3), slice(6, 9)), strict=True):
        assert seg.estimate is not None
        online_err = np.linalg.norm(seg.theta_end[sl] - star[sl])
        batch_err = np.linalg.norm(seg.estimate.theta_star[sl] - star[sl])
        # within the 5 mm informativeness target (the estimator may pick the lag
        # model, which on this lag-free log costs ~1 mm against the online law's end value)
        assert batch_err < 0.005 and online_err < 0.005
        assert seg.pe_average is not None  # 3 targets, 3-D error: PE is easy (Sec. IV)
        assert seg.pe_average.satisfied


def test_gate_off_theta_does_not_move(polishing_log: KinematicLog) -> None:
    task = make_task("polishing")
    r = replay(task, polishing_log.streams, Hyperparameters(epsilon=1.0, force_threshold=1e6))
    assert not r.gate.any()
    assert np.array_equal(r.theta, np.tile(r.theta0, (r.t.size, 1)))


def test_hold_still_is_not_persistently_exciting() -> None:
    from dsreplay.analysis import analyze

    task = make_task("polishing")
    # a window shorter than the hold: every window sample sees the same, held, position
    # (a 5 s window would reach back into the motion before the hold and excite more)
    hyper = Hyperparameters(epsilon=0.1, window=0.5, samples=5)
    cfg = KinematicConfig(duration=30.0, hyper=hyper, seed=3,
                          interactions=interactions([(5.0, 25.0)], POLISH_STAR, hold_still=True))
    log = simulate_kinematic(task, cfg)
    r = replay(task, log.streams, hyper)
    an = analyze(task, log.streams, r)
    assert len(an.segments) == 1
    pe = an.segments[0].pe
    assert not pe.satisfied
    assert pe.rank <= 2 and pe.size == 5
    assert len(pe.unexcited) >= 3
    for d in pe.unexcited:
        assert set(d["direction"]) == {"cx", "cy", "a", "b", "phi"}
        assert d["label"]
    # the excited directions come from the m = 2 error dimensions only
    assert pe.eigenvalues[-1] > 100 * max(pe.eigenvalues[:3])


def test_cost_forms_differ_but_both_adapt(polishing_log: KinematicLog) -> None:
    task = make_task("polishing")
    s = _short(polishing_log, 30.0)
    a = replay(task, s, Hyperparameters(epsilon=1.0, cost="per-sample"))
    b = replay(task, s, Hyperparameters(epsilon=1.0, cost="mean-error"))
    assert not np.allclose(a.theta_final, b.theta_final)
    e0 = ellipse_errors(a.theta0, POLISH_STAR)["centre"]
    assert ellipse_errors(a.theta_final, POLISH_STAR)["centre"] < e0
    assert ellipse_errors(b.theta_final, POLISH_STAR)["centre"] < e0


def test_replay_input_errors(polishing_log: KinematicLog) -> None:
    task = make_task("polishing")
    s = polishing_log.streams
    novel = Streams(s.t, s.position, s.wrench, None, s.axes)
    with pytest.raises(DataError, match="velocity"):
        replay(task, novel, Hyperparameters())
    tiny = Streams(s.t[:5], s.position[:5], s.wrench[:5], s.velocity[:5], s.axes)  # type: ignore[index]
    with pytest.raises(DataError, match="shorter than one update"):
        replay(task, tiny, Hyperparameters())
    with pytest.raises(ConfigError, match="axes"):
        replay(make_task("pickplace"), s, Hyperparameters())


def test_window_kernel_matches_np_interp(polishing_log: KinematicLog) -> None:
    from dsreplay.adaptation import make_windows
    from dsreplay.adaptation.replay import make_windows_reference

    s = polishing_log.streams
    jitter = Streams(s.t + np.random.default_rng(0).uniform(0, 1e-3, s.n), s.position,
                     s.wrench, s.velocity, s.axes)
    for hyper in (Hyperparameters(), Hyperparameters(window=0.0, samples=1, dt=0.033)):
        a = make_windows(jitter, hyper)
        b = make_windows_reference(jitter, hyper)
        for name in ("t", "x", "v", "force"):
            assert np.allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-12), name


def test_window_kernel_on_gaps_bursts_and_nonfinite_forces() -> None:
    """The kernel's interval search (a guess from the mean rate, galloping, bisection) on a
    clock with long gaps and bursts finds the interval np.interp uses; a NaN/inf force is
    np.nan_to_num'd as before."""
    from dsreplay.adaptation import make_windows
    from dsreplay.adaptation.replay import make_windows_reference

    rng = np.random.default_rng(3)
    dt = np.concatenate([np.full(3000, 0.002), [7.5], np.full(200, 1e-4), [3.0],
                         rng.uniform(1e-4, 0.05, 4000), [0.9], np.full(3000, 0.002)])
    t = np.concatenate([[0.0], np.cumsum(dt)])
    n = t.size
    pos = np.stack([np.sin(t), np.cos(0.7 * t), 0.3 + 0.0 * t], axis=1)
    vel = np.stack([np.cos(t), -0.7 * np.sin(0.7 * t), 0.0 * t], axis=1)
    wrench = np.zeros((n, 6))
    wrench[:, 0] = 12.0 * (np.sin(0.3 * t) > 0)
    wrench[100, 1], wrench[5000, 2], wrench[9000, 0] = np.nan, np.inf, -np.inf
    s = Streams(t, pos, wrench, vel, ("x", "y"))
    for hyper in (Hyperparameters(), Hyperparameters(window=0.3, samples=7, dt=0.013)):
        a = make_windows(s, hyper)
        b = make_windows_reference(s, hyper)
        for name in ("t", "x", "v"):
            assert np.allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-12), name
        with np.errstate(over="ignore", invalid="ignore"):
            norm = np.linalg.norm(np.nan_to_num(wrench[:, :3]), axis=1)
            want = np.interp(a.t, t, norm)
        assert np.array_equal(np.isfinite(a.force), np.isfinite(want))
        fin = np.isfinite(want)
        assert np.allclose(a.force[fin], want[fin], rtol=1e-12, atol=1e-12)


def test_divergence_is_a_clear_error(polishing_log: KinematicLog) -> None:
    from dsreplay.errors import DivergenceError

    task = make_task("polishing")
    hyper = Hyperparameters(epsilon=1.0, h=0.1, normalize=False)  # a - h = 0: 1/a blows up
    with pytest.raises(DivergenceError, match=r"adaptation\.h"):
        replay(task, _short(polishing_log, 10.0), hyper)


def test_replay_many_matches_single_replays(polishing_log: KinematicLog) -> None:
    from dsreplay.adaptation import replay_many
    from dsreplay.errors import DivergenceError

    task = make_task("polishing")
    s = _short(polishing_log, 15.0)
    hypers = [Hyperparameters(epsilon=e, samples=k) for e in (0.5, 1.0) for k in (1, 10)]
    hypers.append(Hyperparameters(epsilon=1.0, h=0.1, normalize=False))  # diverges
    many = replay_many(task, s, hypers, workers=2)
    for h, r in zip(hypers[:-1], many[:-1], strict=True):
        single = replay(task, s, h, keep_info=False)
        assert not isinstance(r, Exception)
        assert np.array_equal(r.theta, single.theta)
    assert isinstance(many[-1], DivergenceError)


def test_truth_errors_only_for_what_the_human_expressed(tmp_path: Path) -> None:
    """A human who holds the robot still expresses no intent: that segment's error against
    the truth is null (not 0.0); a guiding human's segment is compared on what it expressed."""
    from dsreplay.fitting.pipeline import fit
    from dsreplay.sim.logfile import write_streams_log

    task = make_task("polishing")
    hyper = Hyperparameters(epsilon=1.0)
    its = (interactions([(2.0, 9.0)], POLISH_STAR, hold_still=True)
           + interactions([(12.0, 24.0)], POLISH_STAR))
    log = simulate_kinematic(task, KinematicConfig(duration=26.0, interactions=its,
                                                   hyper=hyper, seed=3))
    held, guided = log.truth["segments"]
    assert held["expressed"] == [] and held["gate_time"]["polishing"] > 6.0
    assert guided["expressed"] == list(task.param_names)
    path = write_streams_log(tmp_path / "held.mcap", task, hyper, log.streams, log.truth)
    segs = fit(path).results["segments"]
    by_truth = {tuple(s["error_vs_truth"]["truth_segment"]): s["error_vs_truth"] for s in segs}
    ev_held = by_truth[(2.0, 9.0)]
    assert ev_held["compared"] == []
    assert ev_held["theta_end"] is None and ev_held["theta_star"] is None
    ev_guided = by_truth[(12.0, 24.0)]
    assert ev_guided["compared"] == list(task.param_names)
    assert set(ev_guided["theta_end"]) == {"centre", "axes", "phi"}
    assert ev_guided["theta_end"]["centre"] > 0.0


def test_theta_at_and_mode_at_are_a_zero_order_hold() -> None:
    """theta_at/mode_at against the definition: theta0 (the first mode) before the first
    update, then the last update at or before each time."""
    from types import SimpleNamespace

    from dsreplay.adaptation.replay import ReplayResult

    rng = np.random.default_rng(3)
    for n in (0, 1, 40):
        r = SimpleNamespace(t=np.sort(rng.uniform(0, 10, n)), theta=rng.normal(size=(n, 3)),
                            theta0=rng.normal(size=3), mode=rng.integers(0, 3, n))
        times = np.concatenate([rng.uniform(-1, 11, 200), r.t])
        want = np.array([r.theta[np.flatnonzero(r.t <= s)[-1]] if (r.t <= s).any()
                         else r.theta0 for s in times])
        want_mode = np.array([r.mode[np.flatnonzero(r.t <= s)[-1]] if (r.t <= s).any()
                              else (r.mode[0] if n else 0) for s in times])
        assert np.array_equal(ReplayResult.theta_at(r, times), want)  # type: ignore[arg-type]
        assert np.array_equal(ReplayResult.mode_at(r, times), want_mode)  # type: ignore[arg-type]


@pytest.mark.parametrize("adapted", [("cx", "cy", "a", "b", "phi"), ("cy", "phi"), ("b",), ()])
def test_fast_kernel_matches_reference_with_some_parameters_fixed(
        polishing_log: KinematicLog, adapted: tuple[str, ...]) -> None:
    """The compiled replay lays the 2q+1 parameter sets of Eq. 6 side by side for the
    adapted q only: against the numpy law with every subset shape (all, a pair, one, none)."""
    task = make_task("polishing")
    params = task.parameters.updated(
        {n: {"adapt": n in adapted} for n in task.param_names})
    task = task.with_parameters(params)
    hyper = Hyperparameters(epsilon=1.0)
    s = _short(polishing_log, 12.0)
    fast = replay(task, s, hyper, engine="fast")
    ref = replay(task, s, hyper, engine="reference")
    fixed = [i for i, n in enumerate(task.param_names) if n not in adapted]
    assert np.array_equal(fast.theta[:, fixed], np.broadcast_to(fast.theta0[fixed],
                                                                (fast.t.size, len(fixed))))
    assert not adapted or np.max(np.abs(fast.theta[-1] - fast.theta0)) > 1e-4
    for name in ("theta", "error", "cost", "grad", "S", "info"):
        assert np.allclose(getattr(fast, name), getattr(ref, name), rtol=1e-9, atol=1e-12), name


@pytest.mark.parametrize("t0", [0.0, 1.7e9])
def test_window_kernel_repeated_samples_are_the_interpolated_ones(t0: float) -> None:
    """Where sample k of update u is sample k - 1 of update u - lag (the paper's window: 5 s,
    K = 10, dt = 0.05 s), the kernel copies it: every sample equals the kernel's own
    interpolation of that offset alone (K = 1: nothing to copy), bit for bit, on a clock from 0
    (nearly every sample repeats) and one at Unix time (rounding makes fewer times equal)."""
    from dsreplay.adaptation._fast import windows_kernel
    from dsreplay.adaptation.law import sample_offsets
    from dsreplay.adaptation.replay import make_windows, update_times

    rng = np.random.default_rng(5)
    n = 60_000
    t = t0 + np.arange(n) * 0.002 + rng.uniform(0.0, 1e-6, n)
    pos = np.stack([np.sin(t - t0), np.cos(0.7 * (t - t0)), 0.3 + 0.0 * t], axis=1)
    vel = rng.normal(size=(n, 3))
    s = Streams(t, pos, rng.normal(size=(n, 6)), vel, ("x", "y"))
    for hyper in (Hyperparameters(window=5.0, samples=10, dt=0.05),
                  Hyperparameters(window=0.3, samples=4, dt=0.025),  # lag 3
                  Hyperparameters(window=1.0, samples=3, dt=0.05)):  # no whole lag
        w = make_windows(s, hyper)
        off = sample_offsets(hyper)
        tu = update_times(t, hyper.dt)
        q = tu[:, None] + off[None, :]
        lag = round((off[0] - off[1]) / hyper.dt) if hyper.samples > 1 else 0
        if hyper.window == 5.0 and t0 == 0.0:  # the copies are what is under test here
            assert np.mean(q[lag:, 1:] == q[:-lag, :-1]) > 0.9
        for k in range(hyper.samples):
            x1, v1, f1 = np.empty((tu.size, 1, 2)), np.empty((tu.size, 1, 2)), np.empty(tu.size)
            windows_kernel(t, pos, vel, s.wrench, np.array([0, 1]), tu, off[k:k + 1].copy(),
                           x1, v1, f1)
            assert np.array_equal(w.x[:, k], x1[:, 0]), k
            assert np.array_equal(w.v[:, k], v1[:, 0]), k
            assert np.array_equal(w.force, f1)
