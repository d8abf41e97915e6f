"""Values validated where they enter (:func:`validate_streams`).

The readers already drop non-finite samples and sort by time; what gets past them is damage
that still parses: a flipped exponent bit turns 0.41 m into 1e300 m, a flipped stamp bit
moves one sample years away, a cut log leaves the robot's logged Theta(t) shorter than the
pose. ``validate_streams`` checks every numeric stream of aligned :class:`Streams` against
:class:`Limits` (configurable as ``[streams.limits]``):

* the clock: samples far from the bulk of the log (an island across a gap longer than
  ``time_gap`` s and 1000 median periods, holding fewer than 1 % of the samples) are dropped;
* x_r: non-finite, farther than ``position`` m from the base, or an isolated jump no robot
  makes in one sample (farther than ``jump`` m and ``speed`` m/s from the running median of
  its neighbours): the sample is dropped;
* F_ext / xdot_r: non-finite, a force above ``force`` N, a torque above ``torque`` N m, a
  velocity above ``speed`` m/s: the value is re-interpolated from its good neighbours;
* extras (``theta``, ``mode``, ``xdot_d``, ...): non-finite or above ``extra`` in magnitude
  (the uncovered end of a cut log's Theta(t) included): short runs (at most ``fill`` of the
  samples) hold the nearest good value, longer ones drop the extra (the analysis then uses
  the replay's Theta), with a warning.

Counts per stream land in ``streams.info["rejected"]`` (results.json ``streams.rejected``)
and one warning sentence; a stream with too little left is a :class:`DataError`. After
``validate_streams`` no numeric array of the streams holds a non-finite value, except a
wrench column the log does not have at all (NaN by convention, see :class:`Streams`).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from numbers import Real
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.errors import ConfigError, DataError
from dsreplay.streams.series import Streams
from dsreplay.validation import Interval, Table, check, check_keys

# the compiled passes (dsreplay.streams._kernels, numba) are imported where they run: the
# configuration needs Limits at start-up, long before the streams are validated

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_ALL3 = np.arange(3, dtype=np.int64)
_NONE = np.zeros(0, dtype=np.int64)

_POSITIVE = [Interval(Real, 0, None, closed="neither")]
_FRACTION = [Interval(Real, 0, 1, closed="right")]
#: Declared constraints of ``[streams.limits]`` (checked by :func:`dsreplay.validation.check`).
LIMITS_CONSTRAINTS: Table = {
    "position": _POSITIVE, "force": _POSITIVE, "torque": _POSITIVE, "speed": _POSITIVE,
    "jump": _POSITIVE, "extra": _POSITIVE, "time_gap": _POSITIVE, "fill": _FRACTION,
    "min_samples": [Interval(Real, 1, None)], "max_rejected": _FRACTION,
}


@dataclass(frozen=True)
class Limits:
    """What a robot cannot do; ``[streams.limits]`` in the configuration."""

    position: float = 5.0
    """Largest distance of x_r from the base [m]."""
    force: float = 5000.0
    """Largest ||force|| [N]."""
    torque: float = 1000.0
    """Largest ||torque|| [N m]."""
    speed: float = 10.0
    """Largest end-effector speed [m/s] (measured velocity, and jumps between samples)."""
    jump: float = 0.05
    """A jump from the running median smaller than this is never rejected [m]."""
    extra: float = 1e6
    """Largest magnitude of an extra series (Theta(t), modes, logged velocities)."""
    time_gap: float = 10.0
    """A gap longer than this (and than 1000 median periods) can cut off a stray island [s]."""
    fill: float = 0.05
    """Largest fraction of an extra's samples that may be filled by holding [0..1]."""
    min_samples: int = 10
    """Fewer pose samples left than this is an error."""
    max_rejected: float = 0.5
    """A stream losing more than this fraction of its samples is an error [0..1]."""

    @classmethod
    def from_mapping(cls, values: Limits | Mapping[str, Any] | None) -> Limits:
        """Validated limits; unknown keys, non-numbers, NaN and non-positive values refused."""
        if values is None:
            return cls()
        if isinstance(values, Limits):
            return values
        if not isinstance(values, Mapping):
            raise ConfigError("streams.limits", f"must be a table, got {type(values).__name__}")
        known = {f.name: f for f in fields(cls)}
        out: dict[str, Any] = {}
        for key, v in values.items():
            check_keys("streams.limits", known, {key: v})
            check("streams.limits", LIMITS_CONSTRAINTS, {key: v})
            out[key] = int(v) if key == "min_samples" else float(v)
        return cls(**out)


def _islands(t: FloatArray, limits: Limits) -> BoolArray:
    """True for clock samples in a small cluster cut off from the bulk by a long gap."""
    n = t.shape[0]
    bad = np.zeros(n, dtype=bool)
    if n < 3:
        return bad
    d = np.diff(t)
    if float(d.max()) <= limits.time_gap:  # no gap can cut: the median is not needed
        return bad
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


def _spikes(t: FloatArray, x: FloatArray, limits: Limits) -> BoolArray:
    """Isolated jumps: farther from the 5-sample running median than a robot can move."""
    n = t.shape[0]
    if n < 5:
        return np.zeros(n, dtype=bool)
    from dsreplay.streams._kernels import spikes

    return np.asarray(spikes(_f64(t), _f64(x), limits.jump, limits.speed), dtype=bool)


def _f64(a: NDArray[Any]) -> FloatArray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _nonfinite(a: FloatArray) -> BoolArray:
    return np.asarray(~np.isfinite(a).all(axis=1), dtype=bool)


def _norm(a: FloatArray) -> FloatArray:
    with np.errstate(over="ignore", invalid="ignore"):
        return np.asarray(np.sqrt(np.sum(np.square(a), axis=1)), dtype=np.float64)


def _reinterp(t: FloatArray, a: FloatArray, bad: BoolArray) -> FloatArray:
    """``a`` with its ``bad`` rows replaced by linear interpolation over the good rows."""
    good = ~bad
    out = a.copy()
    for j in range(a.shape[1]):
        out[bad, j] = np.interp(t[bad], t[good], a[good, j])
    return out


def _fill_runs(a: NDArray[Any], bad: BoolArray) -> NDArray[Any]:
    """Hold the previous good value over ``bad`` rows (the next one before the first)."""
    n = bad.shape[0]
    idx = np.where(~bad, np.arange(n), -1)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.flatnonzero(~bad)[0])
    idx[idx < 0] = first
    return np.asarray(a[idx])


def hold_rows(a: NDArray[Any], bad: BoolArray) -> NDArray[Any]:
    """``a`` with its ``bad`` rows holding the previous good row (the next before the first)."""
    return _fill_runs(np.asarray(a), np.asarray(bad, dtype=bool))


def _count(**reasons: BoolArray) -> dict[str, int]:
    return {k: int(v.sum()) for k, v in reasons.items() if v.any()}


def _describe(rejected: Mapping[str, Mapping[str, int]]) -> str:
    parts = []
    for name, why in rejected.items():
        total = why.get("samples", 0)
        detail = ", ".join(f"{k} {v}" for k, v in why.items() if k != "samples")
        parts.append(f"{name} {total} ({detail})")
    return "; ".join(parts)


def _too_few(name: str, lost: int, n: int, left: int, limits: Limits, why: str) -> None:
    if left < limits.min_samples or lost > limits.max_rejected * n:
        raise DataError(
            f"{name}: {lost} of {n} samples rejected ({why}), too little left to fit; if the "
            "values are right, widen streams.limits (position, force, torque, speed, jump, "
            "max_rejected)")


def validate_streams(streams: Streams, limits: Limits | Mapping[str, Any] | None = None
                     ) -> tuple[Streams, list[str]]:
    """Check every numeric stream; returns cleaned streams and at most one warning.

    Raises:
        DataError: a stream with too little left (fewer than ``min_samples`` pose samples,
            or more than ``max_rejected`` of a stream rejected).
    """
    from dsreplay.streams._kernels import (
        magnitude_flags,
        out_of_range_rows,
        pose_flags,
        wrench_flags,
    )

    lim = Limits.from_mapping(limits)
    n0 = streams.n
    t = np.asarray(streams.t, dtype=np.float64)
    pos = np.asarray(streams.position, dtype=np.float64)
    rejected: dict[str, dict[str, int]] = {}

    island = _islands(t, lim)
    nonfinite, far = pose_flags(_f64(pos), lim.position)
    ok = ~(island | nonfinite | far)
    jump = np.zeros(n0, dtype=bool)
    if ok.all() and n0 >= 5:  # H11: no copies of a clean log
        jump = _spikes(t, pos, lim)
    elif ok.sum() >= 5:
        jump[ok] = _spikes(t[ok], pos[ok], lim)
    bad_pose = island | nonfinite | far | jump
    why = _count(time=island, nonfinite=nonfinite, magnitude=far, jump=jump)
    if why:
        rejected["pose"] = {"samples": int(bad_pose.sum()), **why}
        _too_few("pose", int(bad_pose.sum()), n0, int((~bad_pose).sum()), lim,
                 _describe({"pose": rejected["pose"]}))
    keep = ~bad_pose
    all_kept = bool(keep.all())

    wrench = np.asarray(streams.wrench, dtype=np.float64)  # H11: copied where it is changed
    first = wrench[0 if all_kept else int(np.argmax(keep))]
    if np.isfinite(first).all():  # the usual case: every column present, no pass needed
        finite_cols = np.ones(6, dtype=bool)
    else:
        finite_cols = np.asarray(np.isfinite(wrench if all_kept else wrench[keep]).any(axis=0),
                                 dtype=bool)
    present = [j for j in range(6) if finite_cols[j]]
    fcols = np.array([j for j in present if j < 3], dtype=np.int64)
    tcols = np.array([j for j in present if j >= 3], dtype=np.int64)
    if present == list(range(6)):
        w_nonfinite, w_force, w_torque = wrench_flags(_f64(wrench), lim.force, lim.torque)
    else:
        w_nonfinite, w_force, w_torque = magnitude_flags(_f64(wrench), fcols, lim.force,
                                                         tcols, lim.torque)
    w_bad = (w_nonfinite | w_force | w_torque) & keep
    velocity = None if streams.velocity is None else np.asarray(streams.velocity,
                                                                dtype=np.float64)
    v_bad = np.zeros(n0, dtype=bool)
    if velocity is not None:
        v_nonfinite, v_fast, _ = magnitude_flags(_f64(velocity), _ALL3, lim.speed, _NONE,
                                                 0.0)
        v_bad = (v_nonfinite | v_fast) & keep
        if v_bad.any():
            rejected["twist"] = {"samples": int(v_bad.sum()),
                                 **_count(nonfinite=v_nonfinite & keep, magnitude=v_fast & keep)}
    if w_bad.any():
        rejected["wrench"] = {"samples": int(w_bad.sum()),
                              **_count(nonfinite=w_nonfinite & keep, force=w_force & keep,
                                       torque=w_torque & keep)}
    n = int(keep.sum())
    for name, bad in (("wrench", w_bad), ("twist", v_bad)):
        if bad.any():
            _too_few(name, int(bad.sum()), n, n - int(bad.sum()), lim,
                     _describe({name: rejected[name]}))
    tk = t[keep] if w_bad.any() or v_bad.any() else t
    if w_bad.any():
        wrench = wrench.copy()
        sub = wrench[keep]
        sub[:, present] = _reinterp(tk, sub[:, present], w_bad[keep])
        wrench[keep] = sub
    if velocity is not None and v_bad.any():
        velocity = velocity.copy()
        velocity[keep] = _reinterp(tk, velocity[keep], v_bad[keep])

    warnings: list[str] = []
    extras: dict[str, NDArray[Any]] = {}
    for name, arr in streams.extras.items():
        a = np.asarray(arr)
        if a.shape[:1] != (n0,) or a.dtype.kind not in "fiub":
            extras[name] = arr if a.shape[:1] != (n0,) else a[keep]
            continue
        a = a if all_kept else a[keep]
        e_bad = out_of_range_rows(_f64(a.reshape(n, -1)), lim.extra)
        if not e_bad.any():
            extras[name] = a
            continue
        rejected[f"extra:{name}"] = {"samples": int(e_bad.sum()),
                                     "missing or impossible": int(e_bad.sum())}
        if e_bad.all() or e_bad.sum() > lim.fill * n:
            warnings.append(f"extra {name}: {int(e_bad.sum())} of {n} samples missing or "
                            "impossible; not used")
            continue
        extras[name] = _fill_runs(a, e_bad)
    orientation = streams.orientation
    if orientation is not None:
        o = np.asarray(orientation, dtype=np.float64)
        o = o if all_kept else o[keep]
        o_bad = (np.zeros(n, dtype=bool) if np.isfinite(o.sum())  # a finite sum: all finite
                 else _nonfinite(o))
        orientation = None if o_bad.all() else (_fill_runs(o, o_bad) if o_bad.any() else o)

    info = dict(streams.info)
    info["rejected"] = rejected
    if rejected:
        warnings.insert(0, "samples rejected as damaged, or filled where an extra does not "
                        "cover the clock (results.json streams.rejected): " + _describe(rejected))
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


__all__ = ["Limits", "hold_rows", "validate_streams"]
