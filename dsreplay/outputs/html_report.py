"""The self-contained HTML report of one fit (``DIR/report.html``).

The page carries its data as one JSON blob and draws every plot with the small inline SVG
plotting script in ``assets/plot.js`` (no CDN, no plotting library): zoom with the wheel or a
drag, pan with shift+drag, double-click to reset, hover for values. Long series are reduced to
at most :data:`MAX_POINTS` points per trace with min/max envelopes (every extreme is kept), so a
one-hour 500 Hz log gives a page of a few MB.

The figure data (desired velocity, the DS at each segment's end) is computed here and shared
with the rerun recording (:mod:`dsreplay.outputs.rerun_rec`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.adaptation.replay import ReplayResult
from dsreplay.analysis.analyze import Analysis
from dsreplay.ds.base import Task
from dsreplay.streams.series import Streams

FloatArray = NDArray[np.float64]

#: Points per trace on the page (min/max envelope beyond that).
MAX_POINTS = 5000
_CHUNK = 65536

ASSETS = Path(__file__).resolve().parent / "assets"


# --------------------------------------------------------------------------------------------
# Figure data shared with the rerun recording
# --------------------------------------------------------------------------------------------


def sample_times(streams: Streams) -> FloatArray:
    """Seconds from the first sample (the replay's clock)."""
    return np.asarray(streams.t - streams.t[0], dtype=np.float64)


def desired_velocity(task: Task, streams: Streams, result: ReplayResult) -> FloatArray:
    """(N, m) xdot_d = f(x_r; Theta(t)) of the active mode at every sample (zero-order hold)."""
    ts = sample_times(streams)
    x = streams.x
    n = int(ts.shape[0])
    out = np.empty((n, task.dim))
    if result.t.size == 0:
        i = np.zeros(n, dtype=np.int64)
        full = result.theta0[None, :]
        modes = np.zeros(1, dtype=np.int64)
    else:
        i = np.searchsorted(result.t, ts, side="right")  # 0: theta0, u + 1: after update u
        full = np.vstack([result.theta0[None, :], result.theta])
        modes = np.concatenate([result.mode[:1], result.mode])
    single = len(task.modes) == 1
    for a in range(0, n, _CHUNK):  # chunks keep the temporaries in cache
        b = min(n, a + _CHUNK)
        ii = i[a:b]
        if single:
            out[a:b] = np.real(task.velocity(x[a:b], full[ii], 0))
            continue
        md = modes[ii]
        for mode in np.unique(md):
            sel = np.flatnonzero(md == mode) + a
            out[sel] = np.real(task.velocity(x[sel], full[i[sel]], int(mode)))
    return out


def envelope(t: FloatArray, y: FloatArray, max_points: int = MAX_POINTS
             ) -> tuple[FloatArray, FloatArray]:
    """Reduce (t, y) to at most ``max_points`` points keeping each bucket's min and max.

    The points stay in time order, so the polyline is the min/max envelope of the full-rate
    signal: no spike is lost. NaNs are ignored within a bucket (all-NaN buckets give NaN).
    """
    n = int(t.shape[0])
    if n <= max_points:
        return t, y
    buckets = max(1, max_points // 2)
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    size = int(np.max(np.diff(edges)))
    # pad every bucket to the same size for a vectorised argmin/argmax
    idx = edges[:-1, None] + np.arange(size)[None, :]
    valid = idx < edges[1:, None]
    idx = np.minimum(idx, n - 1)
    vals = y[idx]
    lo = np.where(valid & np.isfinite(vals), vals, np.inf)
    hi = np.where(valid & np.isfinite(vals), vals, -np.inf)
    imin = idx[np.arange(buckets), np.argmin(lo, axis=1)]
    imax = idx[np.arange(buckets), np.argmax(hi, axis=1)]
    first = np.minimum(imin, imax)
    second = np.maximum(imin, imax)
    order = np.stack([first, second], axis=1).ravel()
    return t[order], y[order]


def stride(n: int, max_points: int) -> NDArray[np.int64]:
    """Evenly spaced indices (first and last included) to keep at most ``max_points``."""
    if n <= max_points:
        return np.arange(n, dtype=np.int64)
    # strictly increasing since the step (n - 1) / (max_points - 1) exceeds 1
    return np.linspace(0, n - 1, max(2, max_points)).round().astype(np.int64)


@dataclass(frozen=True)
class DSSnapshot:
    """The DS at one instant beside the real trajectory (the paper's Fig. 4/5 d-f).

    Attributes:
        label: "start" or "segment k".
        t: time of the snapshot [s]; t_from, t_to: the trajectory's window [s].
        theta: Theta in force; mode: the active DS (index into ``task.modes``).
        grid, vectors: (G, m) field points and f(grid; theta) of ``mode``.
        cycle: (n, 2) limit cycle of Theta (polishing) or None.
        targets: mode name -> (m,) attractor (pick-and-place).
        trajectory: (k, m) real trajectory in [t_from, t_to]; after: after t_to until the
            next interaction (the robot running the adapted DS alone).
        star_cycle, star_targets: the same for the batch Theta* (if estimated).
        truth_cycle, truth_targets: the same for the ground truth (if known).
    """

    label: str
    t: float
    t_from: float
    t_to: float
    theta: FloatArray
    mode: int
    grid: FloatArray
    vectors: FloatArray
    cycle: FloatArray | None
    targets: dict[str, FloatArray]
    trajectory: FloatArray
    after: FloatArray
    theta_star: FloatArray | None = None
    star_cycle: FloatArray | None = None
    star_targets: dict[str, FloatArray] = field(default_factory=dict)
    truth: FloatArray | None = None
    truth_cycle: FloatArray | None = None
    truth_targets: dict[str, FloatArray] = field(default_factory=dict)


def is_polishing(task: Task) -> bool:
    return task.settings.get("ds") == "polishing" or task.kind == "polishing"


def _cycle(task: Task, theta: FloatArray | None) -> FloatArray | None:
    if theta is None or not is_polishing(task):
        return None
    ds = task.modes[0].ds
    lc = getattr(ds, "limit_cycle", None)
    if lc is None:
        return None
    return np.asarray(lc(theta[list(task.modes[0].index)], 200), dtype=np.float64)


def _targets(task: Task, theta: FloatArray | None) -> dict[str, FloatArray]:
    if theta is None or task.switching != "attractor":
        return {}
    return {m.name: np.asarray(theta[list(m.index)], dtype=np.float64) for m in task.modes}


def plane_bounds(task: Task, streams: Streams, extra: list[FloatArray]) -> FloatArray:
    """[[xmin, xmax], [ymin, ymax]] of the trajectory and ``extra`` points, padded 10%."""
    x = streams.x[:, :2]
    pts = [np.nanmin(x, axis=0), np.nanmax(x, axis=0)]
    for e in extra:
        if e.size:
            pts += [np.nanmin(e[..., :2].reshape(-1, 2), axis=0),
                    np.nanmax(e[..., :2].reshape(-1, 2), axis=0)]
    arr = np.asarray(pts)
    lo, hi = arr.min(axis=0), arr.max(axis=0)
    span = np.maximum(hi - lo, 1e-3)
    centre = 0.5 * (lo + hi)
    half = 0.5 * span.max() * 1.1  # square box: equal aspect
    return np.array([[centre[0] - half, centre[0] + half], [centre[1] - half, centre[1] + half]])


def _truth_for(results: dict[str, Any] | None, t0: float, t1: float) -> FloatArray | None:
    gt = (results or {}).get("ground_truth") or {}
    best, overlap = None, 0.0
    for seg in gt.get("segments", []) or []:
        ov = min(t1, float(seg["t_end"])) - max(t0, float(seg["t_start"]))
        if ov > overlap and seg.get("theta_star") is not None:
            best, overlap = np.asarray(seg["theta_star"], dtype=np.float64), ov
    return best


def ds_snapshots(task: Task, streams: Streams, result: ReplayResult, analysis: Analysis,
                 results: dict[str, Any] | None = None, *, grid_n: int = 21,
                 max_points: int = 4000) -> tuple[list[DSSnapshot], FloatArray]:
    """The DS at the start and at each segment's end, and the common plane bounds."""
    ts = sample_times(streams)
    x = streams.x
    segs = analysis.segments
    theta0 = result.theta0
    mode0 = int(result.mode[0]) if result.mode.size else 0
    extra: list[FloatArray] = []
    thetas = [theta0] + [s.theta_end for s in segs]
    for th in thetas:
        c = _cycle(task, th)
        if c is not None:
            extra.append(c)
        extra += list(_targets(task, th).values())
    bounds = plane_bounds(task, streams, [np.atleast_2d(e) for e in extra])

    def window(a: float, b: float) -> FloatArray:
        lo, hi = np.searchsorted(ts, a, side="left"), np.searchsorted(ts, b, side="right")
        return np.asarray(x[lo:hi][stride(int(hi - lo), max_points)], dtype=np.float64)

    zfill = np.nanmean(x[:, 2:], axis=0) if task.dim > 2 else np.zeros(0)

    def field_at(theta: FloatArray, mode: int) -> tuple[FloatArray, FloatArray]:
        gx = np.linspace(bounds[0, 0], bounds[0, 1], grid_n)
        gy = np.linspace(bounds[1, 0], bounds[1, 1], grid_n)
        X, Y = np.meshgrid(gx, gy)
        pts = np.zeros((X.size, task.dim))
        pts[:, 0], pts[:, 1] = X.ravel(), Y.ravel()
        if task.dim > 2:
            m = task.modes[mode]
            target = theta[list(m.index)] if task.switching == "attractor" else None
            fill = (target[2:] if target is not None and target.size == task.dim
                    else zfill)
            pts[:, 2:] = fill
        vec = np.asarray(np.real(task.velocity(pts, theta, mode)), dtype=np.float64)
        return pts, vec

    snaps: list[DSSnapshot] = []
    first_start = segs[0].segment.t_start if segs else float(ts[-1])
    g, v = field_at(theta0, mode0)
    snaps.append(DSSnapshot("start", 0.0, 0.0, min(first_start, float(ts[-1])), theta0, mode0,
                            g, v, _cycle(task, theta0), _targets(task, theta0),
                            window(0.0, first_start), np.zeros((0, task.dim))))
    for k, rep in enumerate(segs):
        a, b = rep.segment.t_start, rep.segment.t_end
        nxt = segs[k + 1].segment.t_start if k + 1 < len(segs) else float(ts[-1])
        u_end = int(np.searchsorted(result.t, b, side="right")) - 1
        mode = int(result.mode[u_end]) if u_end >= 0 and result.t[u_end] >= a else mode0
        theta = np.asarray(rep.theta_end, dtype=np.float64)
        g, v = field_at(theta, mode)
        star = rep.estimate.theta_star if rep.estimate is not None else None
        truth = _truth_for(results, a, b)
        snaps.append(DSSnapshot(
            f"segment {k + 1}", b, a, b, theta, mode, g, v, _cycle(task, theta),
            _targets(task, theta), window(a, b), window(b, min(nxt, b + 30.0)),
            star, _cycle(task, star), _targets(task, star),
            truth, _cycle(task, truth), _targets(task, truth)))
    return snaps, bounds
