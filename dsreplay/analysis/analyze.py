"""Per-segment analysis of a replay: Theta at the end, convergence, Theta*, PE."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.adaptation.replay import ReplayResult
from dsreplay.analysis.convergence import Convergence, segment_convergence
from dsreplay.analysis.estimate import BatchEstimate, estimate_theta_star
from dsreplay.analysis.pe import PEReport, gram, pe_report, sliding_pe
from dsreplay.analysis.segments import Segment, interaction_segments
from dsreplay.ds.base import Task
from dsreplay.errors import ConfigError
from dsreplay.streams.series import Streams

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class AnalysisConfig:
    """Settings of :func:`analyze` (config section ``[analysis]``).

    Attributes:
        merge_gap, min_duration: segment hysteresis [s].
        settle_tolerance: convergence band in normalised units; settle_hold [s].
        pe_delta: absolute delta of Eq. 13 (None: ``pe_rel_tol`` times lambda_max: a
            direction excited 100x less than the strongest converges 100x slower).
        pe_window: sliding-window length for the PE series [s] (None: the law's window, at
            least 1 s).
        alpha: ``"fit"`` or a fixed blend rate for the batch estimate (Eq. 8).
        robot_theta: ``"auto"`` (logged Theta(t) if the log has it, else the replay's),
            ``"replay"``, ``"logged"`` or ``"fixed"`` (the robot did not adapt: Theta_0).
    """

    merge_gap: float = 0.5
    min_duration: float = 0.2
    settle_tolerance: float = 0.02
    settle_hold: float = 1.0
    pe_delta: float | None = None
    pe_rel_tol: float = 1e-2
    pe_window: float | None = None
    alpha: float | str = "fit"
    robot_theta: str = "auto"
    estimate: bool = True

    def __post_init__(self) -> None:
        for name in ("merge_gap", "min_duration", "settle_tolerance", "settle_hold",
                     "pe_rel_tol"):
            v = getattr(self, name)
            if (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                    or v < 0):
                raise ConfigError(f"analysis.{name}", f"must be a finite number >= 0, got "
                                  f"{v!r}")
        for name in ("pe_delta", "pe_window"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                                  or not math.isfinite(v) or v <= 0):
                raise ConfigError(f"analysis.{name}", f"must be omitted or a finite number "
                                  f"> 0, got {v!r}")
        if self.robot_theta not in ("auto", "replay", "logged", "fixed"):
            raise ConfigError("analysis.robot_theta", "must be auto, replay, logged or fixed")
        if self.alpha != "fit" and not (isinstance(self.alpha, int | float)
                                        and math.isfinite(self.alpha)
                                        and 0 < float(self.alpha) <= 1):
            raise ConfigError("analysis.alpha", f"must be 'fit' or in (0, 1], got "
                              f"{self.alpha!r}")


@dataclass(frozen=True)
class SegmentReport:
    segment: Segment
    theta_end: FloatArray
    adapted: list[str]
    convergence: Convergence
    pe: PEReport
    estimate: BatchEstimate | None

    def as_dict(self) -> dict[str, Any]:
        c = self.convergence
        pe = self.pe.as_dict()
        pe["observed_rate"] = c.observed_rate
        out: dict[str, Any] = {
            "t_start": self.segment.t_start,
            "t_end": self.segment.t_end,
            "theta_end": self.theta_end.tolist(),
            "adapted": self.adapted,
            "converged": c.converged,
            "convergence_time": c.convergence_time,
            "convergence": {"cost_start": c.cost_start, "cost_end": c.cost_end,
                            "tolerance": c.tolerance, "reason": c.reason},
            "pe": pe,
        }
        if self.estimate is not None:
            out["theta_star"] = self.estimate.theta_star.tolist()
            out["theta_star_ci"] = [None if not np.isfinite(v) else float(v)
                                    for v in self.estimate.theta_star_ci]
            out["estimate"] = self.estimate.as_dict()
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
    logged = streams.extras.get("theta")
    p = result.theta0.size
    if source in ("auto", "logged") and logged is not None and np.shape(logged) == (
            streams.n, p):
        return np.asarray(logged, dtype=np.float64), "logged"
    if source == "logged":
        raise ConfigError("analysis.robot_theta", "the log carries no Theta(t) stream")
    if source == "fixed":
        return np.tile(result.theta0, (streams.n, 1)), "fixed"
    return result.theta_at(streams.t - streams.t[0]), "replay"


def analyze(task: Task, streams: Streams, result: ReplayResult,
            config: AnalysisConfig | None = None, *,
            segments: list[Segment] | None = None) -> Analysis:
    """Segments, convergence, batch Theta* and PE for a replay over ``streams``.

    ``segments`` (seconds from the first sample), if given, replace the force-gate segments.
    """
    cfg = config or AnalysisConfig()
    hyper = result.hyper
    params = result.parameters
    ts = streams.t - streams.t[0]
    segs = (list(segments) if segments is not None else
            interaction_segments(ts, streams.force_norm, hyper.force_threshold,
                                 cfg.merge_gap, cfg.min_duration))
    theta_r, source = robot_theta_samples(streams, result, cfg.robot_theta)
    logged_mode = streams.extras.get("mode")
    modes_s = (np.asarray(logged_mode, dtype=np.int64) if logged_mode is not None
               and np.shape(logged_mode) == (streams.n,) else result.mode_at(ts))
    info = result.info
    names = list(params.names)
    reports = []
    for seg in segs:
        sel_u = seg.contains(result.t)
        active = (np.unique(result.mode[sel_u]) if sel_u.any() else np.array([], dtype=int))
        cols = sorted({i for md in active for i in task.modes[int(md)].index
                       if params.adapt[i]})
        ccols = np.array(cols, dtype=np.int64)
        tu = result.t[sel_u]
        theta_u = result.theta[sel_u]
        if theta_u.shape[0]:
            theta_end = theta_u[-1].copy()
        else:
            theta_end = result.theta_at(np.array([seg.t_end]))[0]
        u = (params.normalize(theta_u)[:, ccols] if hyper.normalize or params.bounded
             else theta_u[:, ccols])
        conv = segment_convergence(tu, u, result.cost[sel_u], tolerance=cfg.settle_tolerance,
                                   hold=cfg.settle_hold)
        est: BatchEstimate | None = None
        sel_s = seg.contains(ts)
        if cfg.estimate and sel_s.sum() >= 10:
            est = estimate_theta_star(task, params, streams.x[sel_s], streams.xdot[sel_s],
                                      theta_r[sel_s], modes_s[sel_s], theta_end,
                                      alpha=cfg.alpha)
        if info is not None and ccols.size:
            G, T = gram(result.t, info, seg.t_start, seg.t_end)
            Gavg = G[np.ix_(ccols, ccols)] / max(T, 1e-12)
        else:
            Gavg = np.zeros((ccols.size, ccols.size))
        alpha = est.alpha if est is not None and np.isfinite(est.alpha) else 1.0
        pe = pe_report(Gavg, [names[i] for i in cols], delta=cfg.pe_delta,
                       rel_tol=cfg.pe_rel_tol, epsilon=hyper.epsilon, alpha=alpha)
        reports.append(SegmentReport(seg, theta_end, [names[i] for i in cols], conv, pe, est))
    series: dict[str, FloatArray] = {}
    if info is not None:
        cols_all = np.flatnonzero(params.adapt)
        win = cfg.pe_window or max(1.0, hyper.window)
        series = sliding_pe(result.t, info, cols_all, win, cfg.pe_rel_tol)
    return Analysis(reports, series, source)
