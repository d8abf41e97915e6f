"""Diagnostics: the sentences of results.json's top-level ``warnings``.

Each check explains a result a user would otherwise find silent or puzzling, and names the
configuration key to change:

- no segment because ||F_ext|| never exceeded ``adaptation.force_threshold`` (with the largest
  force seen);
- the robot's workspace outside what the DS can express within ``task.params`` bounds;
- the DS unable to express the motion: a poor Eq. 8 fit (``estimate.rms_residual`` large
  against the motion's rms velocity);
- a force far from zero outside the interaction segments (a bias of the wrench);
- hyper-parameters far from the ones the log embeds (the robot's own law).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.analysis.analyze import Analysis
from dsreplay.analysis.segments import Segment
from dsreplay.ds.base import Task
from dsreplay.streams.series import Streams

FloatArray = NDArray[np.float64]

#: rms residual of Eq. 8 over rms velocity above which the DS is said not to express the motion
POOR_FIT = 0.3
#: ratio of a continuous hyper-parameter to the log's own above which it is "far"
FAR = 2.0


def _samples(ts: FloatArray, seg: Segment, ordered: bool) -> slice | NDArray[np.bool_]:
    """The samples of ``seg``: a slice of the non-decreasing clock ``ts`` (no mask over the
    whole log per segment), else the mask ``seg.contains(ts)``; both select the same."""
    if not ordered:
        return seg.contains(ts)
    return slice(int(np.searchsorted(ts, seg.t_start, "left")),
                 int(np.searchsorted(ts, seg.t_end, "right")))


def no_segment(t: FloatArray, force_norm: FloatArray, threshold: float) -> list[str]:
    """Why there is no segment: the largest force against the gate."""
    f = np.where(np.isfinite(force_norm), force_norm, -np.inf)
    if f.size == 0 or not np.isfinite(f).any():
        return ["no interaction segment: the wrench stream has no finite force (check "
                "streams.wrench)"]
    i = int(np.argmax(f))
    if f[i] > threshold:
        return [f"no interaction segment: ||F_ext|| exceeded adaptation.force_threshold = "
                f"{threshold:g} N only in blips shorter than analysis.min_duration"]
    return [f"no interaction segment: ||F_ext|| never exceeded adaptation.force_threshold = "
            f"{threshold:g} N (largest force seen: {f[i]:.3g} N at t = {t[i] - t[0]:.2f} s); "
            "lower adaptation.force_threshold or check the wrench stream (streams.wrench)"]


def _column_extremes(x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """x.min(axis=0), x.max(axis=0), column by column: the same numbers, 9x faster on a long
    (N, 2) array (numpy's reduction over the long axis of a narrow array is slow)."""
    cols = range(x.shape[1])
    return (np.array([x[:, k].min() for k in cols], dtype=np.float64),
            np.array([x[:, k].max() for k in cols], dtype=np.float64))


def workspace(task: Task, x: FloatArray) -> list[str]:
    """The robot's positions ``x`` (N, m) against what the DS can express within bounds.

    Polishing: the motion's centre must lie in the centre's bounds and its half-extent within
    radius * max semi-axis. Attractor tasks: each adapted target's box of bounds must come
    within 5 cm of the positions the robot visits."""
    if x.shape[0] < 2:
        return []
    lo_x, hi_x = _column_extremes(x)  # NaN (or inf) where a row has a gap
    if not (np.isfinite(lo_x).all() and np.isfinite(hi_x).all()):
        x = x[np.all(np.isfinite(x), axis=1)]  # the copy only where a row has a gap
        if x.shape[0] < 2:
            return []
        lo_x, hi_x = _column_extremes(x)
    p = task.parameters
    names = list(p.names)
    out: list[str] = []
    if task.settings.get("ds") == "polishing":
        centre = 0.5 * (lo_x + hi_x)
        half = 0.5 * float(np.max(hi_x - lo_x))
        for k, n in enumerate(("cx", "cy")):
            i = names.index(n)
            if not p.lower[i] <= centre[k] <= p.upper[i]:
                out.append(f"the robot's motion is centred at {n} = {centre[k]:.3g}, outside "
                           f"task.params.{n} = [{p.lower[i]:.3g}, {p.upper[i]:.3g}]: the DS "
                           "cannot express it (widen the bounds)")
        r0 = float(task.modes[0].ds.constants().get("radius", 1.0))
        amax = r0 * float(max(p.upper[names.index("a")], p.upper[names.index("b")]))
        if half > 1.5 * amax:
            out.append(f"the robot's motion spans +-{half:.3g} m, more than the largest "
                       f"ellipse the bounds allow ({amax:.3g} m: task.params.a/b max)")
        return out
    for mode in task.modes:
        idx = [i for i in mode.index if p.adapt[i]]
        if len(idx) != x.shape[1]:
            continue
        lo, hi = p.lower[idx], p.upper[idx]
        gap = np.maximum(0.0, np.maximum(lo - hi_x, lo_x - hi))
        if float(np.linalg.norm(gap)) > 0.05:
            out.append(f"target {mode.name!r}: its bounds (task.params / task.targets) lie "
                       f"{float(np.linalg.norm(gap)):.3g} m from every position the robot "
                       "visits: the DS cannot express the motion")
    return out


def poor_fit(analysis: Analysis, streams: Streams) -> list[str]:
    """Segments where Eq. 8 leaves a residual large against the motion itself."""
    out = []
    ts = streams.t - streams.t[0]
    ordered = bool(np.all(ts[1:] >= ts[:-1]))
    for k, rep in enumerate(analysis.segments):
        est = rep.estimate
        if est is None or not np.isfinite(est.rms_residual):
            continue
        v = streams.xdot[_samples(ts, rep.segment, ordered)]
        rms_v = float(np.sqrt(np.nanmean(v**2))) if v.size else 0.0
        if rms_v > 0 and est.rms_residual > POOR_FIT * rms_v:
            out.append(f"segment [{k}] ({rep.segment.t_start:.2f}-{rep.segment.t_end:.2f} s): "
                       f"Eq. 8 fits poorly (segments[{k}].estimate.rms_residual = "
                       f"{est.rms_residual:.3g} m/s, {100 * est.rms_residual / rms_v:.0f} % "
                       f"of the motion's rms velocity {rms_v:.3g} m/s): the DS may be unable "
                       "to express this motion (check task.kind and task.params)")
    return out


def quantile_at_most(v: FloatArray, q: float, bound: float) -> bool:
    """``np.quantile(v, q) <= bound`` (linear interpolation; ``v`` finite, not empty) from a
    count of the values at most ``bound`` (one pass instead of a partition): the quantile
    lies between the sorted values k and k + 1, k = floor(q (n - 1)), and numpy's
    interpolation stays between them; only where exactly k + 1 values are at most
    ``bound``, or q (n - 1) is within rounding of an integer (numpy's own index may fall on
    either side), does it take np.quantile itself."""
    h = q * (v.size - 1)
    if abs(h - round(h)) < 1e-9:
        return float(np.quantile(v, q)) <= bound
    k = int(np.floor(h))
    count = int(np.count_nonzero(v <= bound))
    if count >= k + 2:  # sorted v[k] <= v[k + 1] <= bound
        return True
    if count <= k:  # bound < sorted v[k]
        return False
    return float(np.quantile(v, q)) <= bound


def wrench_bias(analysis: Analysis, streams: Streams, threshold: float,
                key: str | None) -> list[str]:
    """A quiet-period force (outside every segment and under the gate) far from zero: its
    median and its 10 % quantile both above max(1 N, 0.2 * threshold)."""
    ts = streams.t - streams.t[0]
    quiet = streams.force_norm <= threshold
    ordered = bool(np.all(ts[1:] >= ts[:-1]))
    for rep in analysis.segments:
        sel = _samples(ts, rep.segment, ordered)
        if isinstance(sel, slice):
            quiet[sel] = False
        else:
            quiet &= ~sel
    w = streams.wrench
    ncol = min(3, w.shape[1])
    # the quiet force column by column (a mask of one strided column: 3x faster than a take
    # of the quiet rows of all six)
    f = [w[:, k][quiet] for k in range(ncol)]
    finite = np.isfinite(f[0])
    for k in range(1, ncol):  # the finite rows
        finite &= np.isfinite(f[k])
    if not finite.all():  # the second copy only where the wrench has a gap
        f = [c[finite] for c in f]
    if f[0].size < 10:
        return []
    floor = max(1.0, 0.2 * threshold)
    # a bias is there all the time: even the quietest tenth of the samples carries it (the
    # cheaper test first: it settles the usual log, whose quiet force is near zero); the
    # norm column by column, summed in np.linalg.norm's order: the same numbers, 3x faster
    sq = f[0] * f[0]
    for k in range(1, ncol):
        sq = sq + f[k] * f[k]
    norm_f = np.sqrt(sq)
    if quantile_at_most(norm_f, 0.1, floor):
        return []
    med = np.array([np.median(c) for c in f])  # np.median(axis=0)'s values, per column
    norm = float(np.linalg.norm(med))
    if norm <= floor:
        return []
    fix = (f"set {key} (the sensor's offset)" if key else
           "subtract the sensor's offset from the wrench before fitting")
    return [f"the force outside the interaction segments is far from zero (median "
            f"[{med[0]:.2f}, {med[1]:.2f}, {med[2]:.2f}] N, |{norm:.2f}| N, against "
            f"adaptation.force_threshold = {threshold:g} N): the wrench may carry a bias; "
            f"{fix}"]


def hyper_vs_embedded(hyper: Hyperparameters, embedded: Mapping[str, Any] | None
                      ) -> list[str]:
    """Hyper-parameters far from the ones the log embeds (``dsreplay.config``)."""
    if not embedded:
        return []
    emb = embedded.get("adaptation")
    if not isinstance(emb, Mapping):
        return []
    out = []
    for key, value in hyper.as_dict().items():
        if key not in emb:
            continue
        own = emb[key]
        if isinstance(value, bool | str) or key == "samples":
            far = value != own
        elif isinstance(own, int | float) and not isinstance(own, bool):
            a, b = float(value), float(own)
            far = (a > 0) != (b > 0) or (a > 0 and b > 0 and max(a / b, b / a) > FAR)
        else:
            continue
        if far:
            out.append(f"adaptation.{key} = {value!r} is far from the log's own {own!r} (the "
                       "robot's law, embedded in the log): the replay will not reproduce "
                       "the robot's Theta(t)")
    return out


def diagnose(task: Task, streams: Streams, analysis: Analysis, hyper: Hyperparameters, *,
             embedded: Mapping[str, Any] | None = None, bias_key: str | None = None,
             segments_given: bool = False, existing: Sequence[str] = ()) -> list[str]:
    """All diagnostics, in order: segments, workspace, fit, bias, hyper-parameters.

    ``existing``: warnings already given (the load's); the bias check is skipped when one of
    them already names ``streams.wrench_bias``."""
    out: list[str] = []
    if not analysis.segments and not segments_given:
        out += no_segment(streams.t, streams.force_norm, hyper.force_threshold)
    out += workspace(task, streams.x)
    out += poor_fit(analysis, streams)
    if not any("wrench_bias" in w for w in existing):
        out += wrench_bias(analysis, streams, hyper.force_threshold, bias_key)
    out += hyper_vs_embedded(hyper, embedded)
    return out
