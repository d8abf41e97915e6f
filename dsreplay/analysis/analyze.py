"""Per-segment analysis of a replay: Theta at the end, convergence, Theta*, PE."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dsreplay.adaptation.replay import ReplayResult
from dsreplay.analysis.convergence import Convergence, judge_convergence
from dsreplay.analysis.estimate import (
    MAX_SAMPLES,
    BatchEstimate,
    estimate_theta_star,
    fit_stride,
    one_blas_thread,
)
from dsreplay.analysis.pe import (
    PEReport,
    direction_rates,
    gram,
    pe_report,
    sliding_pe,
    update_period,
    worst_window,
)
from dsreplay.analysis.segments import Segment, interaction_segments
from dsreplay.ds.base import Task
from dsreplay.ds.params import Parameters
from dsreplay.errors import ConfigError
from dsreplay.streams.series import Streams
from dsreplay.validation import Boolean, Interval, NoneValue, Options, Table, check

FloatArray = NDArray[np.float64]

_NONNEG = [Interval(Real, 0, None)]
#: Declared constraints of ``[analysis]`` (checked by :func:`dsreplay.validation.check`).
CONSTRAINTS: Table = {
    "merge_gap": _NONNEG,  # segment hysteresis [s]
    "min_duration": _NONNEG,  # [s]
    "settle_tolerance": _NONNEG,  # band around Theta*, fraction of the range
    "settle_hold": _NONNEG,  # [s]
    "at_bound_tolerance": _NONNEG,
    "pe_delta": [NoneValue(), Interval(Real, 0, None, closed="neither")],  # delta of Eq. 13
    "pe_rel_tol": _NONNEG,
    "pe_window": [NoneValue(), Interval(Real, 0, None, closed="neither")],  # T of Eq. 13 [s]
    "alpha": [Options({"fit"}), Interval(Real, 0, 1, closed="right")],  # alpha of Eq. 8
    "robot_theta": [Options({"auto", "replay", "logged", "fixed"})],
    "estimate": [Boolean()],
    "workers": [Interval(Integral, 0, 64)],  # 0: automatic
}


@dataclass(frozen=True)
class AnalysisConfig:
    """Settings of :func:`analyze` (config section ``[analysis]``).

    Attributes:
        merge_gap, min_duration: segment hysteresis [s].
        settle_tolerance: convergence band around Theta* in normalised units (a fraction of
            the range; widened to twice Theta*'s 95 % half-width); settle_hold [s]: how long
            Theta must stay inside it.
        at_bound_tolerance: an estimate within this fraction of the range of a bound is
            "on its bound".
        pe_delta: absolute delta of Eq. 13 (None: ``pe_rel_tol`` times lambda_max: a
            direction excited 100x less than the strongest converges 100x slower).
        pe_window: T of Eq. 13 [s]: the window of the worst-window verdict and of the PE
            series (None: the law's window; 1 s when that is 0).
        alpha: ``"fit"`` or a fixed blend rate for the batch estimate (Eq. 8).
        robot_theta: ``"auto"`` (logged Theta(t) if the log has it, else the replay's),
            ``"replay"``, ``"logged"`` or ``"fixed"`` (the robot did not adapt: Theta_0).
        workers: processes making the segments' reports, this one included (0: 2 where the
            amount of work pays for it and a core is idle; 1: this one alone); the results do
            not depend on it.
    """

    merge_gap: float = 0.5
    min_duration: float = 0.2
    settle_tolerance: float = 0.02
    settle_hold: float = 1.0
    at_bound_tolerance: float = 1e-3
    pe_delta: float | None = None
    pe_rel_tol: float = 1e-2
    pe_window: float | None = None
    alpha: float | str = "fit"
    robot_theta: str = "auto"
    estimate: bool = True
    workers: int = 0

    def __post_init__(self) -> None:
        check("analysis", CONSTRAINTS, self)


@dataclass(frozen=True)
class SegmentReport:
    """One segment's verdicts.

    ``pe`` is Eq. 13's verdict on the worst window [t, t + T] of the segment; ``pe_average``
    the same on the segment's average Gram matrix; ``rates`` compares Eq. 12's predicted rate
    with the observed one per eigen-direction of the average. ``at_bound``: the parameters
    whose Theta* estimate lies on a bound.
    """

    segment: Segment
    theta_end: FloatArray
    adapted: list[str]
    convergence: Convergence
    pe: PEReport
    estimate: BatchEstimate | None
    pe_average: PEReport | None = None
    pe_window: tuple[float, float, float] | None = None
    rates: list[dict[str, Any]] = field(default_factory=list)
    at_bound: list[str] = field(default_factory=list)
    param_names: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        c = self.convergence
        pe = self.pe.as_dict()
        pe["observed_rate"] = c.observed_rate
        if self.pe_window is not None:
            pe["window"] = self.pe_window[2]
            pe["worst_window"] = [self.pe_window[0], self.pe_window[1]]
        pe["average"] = self.pe_average.as_dict() if self.pe_average is not None else None
        pe["rates"] = self.rates
        out: dict[str, Any] = {
            "t_start": self.segment.t_start,
            "t_end": self.segment.t_end,
            "theta_end": self.theta_end.tolist(),
            "adapted": self.adapted,
            "converged": c.converged,
            "convergence_time": c.convergence_time if c.converged else None,
            "convergence": c.as_dict(),
            "pe": pe,
        }
        if self.estimate is not None:
            out["theta_star"] = self.estimate.theta_star.tolist()
            names = self.param_names
            out["theta_star_ci"] = [
                None if (not np.isfinite(v) or not self.estimate.fitted[i]
                         or (i < len(names) and names[i] in self.at_bound)) else float(v)
                for i, v in enumerate(self.estimate.theta_star_ci)]
            out["estimate"] = {**self.estimate.as_dict(), "at_bound": list(self.at_bound),
                               "fitted": [bool(v) for v in self.estimate.fitted]}
        else:
            out["theta_star"] = None
            out["theta_star_ci"] = None
        return out


@dataclass(frozen=True)
class Analysis:
    segments: list[SegmentReport]
    pe_series: dict[str, FloatArray] = field(default_factory=dict)
    robot_theta_source: str = "replay"


def robot_theta_samples(streams: Streams, result: ReplayResult,
                        source: str) -> tuple[FloatArray, str]:
    """Theta_r(t) at every sample: logged, replayed or fixed."""
    at, used = _robot_theta(streams, result, source)
    return at(slice(None)), used


def _robot_theta(streams: Streams, result: ReplayResult, source: str
                 ) -> tuple[Callable[[slice | NDArray[Any]], FloatArray], str]:
    """Theta_r(t) at the samples ``sel`` of the log (a function of ``sel``: the analysis asks
    for its segments' samples only, not for a (N, p) array over the whole log), and its source:
    logged, replayed or fixed."""
    logged = streams.extras.get("theta")
    p = result.theta0.size
    if source in ("auto", "logged") and logged is not None and np.shape(logged) == (
            streams.n, p):
        theta = np.asarray(logged, dtype=np.float64)
        return (lambda sel: theta[sel]), "logged"
    if source == "logged":
        raise ConfigError("analysis.robot_theta", "the log carries no Theta(t) stream")
    if source == "fixed":
        rows = np.arange(streams.n)
        return (lambda sel: np.tile(result.theta0, (rows[sel].size, 1))), "fixed"
    ts = streams.t - streams.t[0]
    return (lambda sel: result.theta_at(ts[sel])), "replay"


def nearest_ellipse(est: BatchEstimate, theta: FloatArray, params: Parameters
                    ) -> BatchEstimate:
    """Theta* of a polishing task in the form nearest ``theta`` (normalised distance).

    (a, b, phi) and (b, a, phi + pi/2) give the same field, as do phi and phi + pi; the
    convergence verdict compares Theta(t) with the equivalent Theta* it can reach."""
    ts, ci = ellipse_form(est.theta_star, est.theta_star_ci, theta, params, est.fitted)
    return replace(est, theta_star=ts, theta_star_ci=ci)


def ellipse_form(ts: FloatArray, ci: FloatArray, theta: FloatArray, params: Parameters,
                 fitted: NDArray[np.bool_]) -> tuple[FloatArray, FloatArray]:
    """:func:`nearest_ellipse` on arrays: Theta* and its half-widths, swapped alike."""
    best, best_d = (ts, ci), np.inf
    for swap in (False, True):
        for k in (-2, -1, 0, 1, 2):
            c, w = ts.copy(), ci.copy()
            if swap:
                c[2], c[3], w[2], w[3] = ts[3], ts[2], ci[3], ci[2]
            c[4] = ts[4] + (np.pi / 2 if swap else 0.0) + k * np.pi
            if np.any(c < params.lower - 1e-9) or np.any(c > params.upper + 1e-9):
                continue
            d = float(np.linalg.norm(((c - theta) / params.span)[fitted]))
            if d < best_d:
                best, best_d = (c, w), d
    return best


def _reference(seg: Segment, references: Sequence[tuple[float, float, ArrayLike]],
               p: int) -> FloatArray | None:
    """The reference Theta* whose interval overlaps ``seg`` the most (None: none does)."""
    best, best_overlap = None, 0.0
    for t0, t1, th in references:
        overlap = min(seg.t_end, t1) - max(seg.t_start, t0)
        if overlap > best_overlap:
            best, best_overlap = np.asarray(th, dtype=np.float64).reshape(p), overlap
    return best


def _within(t: FloatArray, seg: Segment, ordered: bool) -> slice | NDArray[np.bool_]:
    """The samples of ``t`` inside ``seg``: a slice (a view, no copy of the log) where ``t``
    is non-decreasing, else the mask ``seg.contains(t)``; both select the same samples."""
    if not ordered:
        return seg.contains(t)
    return slice(int(np.searchsorted(t, seg.t_start, "left")),
                 int(np.searchsorted(t, seg.t_end, "right")))


def _count(sel: slice | NDArray[np.bool_]) -> int:
    return max(0, sel.stop - sel.start) if isinstance(sel, slice) else int(sel.sum())


def _part(sel: slice | NDArray[np.bool_], part: slice) -> slice | NDArray[np.int64]:
    """The rows ``part`` (a slice of the segment's own samples) of the samples ``sel``: a
    slice of a slice (a view), else the positions of the mask's rows."""
    if isinstance(sel, slice):
        start, stop, step = part.indices(_count(sel))
        return slice(sel.start + start, sel.start + stop, step)
    return np.flatnonzero(sel)[part]


def _noise_tail(n: int) -> slice | None:
    """The samples of a segment of ``n`` samples whose Eq. 8 residual gives J's noise floor:
    its last fifth, at least 5 (None: fewer than 5 samples)."""
    return None if n < 5 else slice(n - max(5, n // 5), n)


@dataclass(frozen=True)
class _Run:
    """One :func:`analyze`: its inputs and what it derived from them once, read by every
    segment's report (in a forked worker from :data:`_RUNS`)."""

    task: Task
    streams: Streams
    result: ReplayResult
    cfg: AnalysisConfig
    references: Sequence[tuple[float, float, ArrayLike]] | None
    segs: list[Segment]
    ts: FloatArray
    theta_r_at: Callable[[slice | NDArray[Any]], FloatArray]
    logged_modes: NDArray[np.int64] | None
    ordered_u: bool
    ordered_s: bool
    dtau: float
    pe_seconds: float  # T of Eq. 13 [s]

    def modes_at(self, sel: slice | NDArray[Any]) -> NDArray[np.int64]:
        """The mode at the samples ``sel``: logged, else the replay's."""
        if self.logged_modes is not None:
            return self.logged_modes[sel]
        return self.result.mode_at(self.ts[sel])


#: The running :func:`analyze`, read by its forked workers: the run, the segments to share
#: (in the order they are taken) and the shared count of those taken.
_RUNS: list[tuple[_Run, list[int], Any]] = []

#: Parallel segments only above this many samples in all (below, a fork costs more than
#: it saves).
PARALLEL_MIN_SAMPLES = 200_000


def _take_reports(run: _Run, order: list[int], taken: Any) -> list[tuple[int, Any]]:
    """Reports of the segments ``order`` not yet taken by another process, one at a time
    from the shared count ``taken`` (each process takes the next one when it is free: they
    finish together). A report that raised is None: the parent repeats it to raise the
    error itself."""
    out: list[tuple[int, Any]] = []
    while True:
        with taken.get_lock():
            i = int(taken.value)
            taken.value = i + 1
        if i >= len(order):
            return out
        try:
            out.append((order[i], _segment_report(run, order[i])))
        except Exception:  # repeated in the parent, which raises it
            out.append((order[i], None))


def _worker(conn: Any) -> None:
    """A forked worker: its share of the segments' reports, sent back in one message."""
    run, order, taken = _RUNS[0]
    conn.send(_take_reports(run, order, taken))
    conn.close()


def _reports(run: _Run, workers: int, meanwhile: Callable[[], None]) -> list[SegmentReport]:
    """Every segment's report, in ``workers`` processes (this one and ``workers - 1``
    forked ones; 0: 2 where the cores and the amount of work pay for it; 1: this one), and
    ``meanwhile()`` in this process (in a thread beside the serial reports). The processes
    take the segments one by one, the longest first, this one after ``meanwhile()``. Each
    report is the same computation either way: identical results."""
    import multiprocessing as mp
    import os

    segs = run.segs
    counts = [_count(_within(run.ts, seg, run.ordered_s)) for seg in segs]
    if workers == 0:
        n_samples = sum(counts) if run.cfg.estimate else 0
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
        # a second process pays only on an idle core (the load average counts this one)
        idle = os.getloadavg()[0] < cores - 0.5 if hasattr(os, "getloadavg") else False
        workers = min(2, cores) if n_samples >= PARALLEL_MIN_SAMPLES and idle else 1
    workers = min(workers, len(segs))
    out: dict[int, SegmentReport] = {}
    done = False
    if (workers > 1 and "fork" in mp.get_all_start_methods()
            and not mp.current_process().daemon):
        ctx = mp.get_context("fork")
        # the longest segments first, so that the processes finish together; the shortest
        # here first, so that what scipy and numba load and initialise on a first fit is
        # loaded once, before the fork, not in every worker
        order = sorted(range(len(segs)), key=lambda k: -counts[k])
        first = order.pop()
        out[first] = _segment_report(run, first)
        procs: list[tuple[Any, Any]] = []
        try:
            taken = ctx.Value("l", 0)  # a semaphore in shared memory
            _RUNS[:] = [(run, order, taken)]
            for _ in range(workers - 1):
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_worker, args=(send,), daemon=True)
                proc.start()
                send.close()
                procs.append((proc, recv))
        except (OSError, RuntimeError):  # no processes here (limits, a sandbox)
            pass
        finally:
            _RUNS.clear()
        if procs:
            done = True
            shared: list[tuple[int, Any]] = []
            received = False
            try:
                meanwhile()  # this process' own work, then its share of the segments
                shared = _take_reports(run, order, taken)
                for _, recv in procs:
                    # a worker that died sends nothing: its segments are reported below
                    with contextlib.suppress(EOFError, OSError):
                        shared += recv.recv()
                received = True
            finally:
                for proc, recv in procs:
                    recv.close()
                    if not received and proc.is_alive():  # this process raised
                        proc.terminate()
                    proc.join()
            out.update((k, rep) for k, rep in shared if rep is not None)
    side = None
    if not done:  # beside the serial reports (numpy's cumulative sums and eigenvalues
        from concurrent.futures import ThreadPoolExecutor  # release the GIL)

        pool_t = ThreadPoolExecutor(1)
        side = pool_t.submit(meanwhile)
        pool_t.shutdown(wait=False)
    for k in range(len(segs)):
        if k not in out:
            out[k] = _segment_report(run, k)
    if side is not None:
        side.result()
    return [out[k] for k in range(len(segs))]


def _noise_floor(task: Task, x: FloatArray, xdot: FloatArray, modes: NDArray[np.int64],
                 theta_star: FloatArray, theta_r: FloatArray, alpha: float) -> float | None:
    """J's noise floor: 1/2 mean ||eta||^2 over the segment's last fifth, with eta the
    residual of Eq. 8, xdot - (1 - alpha) f(x; Theta_r) - alpha f(x; Theta*) (the per-sample
    cost the law would have there at Theta_r = Theta*). x, xdot, modes, theta_r: the
    samples of that last fifth (:func:`_noise_tail`)."""
    # Theta* as one parameter set (velocity_modes broadcasts it where the modes differ): the
    # DS's one-set path, not the formula over N copies of it; the same numbers
    e = ((1.0 - alpha) * task.velocity_modes(x, theta_r, modes)
         + alpha * task.velocity_modes(x, theta_star, modes) - xdot)
    v = float(0.5 * np.nanmean(np.sum(e * e, axis=1)))
    return v if np.isfinite(v) else None


def _at_bound(est: BatchEstimate | None, params: Parameters, frac: float,
              theta_end: FloatArray) -> list[str]:
    """Fitted parameters whose estimate lies on a bound: within ``frac`` of the range (or
    twice its 95 % half-width, up to 5 % of the range) of it, or within 5 % of the range of a
    bound at which the law's Theta ends clamped (the law pushes past the bound: the intent
    lies beyond it)."""
    if est is None:
        return []
    span = params.span
    ci = np.where(np.isfinite(est.theta_star_ci), est.theta_star_ci, 0.0)
    reach = np.maximum(frac * span, np.minimum(2.0 * ci, 0.05 * span))
    to_lo = np.abs(est.theta_star - params.lower)
    to_hi = np.abs(params.upper - est.theta_star)
    near = (to_lo <= reach) | (to_hi <= reach)
    clamp_lo = np.abs(theta_end - params.lower) <= 1e-3 * span
    clamp_hi = np.abs(params.upper - theta_end) <= 1e-3 * span
    near |= (clamp_lo & (to_lo <= 0.05 * span)) | (clamp_hi & (to_hi <= 0.05 * span))
    return [n for i, n in enumerate(params.names) if est.fitted[i] and bool(near[i])]


def analyze(task: Task, streams: Streams, result: ReplayResult,
            config: AnalysisConfig | None = None, *,
            segments: list[Segment] | None = None,
            references: Sequence[tuple[float, float, ArrayLike]] | None = None) -> Analysis:
    """Segments, convergence, batch Theta* and PE for a replay over ``streams``.

    ``segments`` (seconds from the first sample), if given, replace the force-gate segments.
    ``references``: (t_start, t_end, Theta*) to judge convergence against where there is no
    batch estimate (``analysis.estimate = false``, e.g. a sweep with a known truth); the one
    overlapping a segment most is used, with the tolerance ``settle_tolerance``.
    """
    with one_blas_thread():  # small matrices: BLAS' threads cost more than they give
        return _analyze(task, streams, result, config, segments, references)


def _analyze(task: Task, streams: Streams, result: ReplayResult,
             config: AnalysisConfig | None, segments: list[Segment] | None,
             references: Sequence[tuple[float, float, ArrayLike]] | None) -> Analysis:
    cfg = config or AnalysisConfig()
    hyper = result.hyper
    params = result.parameters
    ts = streams.t - streams.t[0]
    segs = (list(segments) if segments is not None else
            interaction_segments(ts, streams.force_norm, hyper.force_threshold,
                                 cfg.merge_gap, cfg.min_duration))
    theta_r_at, source = _robot_theta(streams, result, cfg.robot_theta)
    logged_mode = streams.extras.get("mode")
    logged_modes = (np.asarray(logged_mode, dtype=np.int64) if logged_mode is not None
                    and np.shape(logged_mode) == (streams.n,) else None)
    info = result.info
    pe_T = cfg.pe_window or (hyper.window if hyper.window > 0 else 1.0)
    # the segments' samples as slices of the (ordered) clocks: no mask over the whole log
    # per segment
    run = _Run(task, streams, result, cfg, references, segs, ts, theta_r_at, logged_modes,
               bool(np.all(np.diff(result.t) >= 0)), bool(np.all(np.diff(ts) >= 0)),
               update_period(result.t), pe_T)
    series: dict[str, FloatArray] = {}

    def pe_series() -> None:
        """The PE series over the whole log (while the segments are reported)."""
        if info is not None:
            series.update(sliding_pe(result.t, info, np.flatnonzero(params.adapt), pe_T,
                                     cfg.pe_rel_tol))

    reports = _reports(run, cfg.workers, pe_series)
    return Analysis(reports, series, source)


def _segment_report(run: _Run, k: int) -> SegmentReport:
    """Segment ``k``'s verdicts: Theta at its end, the batch Theta*, PE, convergence."""
    task, streams, result, cfg = run.task, run.streams, run.result, run.cfg
    hyper, params, info = result.hyper, result.parameters, result.info
    names = list(params.names)
    seg = run.segs[k]
    sel_u = _within(result.t, seg, run.ordered_u)
    active = (np.unique(result.mode[sel_u]) if _count(sel_u) else np.array([], dtype=int))
    cols = sorted({i for md in active for i in task.modes[int(md)].index if params.adapt[i]})
    theta_u = result.theta[sel_u]
    if theta_u.shape[0]:
        theta_end = theta_u[-1].copy()
    else:
        theta_end = result.theta_at(np.array([seg.t_end]))[0]
    sel_s = _within(run.ts, seg, run.ordered_s)
    n_s = _count(sel_s)
    ccols = np.array(cols, dtype=np.int64)
    tu = result.t[sel_u]
    scaled = hyper.normalize or params.bounded
    u = params.normalize(theta_u)[:, ccols] if scaled else theta_u[:, ccols]
    span = params.span[ccols] if scaled else np.ones(ccols.size)
    seg_names = [names[i] for i in cols]
    est: BatchEstimate | None = None
    missing = ""
    if not cfg.estimate:
        missing = "analysis.estimate = false"
    elif n_s < 10:
        missing = f"{n_s} samples in the segment, fewer than 10"
    elif ccols.size:
        # Theta_r(t) and the modes at the fit's samples only (every stride-th)
        fit_rows = _part(sel_s, slice(0, None, fit_stride(n_s, MAX_SAMPLES)))
        est = estimate_theta_star(
            task, params, streams.x[sel_s], streams.xdot[sel_s], run.theta_r_at(fit_rows),
            run.modes_at(fit_rows), theta_end, alpha=cfg.alpha, max_samples=MAX_SAMPLES,
            t=run.ts[sel_s], wrench=streams.wrench[sel_s][:, streams.axis_index])
        if not est.success:
            missing = f"the fit of Eq. 8 failed: {est.message}"
        if task.settings.get("ds") == "polishing":
            est = nearest_ellipse(est, theta_end, params)
    at_bound = _at_bound(est, params, cfg.at_bound_tolerance, theta_end)
    if info is not None and ccols.size:
        G, T = gram(result.t, info, seg.t_start, seg.t_end, dt=run.dtau, ordered=run.ordered_u)
        Gavg = G[np.ix_(ccols, ccols)] / max(T, 1e-12)
    else:
        Gavg = np.zeros((ccols.size, ccols.size))
    alpha = est.alpha if est is not None and np.isfinite(est.alpha) else 1.0
    pe_avg = pe_report(Gavg, seg_names, delta=cfg.pe_delta, rel_tol=cfg.pe_rel_tol,
                       epsilon=hyper.rate, alpha=alpha)
    # Eq. 13: the worst window [t, t + T], against the same delta as the average
    ww = (worst_window(result.t, info, ccols, seg.t_start, seg.t_end, run.pe_seconds, dt=run.dtau,
                       ordered=run.ordered_u) if info is not None else None)
    pe = (pe_report(ww.gram, seg_names, delta=pe_avg.delta, epsilon=hyper.rate,
                    alpha=alpha) if ww is not None else pe_avg)
    gate = result.gate[sel_u]
    # Eq. 12: epsilon per second (hyper.rate) times alpha, while the gate is on
    rate_scale = hyper.rate * alpha * (float(gate.mean()) if gate.size else 0.0)
    unexc = np.zeros(ccols.size)
    for d in pe_avg.unexcited:
        unexc += np.array([d["direction"][n] ** 2 for n in seg_names])
    u_star = u_ci = None
    star_full: FloatArray | None = None
    if est is not None and est.success:
        star_full = est.theta_star
        th_s = est.theta_star[ccols]
        u_star = (th_s - params.lower[ccols]) / span if scaled else th_s
        u_ci = est.theta_star_ci[ccols] / span
    elif run.references is not None and ccols.size:
        ref = _reference(seg, run.references, params.p)
        if ref is not None:
            if task.settings.get("ds") == "polishing":
                ref = ellipse_form(ref, np.zeros(params.p), theta_end, params,
                                   params.adapt)[0]
            star_full = ref
            th_s = ref[ccols]
            u_star = (th_s - params.lower[ccols]) / span if scaled else th_s
            u_ci = np.zeros(ccols.size)
            missing = ""
        else:
            missing = "no reference Theta* overlaps the segment"
    tail = _noise_tail(n_s)
    noise = None
    if star_full is not None and tail is not None:
        rows = _part(sel_s, tail)  # Theta_r(t) and the modes at these samples only
        noise = _noise_floor(task, streams.x[rows], streams.xdot[rows], run.modes_at(rows),
                             star_full, run.theta_r_at(rows), alpha if est is not None else 1.0)
    conv = judge_convergence(
        tu, u, result.cost[sel_u], seg_names, span, u_star=u_star, u_ci=u_ci,
        at_bound=[n in at_bound for n in seg_names], G=Gavg, unexcited=unexc,
        rate_scale=rate_scale, epsilon=hyper.epsilon, noise_floor=noise, alpha=alpha,
        tolerance=cfg.settle_tolerance, hold=cfg.settle_hold, missing=missing)
    rates = (direction_rates(Gavg, seg_names, tu, u - u_star[None, :], rate_scale, u_ci)
             if u_star is not None and tu.size else [])
    return SegmentReport(
        seg, theta_end, seg_names, conv, pe, est, pe_avg,
        (ww.t_start, ww.t_end, ww.window) if ww is not None else None, rates, at_bound,
        tuple(names))
