"""The stream stage's compiled passes against the numpy code they replaced (issue 10).

``validate_streams``, ``align``, ``gap_stats``, ``prepare_wrench`` / ``quiet_bias`` and the
``Streams`` caches were rewritten as fused compiled passes (dsreplay/streams/_kernels.py)
that must give the same bits. The reference below is that numpy code as it stood before
(verbatim, only gathered here); the tests run both on hostile inputs -- spikes, NaN and inf,
far positions, a stray island of samples, jittered and foreign clocks, missing torque
columns, biased and rotated wrenches, cut extras -- and on small logs written by the real
writers (with tf), and compare every array bit for bit, every warning, note and info entry.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest_readers import write_robot_log
from numpy.typing import NDArray
from scipy.ndimage import median_filter
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from dsreplay.errors import DataError
from dsreplay.readers import ReadStats, Series, open_log
from dsreplay.streams import _kernels, load
from dsreplay.streams import align as new_align
from dsreplay.streams import validate as new_validate
from dsreplay.streams import wrench as new_wrench
from dsreplay.streams.align import GAP_FACTOR, OVERLAP_WARN, AlignInput, hold_index
from dsreplay.streams.select import StreamConfig
from dsreplay.streams.series import Streams
from dsreplay.streams.tf import TfTree
from dsreplay.streams.validate import Limits
from dsreplay.streams.wrench import (
    BIAS_WARN_FRACTION,
    GRAVITY,
    MIN_CLUSTER_FRACTION,
    QUIET_BLOCK_S,
    WrenchOptions,
)
from dsreplay.writers import TopicData, write_log

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "datasets" / "tf"))
from make_tf_log import read_source, write_tf_log

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]
SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "polishing.mcap"
T0_NS = 1_700_000_000_000_000_000


# -- the reference: the numpy code of dsreplay/streams before the compiled passes -----------
def ref_islands(t: FloatArray, limits: Limits) -> BoolArray:
    """True for clock samples in a small cluster cut off from the bulk by a long gap."""
    n = t.shape[0]
    bad = np.zeros(n, dtype=bool)
    if n < 3:
        return bad
    d = np.diff(t)
    med = float(np.median(d))
    gap = max(limits.time_gap, 1000.0 * med)
    cuts = np.flatnonzero(d > gap)
    if cuts.size == 0:
        return bad
    edges = np.concatenate([[0], cuts + 1, [n]])
    small = max(3, int(0.01 * n))
    for a, b in itertools.pairwise(edges):
        if b - a < small:
            bad[a:b] = True
    recorded = sum(float(t[b - 1] - t[a]) for a, b in itertools.pairwise(edges))
    if bad.all() or float(d[cuts].max()) > 10.0 * max(recorded, gap):
        # only small clusters, or a gap that dwarfs everything recorded (a zeroed or flipped
        # stamp field moved many samples by years): keep the largest cluster alone
        sizes = np.diff(edges)
        k = int(np.argmax(sizes))
        bad[:] = True
        bad[edges[k]:edges[k + 1]] = False
    return bad


def ref_spikes(t: FloatArray, x: FloatArray, limits: Limits) -> BoolArray:
    """Isolated jumps: farther from the 5-sample running median than a robot can move."""
    n = t.shape[0]
    if n < 5:
        return np.zeros(n, dtype=bool)
    ref = median_filter(x, size=(5, 1), mode="nearest")
    dev = np.linalg.norm(x - ref, axis=1)
    idx = np.arange(n)
    span = t[np.minimum(idx + 2, n - 1)] - t[np.maximum(idx - 2, 0)]
    return np.asarray(dev > np.maximum(limits.jump, limits.speed * span), dtype=bool)


def ref_nonfinite(a: FloatArray) -> BoolArray:
    return np.asarray(~np.isfinite(a).all(axis=1), dtype=bool)


def ref_norm(a: FloatArray) -> FloatArray:
    with np.errstate(over="ignore", invalid="ignore"):
        return np.asarray(np.sqrt(np.sum(np.square(a), axis=1)), dtype=np.float64)


def ref_reinterp(t: FloatArray, a: FloatArray, bad: BoolArray) -> FloatArray:
    """``a`` with its ``bad`` rows replaced by linear interpolation over the good rows."""
    good = ~bad
    out = a.copy()
    for j in range(a.shape[1]):
        out[bad, j] = np.interp(t[bad], t[good], a[good, j])
    return out


def ref_fill_runs(a: NDArray[Any], bad: BoolArray) -> NDArray[Any]:
    """Hold the previous good value over ``bad`` rows (the next one before the first)."""
    n = bad.shape[0]
    idx = np.where(~bad, np.arange(n), -1)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.flatnonzero(~bad)[0])
    idx[idx < 0] = first
    return np.asarray(a[idx])


# the bookkeeping (counts, the message, the too-few check) is not what the compiled passes
# replaced: the reference uses the library's own
ref_count = new_validate._count
ref_describe = new_validate._describe
ref_too_few = new_validate._too_few


def ref_validate_streams(streams: Streams, limits: Limits | Mapping[str, Any] | None = None
                     ) -> tuple[Streams, list[str]]:
    """Check every numeric stream; returns cleaned streams and at most one warning.

    Raises:
        DataError: a stream with too little left (fewer than ``min_samples`` pose samples,
            or more than ``max_rejected`` of a stream rejected).
    """
    lim = Limits.from_mapping(limits)
    n0 = streams.n
    t = np.asarray(streams.t, dtype=np.float64)
    pos = np.asarray(streams.position, dtype=np.float64)
    rejected: dict[str, dict[str, int]] = {}

    island = ref_islands(t, lim)
    nonfinite = ref_nonfinite(pos)
    with np.errstate(invalid="ignore"):
        far = ~nonfinite & (ref_norm(np.nan_to_num(pos, posinf=0.0, neginf=0.0)) > lim.position)
    ok = ~(island | nonfinite | far)
    jump = np.zeros(n0, dtype=bool)
    if ok.all() and n0 >= 5:  # H11: no copies of a clean log
        jump = ref_spikes(t, pos, lim)
    elif ok.sum() >= 5:
        jump[ok] = ref_spikes(t[ok], pos[ok], lim)
    bad_pose = island | nonfinite | far | jump
    why = ref_count(time=island, nonfinite=nonfinite, magnitude=far, jump=jump)
    if why:
        rejected["pose"] = {"samples": int(bad_pose.sum()), **why}
        ref_too_few("pose", int(bad_pose.sum()), n0, int((~bad_pose).sum()), lim,
                 ref_describe({"pose": rejected["pose"]}))
    keep = ~bad_pose
    all_kept = bool(keep.all())

    wrench = np.asarray(streams.wrench, dtype=np.float64)  # H11: copied where it is changed
    finite_cols = np.asarray(np.isfinite(wrench if all_kept else wrench[keep]).any(axis=0))
    present = [j for j in range(6) if finite_cols[j]]
    w_bad = np.zeros(n0, dtype=bool)
    w_nonfinite = ~np.isfinite(wrench[:, present]).all(axis=1) if present else w_bad
    fcols = [j for j in present if j < 3]
    tcols = [j for j in present if j >= 3]
    with np.errstate(invalid="ignore"):
        w_force = (ref_norm(np.nan_to_num(wrench[:, fcols])) > lim.force) if fcols else w_bad
        w_torque = (ref_norm(np.nan_to_num(wrench[:, tcols])) > lim.torque) if tcols else w_bad
    w_bad = (w_nonfinite | w_force | w_torque) & keep
    velocity = None if streams.velocity is None else np.asarray(streams.velocity,
                                                                dtype=np.float64)
    v_bad = np.zeros(n0, dtype=bool)
    if velocity is not None:
        v_nonfinite = ref_nonfinite(velocity)
        with np.errstate(invalid="ignore"):
            v_fast = ref_norm(np.nan_to_num(velocity)) > lim.speed
        v_bad = (v_nonfinite | v_fast) & keep
        if v_bad.any():
            rejected["twist"] = {"samples": int(v_bad.sum()),
                                 **ref_count(nonfinite=v_nonfinite & keep, magnitude=v_fast & keep)}
    if w_bad.any():
        rejected["wrench"] = {"samples": int(w_bad.sum()),
                              **ref_count(nonfinite=w_nonfinite & keep, force=w_force & keep,
                                       torque=w_torque & keep)}
    n = int(keep.sum())
    for name, bad in (("wrench", w_bad), ("twist", v_bad)):
        if bad.any():
            ref_too_few(name, int(bad.sum()), n, n - int(bad.sum()), lim,
                     ref_describe({name: rejected[name]}))
    tk = t[keep]
    if w_bad.any():
        wrench = wrench.copy()
        sub = wrench[keep]
        sub[:, present] = ref_reinterp(tk, sub[:, present], w_bad[keep])
        wrench[keep] = sub
    if velocity is not None and v_bad.any():
        velocity = velocity.copy()
        velocity[keep] = ref_reinterp(tk, velocity[keep], v_bad[keep])

    warnings: list[str] = []
    extras: dict[str, NDArray[Any]] = {}
    for name, arr in streams.extras.items():
        a = np.asarray(arr)
        if a.shape[:1] != (n0,) or a.dtype.kind not in "fiub":
            extras[name] = arr if a.shape[:1] != (n0,) else a[keep]
            continue
        a = a if all_kept else a[keep]
        af = a.astype(np.float64, copy=False).reshape(n, -1)
        with np.errstate(invalid="ignore"):
            e_bad = ref_nonfinite(af) | (np.abs(np.nan_to_num(af)) > lim.extra).any(axis=1)
        if not e_bad.any():
            extras[name] = a
            continue
        rejected[f"extra:{name}"] = {"samples": int(e_bad.sum()),
                                     "missing or impossible": int(e_bad.sum())}
        if e_bad.all() or e_bad.sum() > lim.fill * n:
            warnings.append(f"extra {name}: {int(e_bad.sum())} of {n} samples missing or "
                            "impossible; not used")
            continue
        extras[name] = ref_fill_runs(a, e_bad)
    orientation = streams.orientation
    if orientation is not None:
        o = np.asarray(orientation, dtype=np.float64)[keep]
        o_bad = ref_nonfinite(o)
        orientation = None if o_bad.all() else (ref_fill_runs(o, o_bad) if o_bad.any() else o)

    info = dict(streams.info)
    info["rejected"] = rejected
    if rejected:
        warnings.insert(0, "samples rejected as damaged, or filled where an extra does not "
                        "cover the clock (results.json streams.rejected): "
                        + ref_describe(rejected))
    if n == n0 and not rejected:
        return replace(streams, info=info), warnings
    t_new = t[keep]
    shift = float(t_new[0])
    info["t0_ns"] = int(info.get("t0_ns", round(streams.t0 * 1e9))) + round(shift * 1e9)
    out = Streams(t=t_new - shift, position=np.ascontiguousarray(pos[keep]),
                  wrench=np.ascontiguousarray(wrench[keep]),
                  velocity=None if velocity is None else np.ascontiguousarray(velocity[keep]),
                  axes=streams.axes, t0=streams.t0 + shift, orientation=orientation,
                  extras=extras, info=info)
    return out, warnings


def ref_gap_stats(t_ns: IntArray) -> dict[str, float | int | None]:
    """Median period, rate, max gap and the count of gaps > GAP_FACTOR x median [s, Hz]."""
    if t_ns.shape[0] < 2:
        return {"median_period": None, "rate": None, "max_gap": None, "n_gaps": 0,
                "duration": 0.0}
    d = np.diff(t_ns).astype(np.float64) / 1e9
    med = float(np.median(d))
    return {
        "median_period": med,
        "rate": (1.0 / med) if med > 0 else None,
        "max_gap": float(d.max()),
        "n_gaps": int((d > GAP_FACTOR * med).sum()) if med > 0 else 0,
        "duration": float(t_ns[-1] - t_ns[0]) / 1e9,
    }


def ref_same_clock(src_ns: IntArray, dst_ns: IntArray) -> slice | None:
    """The slice of ``src_ns`` equal to ``dst_ns`` where the destination clock is a run of the
    source's own stamps (a sensor logged on the pose's clock) and the source's stamps strictly
    increase (np.interp then finds each x at its own xp[j]), else None."""
    n = dst_ns.shape[0]
    if n == 0 or src_ns.shape[0] < n or not bool(np.all(np.diff(src_ns) > 0)):
        return None
    i0 = int(np.searchsorted(src_ns, dst_ns[0], side="left"))
    if i0 + n > src_ns.shape[0] or not np.array_equal(src_ns[i0:i0 + n], dst_ns):
        return None
    return slice(i0, i0 + n)


def ref_interp_linear(src_ns: IntArray, values: FloatArray, dst_ns: IntArray, origin: int
                  ) -> FloatArray:
    """Linear interpolation per column; NaN outside the source range."""
    same = ref_same_clock(src_ns, dst_ns)
    if same is not None:  # np.interp returns fp[j] where x == xp[j]: the same values, copied
        return np.array(values[same], dtype=np.float64, order="C")
    x = (dst_ns - origin).astype(np.float64)
    xp = (src_ns - origin).astype(np.float64)
    out = np.empty((dst_ns.shape[0], values.shape[1]), dtype=np.float64)
    for j in range(values.shape[1]):
        out[:, j] = np.interp(x, xp, values[:, j], left=np.nan, right=np.nan)
    return out


def ref_interp_quaternion(src_ns: IntArray, q: FloatArray, dst_ns: IntArray) -> FloatArray:
    """Normalised linear interpolation (nlerp) of xyzw quaternions, hemisphere-aligned."""
    q = np.asarray(q, dtype=np.float64).copy()
    for i in range(1, q.shape[0]):  # flip to the hemisphere of the previous sample
        if float(np.dot(q[i], q[i - 1])) < 0.0:
            q[i] = -q[i]
    out = ref_interp_linear(src_ns, q, dst_ns, int(src_ns[0]) if src_ns.shape[0] else 0)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        return np.asarray(out / norm, dtype=np.float64)


def ref_cols(s: Series, names: tuple[str, ...]) -> FloatArray:
    idx = [s.columns.index(n) for n in names if n in s.columns]
    return np.ascontiguousarray(s.values[:, idx])


def ref_extra(s: Series, clock: IntArray, origin: int) -> tuple[NDArray[Any], list[str]]:
    notes: list[str] = []
    discrete = s.kind == "string" or s.msgtype in ("std_msgs/msg/Int32", "std_msgs/msg/Int64")
    if discrete:
        idx = hold_index(s.t_ns, clock)
        ok = idx >= 0
        if s.kind == "string":
            text = np.asarray(s.text, dtype=object)
            out_s = np.full(clock.shape[0], "", dtype=object)
            out_s[ok] = text[idx[ok]]
            return out_s, notes
        vals = s.values[:, 0]
        out_f = np.full(clock.shape[0], np.nan)
        out_f[ok] = vals[idx[ok]]
        return out_f, notes
    if s.kind == "twist":  # a velocity extra (e.g. xdot_d): its linear part, (N, 3)
        return ref_interp_linear(s.t_ns, ref_cols(s, ("vx", "vy", "vz")), clock, origin), notes
    if s.kind == "pose" and s.has("qx", "qy", "qz", "qw"):
        pos = ref_interp_linear(s.t_ns, ref_cols(s, ("x", "y", "z")), clock, origin)
        quat = ref_interp_quaternion(s.t_ns, ref_cols(s, ("qx", "qy", "qz", "qw")), clock)
        return np.hstack([pos, quat]), notes
    out = ref_interp_linear(s.t_ns, s.values, clock, origin)
    return (out[:, 0] if out.shape[1] == 1 else out), notes


def ref_align(inp: AlignInput) -> tuple[Streams, list[str]]:
    """Align the streams on the pose clock; returns the Streams and warnings."""
    pose, wrench, twist = inp.pose, inp.wrench, inp.twist
    warnings: list[str] = []
    ranges = {"pose": (pose.t_ns[0], pose.t_ns[-1]), "wrench": (wrench.t_ns[0], wrench.t_ns[-1])}
    if twist is not None:
        ranges["twist"] = (twist.t_ns[0], twist.t_ns[-1])
    lo = int(max(r[0] for r in ranges.values()))
    hi = int(min(r[1] for r in ranges.values()))
    if hi <= lo:
        spans = ", ".join(f"{k} {a / 1e9:.3f}..{b / 1e9:.3f} s" for k, (a, b) in ranges.items())
        raise DataError(
            f"the streams do not overlap in time ({spans}); they may use different clocks: "
            "try streams.time_source = \"log\" (--set streams.time_source=log) or check the "
            "topics")
    keep: slice | NDArray[np.bool_]
    if bool(np.all(np.diff(pose.t_ns) >= 0)):  # ordered stamps: the overlap is a run (a view)
        keep = slice(int(np.searchsorted(pose.t_ns, lo, "left")),
                     int(np.searchsorted(pose.t_ns, hi, "right")))
    else:
        keep = (pose.t_ns >= lo) & (pose.t_ns <= hi)
    clock = pose.t_ns[keep]
    if clock.shape[0] < 2:
        raise DataError(f"only {clock.shape[0]} pose samples lie in the overlap of the streams "
                        f"({(hi - lo) / 1e9:.3f} s); need at least 2")
    origin = int(clock[0])
    n = clock.shape[0]
    pose_v = pose.values[keep]
    position = np.ascontiguousarray(pose_v[:, [pose.columns.index(c) for c in ("x", "y", "z")]])
    orientation = None
    if pose.has("qx", "qy", "qz", "qw"):
        q = pose_v[:, [pose.columns.index(c) for c in ("qx", "qy", "qz", "qw")]]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            norm = np.linalg.norm(q, axis=1, keepdims=True)
            orientation = np.ascontiguousarray(q / norm)
    w = np.full((n, 6), np.nan)
    names = ("fx", "fy", "fz", "tx", "ty", "tz")
    have = [c for c in names if c in wrench.columns]
    same = ref_same_clock(wrench.t_ns, clock)
    if same is not None:  # the wrench on the pose's clock: its values, no interpolation
        for c in have:
            w[:, names.index(c)] = wrench.values[same, wrench.columns.index(c)]
    else:
        w_i = ref_interp_linear(wrench.t_ns, ref_cols(wrench, tuple(have)), clock, origin)
        for j, c in enumerate(have):
            w[:, names.index(c)] = w_i[:, j]
    if len(have) < 6:
        missing = ", ".join(c for c in names if c not in have)
        warnings.append(f"wrench {wrench.topic} has no {missing}: those columns are NaN")
    velocity = None
    extras: dict[str, NDArray[Any]] = {}
    if twist is not None:
        velocity = ref_interp_linear(twist.t_ns, ref_cols(twist, ("vx", "vy", "vz")), clock, origin)
        if twist.has("wx", "wy", "wz"):
            extras["angular_velocity"] = ref_interp_linear(
                twist.t_ns, ref_cols(twist, ("wx", "wy", "wz")), clock, origin)
    extra_cols: dict[str, list[str]] = {}
    for name in sorted(inp.extras):
        s = inp.extras[name]
        arr, notes = ref_extra(s, clock, origin)
        extras[name] = arr
        extra_cols[name] = (["text"] if s.kind == "string" else ["vx", "vy", "vz"]
                            if s.kind == "twist" else list(s.columns))
        warnings.extend(f"extra {name}: {x}" for x in notes)
        if s.t_ns[0] > clock[0] or s.t_ns[-1] < clock[-1]:
            warnings.append(f"extra {name} ({s.topic}) covers {s.t_ns[0] / 1e9:.3f}.."
                            f"{s.t_ns[-1] / 1e9:.3f} s, not the whole clock: outside it is "
                            "NaN (numbers) or held (modes)")
    gaps = {"pose": ref_gap_stats(pose.t_ns), "wrench": ref_gap_stats(wrench.t_ns)}
    if twist is not None:
        gaps["twist"] = ref_gap_stats(twist.t_ns)
    for k, g in gaps.items():
        med, mx = g["median_period"], g["max_gap"]
        if isinstance(med, float) and isinstance(mx, float) and med > 0 and mx > 10 * med:
            warnings.append(f"{k} has a {mx:.3f} s gap ({mx / med:.0f}x its median period "
                            f"{med * 1e3:.2f} ms); values across it are interpolated")
    pr, wr = gaps["pose"]["rate"], gaps["wrench"]["rate"]
    if isinstance(pr, float) and isinstance(wr, float) and wr < 0.5 * pr:
        warnings.append(f"wrench at {wr:.1f} Hz is interpolated onto the {pr:.1f} Hz pose clock")
    overlap = (hi - lo) / 1e9
    span = inp.log_span
    if span and span > 0 and overlap < OVERLAP_WARN * span:
        warnings.append(f"the streams overlap for {overlap:.3f} s of a {span:.3f} s log "
                        f"({100 * overlap / span:.0f}%); the rest is clipped")
    info: dict[str, Any] = {
        "rates": {k: g["rate"] for k, g in gaps.items()},
        "gaps": gaps,
        "overlap": {"start": lo / 1e9, "end": hi / 1e9, "duration": overlap,
                    "log_span": span},
        "clipped": {"pose_before": int((pose.t_ns < lo).sum()),
                    "pose_after": int((pose.t_ns > hi).sum())},
        "clock": "pose",
        "t0_ns": origin,
        "extras_columns": extra_cols,
    }
    streams = Streams(
        t=(clock - origin).astype(np.float64) / 1e9, position=position, wrench=w,
        velocity=velocity, axes=tuple(inp.axes), t0=origin / 1e9, orientation=orientation,
        extras=extras, info=info,
    )
    return streams, warnings


def ref_quiet_bias(wrench: FloatArray, t: FloatArray, gate: float) -> tuple[FloatArray, int]:
    """Bias (6,) estimated from the quiet periods of ``wrench`` (N, 6) and how many samples
    it rests on (torque NaN where the wrench has none)."""
    n = wrench.shape[0]
    f = wrench[:, :3]
    if n < 4:
        return np.nanmedian(wrench, axis=0), n
    span = float(t[-1] - t[0])
    w = int(np.clip(round(QUIET_BLOCK_S * (n - 1) / span) if span > 0 else 5, 3, n // 2))
    k = n // w
    blocks = f[: k * w].reshape(k, w, 3)
    if np.isfinite(blocks).all():  # the same values as the nan-functions, at half the cost
        spread = np.sqrt(np.sum(np.var(blocks, axis=1), axis=1))
        med = np.median(blocks, axis=1)
    else:
        spread = np.sqrt(np.nansum(np.nanvar(blocks, axis=1), axis=1))
        med = np.nanmedian(blocks, axis=1)
    calm = np.flatnonzero(spread <= np.nanmedian(spread))
    if calm.shape[0] > 1500:  # pairwise distances below: bound the work (18 MB)
        calm = calm[np.linspace(0, calm.shape[0] - 1, 1500).astype(int)]
    m = med[calm]
    m = m[np.isfinite(m).all(axis=1)]
    if m.shape[0] == 0:
        return np.full(6, np.nan), 0
    radius = 0.25 * max(gate, 1e-6)
    near = cdist(m, m) <= radius
    # Of the clusters of calm blocks with enough support, the one of least force: a human
    # who holds a steady push for most of the log forms a dense cluster too, but nobody
    # touching the robot is the calm state nearest zero (a bias shifts every state alike).
    support = near.sum(axis=1)
    centres = (near.astype(np.float64) @ m) / support[:, None]
    ok = support >= max(3, int(np.ceil(MIN_CLUSTER_FRACTION * m.shape[0])))
    if not ok.any():
        ok = support == support.max()
    cand = np.flatnonzero(ok)
    best = int(cand[np.argmin(np.linalg.norm(centres[cand], axis=1))])
    b = centres[best]
    quiet = np.ones(n, dtype=bool)
    for _ in range(5):
        quiet = np.linalg.norm(f - b, axis=1) < 0.5 * gate
        if quiet.sum() < 4:
            break
        nb = np.median(f[quiet], axis=0)
        if np.allclose(nb, b, atol=1e-9):
            break
        b = nb
    q = quiet if quiet.sum() >= 4 else np.ones(n, dtype=bool)
    tb = (np.median(wrench[q, 3:], axis=0) if np.isfinite(wrench[q, 3:]).all()
          else np.full(3, np.nan))
    return np.concatenate([b, tb]), int(q.sum())


def ref_fmt(v: Sequence[float] | FloatArray) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"


def ref_prepare_wrench(series: Series, tree: TfTree | None, base: str | None,
                   opts: WrenchOptions) -> tuple[Series, list[str], list[str], dict[str, Any]]:
    """Bias, tool weight and frame of the wrench series.

    Returns the new series (frame_id = the base when rotated), notes (what was done),
    warnings, and a JSON-ready summary for ``Streams.info["wrench"]``."""
    frame = series.frame_id.strip().strip("/")
    base_n = base.strip().strip("/") if base else None
    w = np.array(series.values, dtype=np.float64)
    if w.shape[1] == 3:
        w = np.column_stack([w, np.full((w.shape[0], 3), np.nan)])
    notes: list[str] = []
    warnings: list[str] = []
    info: dict[str, Any] = {"topic": series.topic, "frame_logged": frame, "frame": frame,
                            "rotated": False, "bias": None, "bias_source": "none",
                            "tool_mass": opts.tool_mass}
    rot: Rotation | None = None
    can_rotate = (tree is not None and base_n is not None and frame and frame != base_n
                  and frame in tree and base_n in tree and tree.root(frame) == tree.root(base_n))
    if opts.frame == "auto" and can_rotate:
        assert tree is not None and base_n is not None
        rot = tree.rotation(frame, base_n, series.t_ns)
    elif opts.frame == "auto" and frame and base_n and frame != base_n:
        where = "in the tf tree" if tree is not None and tree.edges else "(the log has no tf)"
        warnings.append(f"wrench {series.topic}: frame_id {frame!r} differs from the base "
                        f"frame {base_n!r} and no transform links them {where}: used as logged")
    topic = series.topic
    if opts.tool_mass:
        g_s = (rot.inv().apply(opts.tool_mass * GRAVITY) if rot is not None
               else np.broadcast_to(opts.tool_mass * GRAVITY, (w.shape[0], 3)))
        w[:, :3] -= g_s
        w[:, 3:] -= np.cross(np.asarray(opts.tool_com), g_s)
        notes.append(f"wrench {topic}: removed the tool's weight ({opts.tool_mass:g} kg, "
                     f"centre of mass {ref_fmt(opts.tool_com)} m in {frame or 'the sensor frame'})")
    if opts.bias == "auto":
        b, nq = ref_quiet_bias(w, series.t, opts.gate)
        w -= np.nan_to_num(b)
        info.update(bias=[float(x) for x in b], bias_source="auto", quiet_samples=nq)
        notes.append(f"wrench {topic}: bias {ref_fmt(b[:3])} N"
                     + (f", {ref_fmt(b[3:])} N m" if np.isfinite(b[3:]).all() else "")
                     + f" (streams.wrench_bias = \"auto\", from {nq} quiet samples below half "
                     f"the {opts.gate:g} N gate) removed in {frame or 'the logged frame'}")
    elif isinstance(opts.bias, tuple):
        b = np.zeros(6)
        b[: len(opts.bias)] = opts.bias
        w -= b
        info.update(bias=[float(x) for x in b], bias_source="config")
        notes.append(f"wrench {topic}: bias {ref_fmt(b[:3])} N (streams.wrench_bias) removed")
    else:
        b, nq = ref_quiet_bias(w, series.t, opts.gate)
        fb = float(np.linalg.norm(b[:3]))
        if fb > BIAS_WARN_FRACTION * opts.gate:
            opened = (" -- above the gate, which then stays open whenever nobody touches "
                      "the robot" if fb > opts.gate else "")
            warnings.append(f"wrench {topic}: the force in quiet periods is {ref_fmt(b[:3])} N "
                            f"(|F| = {fb:.3g} N, gate {opts.gate:g} N){opened}; a sensor bias? "
                            "set streams.wrench_bias = \"auto\" (or [fx, fy, fz])")
    if rot is not None:
        w[:, :3] = rot.apply(w[:, :3])
        if np.isfinite(w[:, 3:]).all():
            w[:, 3:] = rot.apply(w[:, 3:])
        info.update(rotated=True, frame=base_n)
        notes.append(f"wrench {topic}: rotated from {frame!r} into the base frame {base_n!r} "
                     "through tf (streams.wrench_frame = \"auto\"; \"as-logged\" keeps the "
                     "sensor's axes)")
    if series.values.shape[1] == 3:
        w = w[:, :3]
    out = replace(series, values=np.ascontiguousarray(w),
                  frame_id=base_n if rot is not None and base_n else series.frame_id)
    return out, notes, warnings, info


# -- comparing ------------------------------------------------------------------------------
def same(a: Any, b: Any, where: str = "") -> None:
    """``a`` and ``b`` equal to the bit: arrays (dtype, shape, bytes; NaN where NaN), dicts,
    lists, floats (NaN equals NaN), everything else by ``==`` and type."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), where
        assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype, a.shape,
                                                           b.shape)
        if a.dtype.kind == "O":
            assert a.tolist() == b.tolist(), where
        else:
            assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes(), where
    elif isinstance(a, Mapping):
        assert isinstance(b, Mapping) and list(a) == list(b), (where, list(a), list(b))
        for k in a:
            same(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), (where, a, b)
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and np.isnan(a):
        assert isinstance(b, float) and np.isnan(b), where
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


def same_streams(a: Streams, b: Streams) -> None:
    for name in ("t", "position", "wrench", "velocity", "orientation", "axes", "t0", "extras",
                 "info"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
        else:
            same(x, y, name)


def ref_force_norm(s: Streams) -> FloatArray:
    f = np.nan_to_num(s.wrench[:, :3])
    return np.asarray(np.sqrt(np.einsum("ij,ij->i", f, f)), dtype=np.float64)


# -- hostile inputs, with their own generator -----------------------------------------------
def _series(t_ns: IntArray, values: FloatArray, columns: tuple[str, ...], kind: str,
            msgtype: str, topic: str, frame: str = "base") -> Series:
    return Series(t=t_ns / 1e9, values=values, columns=columns, topic=topic, msgtype=msgtype,
                  frame_id=frame, kind=kind, stats=ReadStats(), t_ns=t_ns)  # type: ignore[arg-type]


def clock(rng: np.random.Generator, n: int, rate: float, jitter: float, start: int = 0
          ) -> IntArray:
    """n stamps at ``rate`` with a uniform jitter of ``jitter`` periods, strictly increasing."""
    period = 1e9 / rate
    steps = np.maximum(1, np.round(period * (1 + jitter * rng.uniform(-1, 1, n - 1))))
    return T0_NS + start + np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)


def hostile(seed: int, *, same_clock: bool = True, jitter: float = 0.0, torque: bool = True,
            quaternion: bool = True, twist: bool = False, extras: bool = False,
            damage: bool = True, island: bool = False, n: int = 3000) -> AlignInput:
    """Pose, wrench (and twist, extras) as the readers hand them over, with damage: spikes,
    NaN / inf rows, far positions, huge forces and torques, fast velocities, cut extras."""
    rng = np.random.default_rng(seed)
    rate = 500.0
    t_p = clock(rng, n, rate, jitter)
    if island:  # a few samples of both streams 30 s after the rest (a flipped stamp bit)
        t_p[-6:] += 30_000_000_000
    s = (t_p - t_p[0]) / 1e9
    pos = np.column_stack([0.4 + 0.1 * np.cos(s), 0.1 * np.sin(1.3 * s), 0.2 + 0.01 * s])
    pos += 1e-4 * rng.normal(size=pos.shape)
    pos = np.round(pos, 4)  # ties in the running medians
    cols: tuple[str, ...] = ("x", "y", "z")
    if quaternion:
        pos = np.column_stack([pos, rng.normal(size=(n, 4))])
        cols += ("qx", "qy", "qz", "qw")
    if damage:
        k = rng.choice(np.arange(5, n - 5), 40, replace=False)
        pos[k[:10], :3] += rng.normal(scale=0.3, size=(10, 3))  # isolated jumps
        pos[k[10:13], 1] = np.nan
        pos[k[13], 0] = np.inf
        pos[k[14:16], 2] = 1e300  # a flipped exponent bit
        pos[k[16:18], 0] += 0.04  # below the jump limit: kept
        pos[k[19], :3] = (3.0, 4.0, 0.0)  # exactly at the 5 m limit: kept
        pos[k[20], :3] = (3.0, 4.0, 1e-7)  # just beyond it
        if quaternion:
            pos[k[18], 3] = np.nan
    pose = _series(t_p, pos, cols, "pose", "geometry_msgs/msg/PoseStamped", "/pose")
    if same_clock:
        t_w = t_p.copy()
    else:  # another sensor: its own rate and jitter, starting a little later
        m = int(n * 1.7)
        t_w = clock(rng, m, rate * 1.7, 0.2, start=3_000_000)
        if island:
            t_w[-8:] += 30_000_000_000
    sw = (t_w - t_w[0]) / 1e9
    force = 12 * np.clip(np.sin(0.7 * sw), 0, None)[:, None] * np.array([0.3, -0.5, 0.8])
    w = np.column_stack([force, 0.1 * force[:, ::-1]]) + np.array([1.5, -2.0, 0.7, 0.1, 0, 0])
    w += 0.2 * rng.normal(size=w.shape)
    if damage:
        k = rng.choice(np.arange(w.shape[0]), 12, replace=False)
        w[k[:3], 1] = np.nan
        w[k[3], 4] = -np.inf
        w[k[4:6], 0] = 1e5
        w[k[6], 5] = 5e3
        w[k[7], :3] = (3e3, 4e3, 0.0)  # exactly at the 5000 N limit: kept
        w[k[8], 3:] = (600.0, 800.0, 0.0)  # exactly at the 1000 N m limit: kept
    w_cols: tuple[str, ...] = ("fx", "fy", "fz", "tx", "ty", "tz")
    if not torque:
        w, w_cols = w[:, :3], w_cols[:3]
    wrench = _series(t_w, w, w_cols, "wrench", "geometry_msgs/msg/WrenchStamped", "/ft",
                     "ft_sensor")
    tw = None
    if twist:
        v = rng.normal(scale=0.1, size=(n, 6))
        if damage:
            v[7, 0], v[300, 2] = np.nan, 40.0
        tw = _series(t_p, v, ("vx", "vy", "vz", "wx", "wy", "wz"), "twist",
                     "geometry_msgs/msg/TwistStamped", "/twist")
    ex: dict[str, Series] = {}
    if extras:
        t_e = t_p[: int(0.97 * n):10]  # cut: the last 3 % uncovered
        theta = rng.normal(size=(t_e.shape[0], 2))
        theta[4, 1] = 1e9
        ex["theta"] = _series(t_e, theta, ("cx", "cy"), "array",
                              "std_msgs/msg/Float64MultiArray", "/theta")
        ex["mode"] = _series(t_p[::50], (np.arange(t_p[::50].shape[0]) % 3)[:, None] * 1.0,
                             ("data",), "array", "std_msgs/msg/Int32", "/mode")
    return AlignInput(pose=pose, wrench=wrench, twist=tw, extras=ex, axes=("x", "y"),
                      log_span=float(t_p[-1] - t_p[0]) / 1e9)


CASES = {
    "clean, one clock": dict(damage=False),
    "damaged, one clock": dict(),
    "damaged, jitter": dict(jitter=0.3),
    "foreign wrench clock": dict(same_clock=False, jitter=0.1),
    "no torque, no quaternion": dict(torque=False, quaternion=False),
    "twist and extras": dict(twist=True, extras=True, jitter=0.05),
    "island": dict(island=True, damage=False),
    "island, foreign clock": dict(island=True, same_clock=False),
}
OPTIONS = {
    "none": WrenchOptions(gate=5.0),
    "auto": WrenchOptions(bias="auto", gate=10.0),
    "fixed": WrenchOptions(bias=(1.0, -2.0, 0.5)),
    "tool": WrenchOptions(bias="auto", tool_mass=0.8, tool_com=(0.0, 0.01, 0.05)),
}


def both(fn_ref: Any, fn_new: Any, *args: Any, **kw: Any) -> tuple[Any, Any]:
    """Both results, or the same DataError from both."""
    try:
        ref = fn_ref(*args, **kw)
    except DataError as err:
        with pytest.raises(DataError) as got:
            fn_new(*args, **kw)
        assert str(got.value) == str(err)
        return None, None
    return ref, fn_new(*args, **kw)


# -- the tests ------------------------------------------------------------------------------
@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("opt", list(OPTIONS))
def test_stream_stage_is_bit_identical(case: str, opt: str) -> None:
    inp = hostile(sum(map(ord, case + opt)), **CASES[case])  # type: ignore[arg-type]
    opts = OPTIONS[opt]
    ref_w, new_w = both(ref_prepare_wrench, new_wrench.prepare_wrench, inp.wrench, None,
                        "base", opts)
    same(ref_w[1:], new_w[1:], "notes, warnings, info")
    same(ref_w[0].values, new_w[0].values, "wrench")
    assert ref_w[0].frame_id == new_w[0].frame_id
    inp_w = replace(inp, wrench=new_w[0])
    ref_a, new_a = both(ref_align, new_align.align, inp_w)
    same_streams(ref_a[0], new_a[0])
    same(ref_a[1], new_a[1], "align warnings")
    same(ref_force_norm(new_a[0]), new_a[0].force_norm, "force_norm (NaN kept)")
    for limits in (None, {"jump": 0.02, "force": 30.0, "torque": 3.0, "fill": 0.5}):
        ref_v, new_v = both(ref_validate_streams, new_validate.validate_streams, new_a[0],
                            limits)
        if ref_v is None:
            continue
        same_streams(ref_v[0], new_v[0])
        same(ref_v[1], new_v[1], "validate warnings")
        same(ref_force_norm(new_v[0]), new_v[0].force_norm, "force_norm")
        same(np.ascontiguousarray(new_v[0].position[:, [0, 1]]), new_v[0].x, "x")


def test_damage_is_found_at_all() -> None:
    """The cases above exercise what they claim: every kind of rejection happens."""
    streams, _ = new_align.align(hostile(1, twist=True, extras=True))
    out, warnings = new_validate.validate_streams(streams, {"fill": 0.5})
    rej = out.info["rejected"]
    assert set(rej["pose"]) == {"samples", "nonfinite", "magnitude", "jump"}
    assert rej["pose"]["jump"] >= 10 and rej["wrench"]["force"] >= 1
    assert {"twist", "extra:theta"} <= set(rej) and warnings
    island, _ = new_align.align(hostile(2, island=True, damage=False))
    assert new_validate.validate_streams(island)[0].info["rejected"]["pose"]["time"] == 6


@pytest.mark.parametrize("n", [2, 3, 4, 7, 40, 333, 2001])
@pytest.mark.parametrize("rate", [7.0, 100.0, 500.0, 1000.0])
def test_quiet_bias_is_bit_identical(n: int, rate: float) -> None:
    rng = np.random.default_rng(n + int(rate))
    t = np.arange(n) / rate
    w = np.zeros((n, 6))
    w[:, :3] = 12 * (np.sin(0.5 * t) > 0.6)[:, None] * np.array([0.2, 0.4, -0.9])
    w += np.array([2.0, -1.0, 0.5, 0.1, 0.0, 0.0]) + np.round(rng.normal(0, 0.2, (n, 6)), 2)
    for variant in ("finite", "no torque", "nan force", "zeros"):
        x = w.copy()
        if variant == "no torque":
            x[:, 3:] = np.nan
        elif variant == "nan force" and n > 3:
            x[n // 3, 1] = np.nan
        elif variant == "zeros":
            x[:] = 0.0
        same(ref_quiet_bias(x, t, 10.0), new_wrench.quiet_bias(x, t, 10.0), variant)
        b, nq = new_wrench.quiet_bias(x, t, 10.0, torque=False)
        ref_b, ref_nq = ref_quiet_bias(x, t, 10.0)
        same(ref_b[:3], b[:3], variant) if n >= 4 else None
        assert nq == ref_nq and (np.isnan(b[3:]).all() or n < 4)


@pytest.mark.parametrize("seed", range(6))
def test_pair_distances_are_cdists_bit_for_bit(seed: int) -> None:
    """quiet_bias's distances between calm blocks without scipy.spatial: cdist's values."""
    rng = np.random.default_rng(seed)
    for n, cols in ((1, 3), (2, 3), (57, 3), (400, 3), (90, 1), (90, 6)):
        scale = 10.0 ** rng.uniform(-8, 8)
        m = rng.standard_normal((n, cols)) * scale + rng.standard_normal(cols) * scale * 50
        if seed % 2:
            m = np.round(m, 2)  # ties: equal rows, distances exactly zero
        assert np.array_equal(new_wrench.pair_distances(m), cdist(m, m))


def test_gap_stats_is_bit_identical() -> None:
    rng = np.random.default_rng(4)
    for n in (1, 2, 3, 4, 5, 100, 101, 5000):
        for jitter in (0.0, 0.4, 0.99):
            t = clock(rng, n, 250.0, jitter)
            if n > 10:
                t[n // 2:] += 4_000_000_000  # a gap
            same(ref_gap_stats(t), new_align.gap_stats(t), f"{n} {jitter}")


def test_running_median_of_five_with_ties() -> None:
    """Every ordering of five values from {0..4} (ties included): the compiled median is
    numpy's; and the spike test equals scipy's median_filter on quantised data."""
    for combo in itertools.product(range(5), repeat=5):
        v = [float(x) for x in combo]
        assert _kernels._median5(*v) == np.median(v), v
    rng = np.random.default_rng(0)
    lim = Limits(jump=0.5, speed=1.0)
    for n in (5, 6, 9, 1000):
        t = np.cumsum(rng.uniform(0.5, 1.5, n))
        x = np.round(rng.normal(size=(n, 3)), 1)
        same(ref_spikes(t, x, lim), new_validate._spikes(t, x, lim), str(n))
    # deviations exactly at the threshold (halves are exact in binary): > is not >=
    t = np.arange(2000) * 1e-3
    x = rng.integers(-2, 3, (2000, 3)) * 0.5
    at = Limits(jump=0.5, speed=1e-9)
    assert (ref_spikes(t, x, at) != ref_spikes(t, x, Limits(jump=0.5 - 1e-12, speed=1e-9))
            ).any()
    same(ref_spikes(t, x, at), new_validate._spikes(t, x, at), "at the threshold")


# -- small logs written by the real writers, read by the real readers -----------------------
def _reference_pieces(monkeypatch: pytest.MonkeyPatch) -> None:
    def prepare(*args: Any, check_bias: bool = True) -> Any:
        return ref_prepare_wrench(*args)  # the quiet-period warning inside, as it was

    monkeypatch.setattr(load, "prepare_wrench", prepare)
    monkeypatch.setattr(load, "bias_warning", lambda series, opts: [])
    monkeypatch.setattr(load, "align", ref_align)
    monkeypatch.setattr(load, "validate_streams", ref_validate_streams)


def _compare_load(monkeypatch: pytest.MonkeyPatch, path: Path, config: StreamConfig,
                  limits: Any = None) -> tuple[Streams, load.LoadReport]:
    with open_log(path) as log:
        read = load.read_streams(log, config)
        new = load.prepare_streams(log, config, read, sha256="h", limits=limits)
        with monkeypatch.context() as m:
            _reference_pieces(m)
            ref = load.prepare_streams(log, config, read, sha256="h", limits=limits)
        again = load.prepare_streams(log, config, read, sha256="h", limits=limits)
    same_streams(ref[0], new[0])
    same(ref[1].to_dict(), new[1].to_dict(), "report")
    same_streams(new[0], again[0])  # the read stage is left as it was
    same(ref_force_norm(new[0]), new[0].force_norm, "force_norm")
    return new


def _damaged_log(tmp_path: Path, *, jitter: float) -> Path:
    rng = np.random.default_rng(11)
    n = 4000
    t_p = clock(rng, n, 500.0, jitter) / 1e9
    t_p[-5:] += 40.0  # a stray island
    s = t_p - t_p[0]
    pos = np.column_stack([0.4 + 0.1 * np.cos(s), 0.1 * np.sin(1.3 * s), 0.2 + 0 * s])
    pos[[100, 900, 2500]] += 0.3  # spikes
    pos[1700, 1] = 1e300
    t_w = clock(rng, 2 * n, 1000.0, 0.1, start=1_000_000) / 1e9
    t_w[-9:] += 40.0
    f = 15 * (np.sin(0.8 * (t_w - t_w[0])) > 0.7)[:, None] * np.array([0.0, 0.6, -0.8])
    f += np.array([3.0, -4.0, 2.0]) + 0.1 * rng.normal(size=f.shape)  # a sensor bias
    f[3000] = 1e6
    path = tmp_path / "damaged.mcap"
    write_log(path, [
        TopicData("/pose", "geometry_msgs/msg/PoseStamped", t_p, {"position": pos}, "base"),
        TopicData("/ft", "geometry_msgs/msg/WrenchStamped", t_w,
                  {"force": f, "torque": 0.1 * f}, "base"),
    ], format="mcap")
    return path


@pytest.mark.parametrize("bias", ["none", "auto"])
@pytest.mark.parametrize("jitter", [0.0, 0.3])
def test_load_of_a_damaged_log_is_bit_identical(monkeypatch: pytest.MonkeyPatch,
                                                tmp_path: Path, bias: str, jitter: float
                                                ) -> None:
    path = _damaged_log(tmp_path, jitter=jitter)
    s, rep = _compare_load(monkeypatch, path, StreamConfig(wrench_bias=bias))
    rej = s.info["rejected"]["pose"]
    assert rej["jump"] == 3 and rej["magnitude"] == 1 and rej["time"] >= 1, rej
    assert any("force in quiet periods" in w for w in rep.warnings) == (bias == "none")


@pytest.mark.parametrize("offset", [0.0, 0.0003])
def test_load_of_a_robot_log_is_bit_identical(monkeypatch: pytest.MonkeyPatch,
                                              tmp_path: Path, offset: float) -> None:
    """Pose, twist, wrench on the pose's clock or a shifted one, theta and mode extras."""
    path = write_robot_log(tmp_path, "mcap", n=3000, wrench_offset=offset)
    cfg = StreamConfig(extras={"theta": "/dsreplay/theta", "mode": "/dsreplay/mode"})
    s, _rep = _compare_load(monkeypatch, path, cfg, {"fill": 0.5})
    assert s.velocity is not None and "theta" in s.extras


def test_load_through_tf_is_bit_identical(monkeypatch: pytest.MonkeyPatch,
                                          tmp_path: Path) -> None:
    """The pose composed from tf, the biased wrench rotated from its sensor frame."""
    path = tmp_path / "tf"
    write_tf_log(path, read_source(SAMPLE, 4), "ros2")
    cfg = StreamConfig(pose_frame="tool0", base_frame="base_link", wrench="/ft",
                       wrench_bias="auto")
    s, _rep = _compare_load(monkeypatch, path, cfg)
    assert s.info["wrench"]["rotated"] and s.orientation is not None


def test_warm_loads_every_signature_the_stage_uses(tmp_path: Path) -> None:
    """``_kernels.warm()`` (for a fit's start-up thread) loads exactly the compiled variants
    the stage then calls: nothing is left to load or compile on the stage's own time. In a
    fresh interpreter, where nothing else has called the kernels yet."""
    code = f"""
import sys
sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
from pathlib import Path
from dataclasses import replace
import pytest
import test_validate_fast as T
from dsreplay.streams import _kernels
kernels = [v for v in vars(_kernels).values() if hasattr(v, "signatures")]
_kernels.warm()
before = {{k.__name__: set(k.signatures) for k in kernels}}
for case, kw in T.CASES.items():
    for opt in T.OPTIONS.values():
        inp = T.hostile(3, **kw)
        w = T.new_wrench.prepare_wrench(inp.wrench, None, "base", opt)[0]
        streams = T.new_align.align(replace(inp, wrench=w))[0]
        T.new_validate.validate_streams(streams, {{"fill": 0.5}})
with pytest.MonkeyPatch.context() as m:
    T._compare_load(m, T._damaged_log(Path({str(tmp_path)!r}), jitter=0.3), T.StreamConfig())
after = {{k.__name__: set(k.signatures) for k in kernels}}
assert after == before, {{k: after[k] - before[k] for k in after if after[k] != before[k]}}
"""
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]


def test_interpolation_is_numpys_bit_for_bit() -> None:
    """Ordered clocks go through one compiled walk: numpy's np.interp per column, including
    the ends, stamps that coincide, repeated destinations, NaN and inf in the values."""
    rng = np.random.default_rng(8)
    for m, n in ((2, 5), (3, 1), (50, 400), (3000, 1000)):
        src = T0_NS + np.cumsum(rng.integers(1, 5_000_000, m))
        dst = np.sort(rng.integers(int(src[0]) - 3_000_000, int(src[-1]) + 3_000_000, n))
        dst[: n // 3] = np.sort(rng.choice(src, n // 3))  # on source stamps
        dst = np.sort(dst)
        vals = rng.normal(size=(m, 4))
        vals[rng.integers(0, m, 3), rng.integers(0, 4, 3)] = np.nan
        vals[rng.integers(0, m, 2), 2] = np.inf
        origin = int(dst[0])
        same(ref_interp_linear(src, vals, dst, origin),
             new_align.interp_linear(src, vals, dst, origin), f"{m} {n}")
