"""F_ext as the law needs it: in the base frame, without the sensor's bias and the tool's
weight (:func:`prepare_wrench`).

F/T sensors report the wrench in their own frame (``header.frame_id``, e.g. ``ft_sensor``),
with an offset of several newtons and the tool's weight in it. The adaptation gate thresholds
||F_ext||, so the bias must go before the gate. In the sensor frame, per sample:

    F_s = F_measured - bias - R_bs^T m g,    tau_s = tau_measured - bias_tau - c x (R_bs^T m g)

(m = ``streams.tool_mass``, c = ``streams.tool_com`` in the sensor frame, g = (0, 0, -9.81)
in the base frame), then F_base = R_bs F_s and tau_base = R_bs tau_s (torque about the
sensor origin, in base axes), with R_bs the rotation base <- sensor from the tf tree.

``streams.wrench_bias = "auto"`` estimates the bias from the quiet periods: among calm
half-second blocks (low spread), the cluster of block medians nearest zero among those holding
at least 5 % of them (a steady push forms a dense cluster too), refined on the samples
whose ||F - bias|| stays below half the gate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from numbers import Real
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from dsreplay.readers import Series

if TYPE_CHECKING:  # scipy.spatial is imported where it is used (0.2 s of every start-up)
    from scipy.spatial.transform import Rotation

    from dsreplay.streams.tf import TfTree  # numba's kernels: imported when a tf is read
from dsreplay.validation import Interval, NoneValue, Options, Table, Vector, check

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

GRAVITY = np.array([0.0, 0.0, -9.81])
"""Gravity in the base frame [m/s^2] (z up)."""

QUIET_BLOCK_S = 0.5
"""Length of the blocks the quiet-period estimator looks at [s]."""

BIAS_WARN_FRACTION = 0.5
"""Warn when the quiet-period force exceeds this fraction of the gate (wrench_bias none)."""

WrenchFrame = Literal["auto", "as-logged"]


@dataclass(frozen=True)
class WrenchOptions:
    """``streams.wrench_frame``, ``wrench_bias``, ``tool_mass``, ``tool_com`` and the gate."""

    frame: WrenchFrame = "auto"
    bias: str | tuple[float, ...] = "none"
    tool_mass: float | None = None
    tool_com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gate: float = 10.0


MIN_CLUSTER_FRACTION = 0.05
"""A quiet-state cluster must hold this fraction of the calm blocks (at least 3)."""


#: Declared constraints of the wrench keys of ``[streams]``.
WRENCH_CONSTRAINTS: Table = {
    "wrench_frame": [Options({"auto", "as-logged"})],
    "wrench_bias": [Options({"none", "auto"}), Vector(3, 6)],  # [fx, fy, fz(, tx, ty, tz)]
    "tool_mass": [NoneValue(), Interval(Real, 0, None)],  # [kg]
    "tool_com": [NoneValue(), Vector(3)],  # [m], in the sensor frame
}


def check_options(frame: Any = "auto", bias: Any = "none", tool_mass: Any = None,
                  tool_com: Any = None) -> tuple[WrenchFrame, str | tuple[float, ...],
                                                 float | None, tuple[float, float, float]]:
    """Validate the wrench keys (raises :class:`ConfigError` naming the key)."""
    check("streams", WRENCH_CONSTRAINTS, {"wrench_frame": frame, "wrench_bias": bias,
                                          "tool_mass": tool_mass, "tool_com": tool_com})
    b: str | tuple[float, ...] = bias if isinstance(bias, str) else tuple(
        float(x) for x in bias)
    m = None if tool_mass is None else float(tool_mass)
    c = (0.0, 0.0, 0.0) if tool_com is None else tuple(float(x) for x in tool_com)
    com = (c[0], c[1], c[2])
    return frame, b, m, com


def pair_distances(m: FloatArray) -> FloatArray:
    """Euclidean distances between the rows of ``m`` (k, c): scipy's ``cdist(m, m)`` bit for
    bit (the squares summed column after column, then the root), without importing
    scipy.spatial (0.2 s of every fit) for it; tests/test_validate_fast.py holds both equal."""
    s: FloatArray = np.subtract.outer(m[:, 0], m[:, 0])
    np.multiply(s, s, out=s)
    d = np.empty_like(s)  # one (k, k) buffer for every further column: no temporaries
    for j in range(1, m.shape[1]):
        np.subtract.outer(m[:, j], m[:, j], out=d)
        np.multiply(d, d, out=d)
        s += d
    return np.sqrt(s, out=s)


def quiet_bias(wrench: FloatArray, t: FloatArray, gate: float, *, torque: bool = True
               ) -> tuple[FloatArray, int]:
    """Bias (6,) estimated from the quiet periods of ``wrench`` (N, 6) and how many samples
    it rests on (torque NaN where the wrench has none, or with ``torque=False``)."""
    # compiled passes (numba) imported here: the configuration imports this module at start-up
    from dsreplay.streams._kernels import (
        block_medians,
        block_spread,
        masked_medians,
        medians_of,
        near_rows,
        same_near_rows,
    )

    n = wrench.shape[0]
    f = wrench[:, :3]
    if n < 4:
        return np.nanmedian(wrench, axis=0), n
    span = float(t[-1] - t[0])
    w = int(np.clip(round(QUIET_BLOCK_S * (n - 1) / span) if span > 0 else 5, 3, n // 2))
    k = n // w
    blocks = f[: k * w].reshape(k, w, 3)
    spread, finite = block_spread(f, k, w)  # compiled: numpy's values, calm medians only
    if not finite:
        spread = np.sqrt(np.nansum(np.nanvar(blocks, axis=1), axis=1))
    calm = np.flatnonzero(spread <= np.nanmedian(spread))
    if calm.shape[0] > 1500:  # pairwise distances below: bound the work (18 MB)
        calm = calm[np.linspace(0, calm.shape[0] - 1, 1500).astype(int)]
    m = block_medians(f, calm, w) if finite else np.nanmedian(blocks, axis=1)[calm]
    m = m[np.isfinite(m).all(axis=1)]
    if m.shape[0] == 0:
        return np.full(6, np.nan), 0
    radius = 0.25 * max(gate, 1e-6)
    dist = pair_distances(m)
    near = dist <= radius
    # Of the clusters of calm blocks with enough support, the one of least force: a human
    # who holds a steady push for most of the log forms a dense cluster too, but nobody
    # touching the robot is the calm state nearest zero (a bias shifts every state alike).
    support = near.sum(axis=1)
    np.copyto(dist, near)  # the 0/1 matrix as float64, in the distances' memory
    centres = (dist @ m) / support[:, None]
    del dist
    ok = support >= max(3, int(np.ceil(MIN_CLUSTER_FRACTION * m.shape[0])))
    if not ok.any():
        ok = support == support.max()
    cand = np.flatnonzero(ok)
    best = int(cand[np.argmin(np.linalg.norm(centres[cand], axis=1))])
    b = centres[best]
    quiet = np.ones(n, dtype=bool)
    before: BoolArray | None = None
    cols = np.empty((3, n))
    for _ in range(5):
        if before is not None and same_near_rows(f, b, 0.5 * gate, before):
            quiet = before  # b is the median of these very samples: the next would equal it
            break
        quiet, nq = near_rows(f, b, 0.5 * gate, cols)
        if nq < 4:
            break
        nb = medians_of(cols[:, :nq])  # rows within half the gate of b: finite
        if np.allclose(nb, b, atol=1e-9):
            break
        b, before = nb, quiet
    del cols
    q = quiet if quiet.sum() >= 4 else np.ones(n, dtype=bool)
    tb = np.full(3, np.nan)
    if torque:
        tq, t_finite = masked_medians(wrench, q, 3, wrench.shape[1])
        tb = tq if t_finite else tb
    return np.concatenate([b, tb]), int(q.sum())


def _fmt(v: Sequence[float] | FloatArray) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"


def _bias_warning(topic: str, w: FloatArray, t: FloatArray, gate: float) -> list[str]:
    b, _nq = quiet_bias(w, t, gate, torque=False)  # only |F| is reported
    fb = float(np.linalg.norm(b[:3]))
    if fb <= BIAS_WARN_FRACTION * gate:
        return []
    opened = (" -- above the gate, which then stays open whenever nobody touches "
              "the robot" if fb > gate else "")
    return [f"wrench {topic}: the force in quiet periods is {_fmt(b[:3])} N "
            f"(|F| = {fb:.3g} N, gate {gate:g} N){opened}; a sensor bias? "
            "set streams.wrench_bias = \"auto\" (or [fx, fy, fz])"]


def bias_warning(series: Series, opts: WrenchOptions) -> list[str] | None:
    """The warning :func:`prepare_wrench` gives with ``wrench_bias = "none"`` about a force
    in the quiet periods (``[]`` if none), on its own: ``None`` where it cannot be computed
    apart (another bias setting, or a tool weight removed first). ``prepare_wrench(...,
    check_bias=False)`` then leaves it out, so that it can run beside the alignment."""
    if opts.bias != "none" or opts.tool_mass:
        return None
    w = np.asarray(series.values, dtype=np.float64)
    if w.shape[1] == 3:
        w = np.column_stack([w, np.full((w.shape[0], 3), np.nan)])
    return _bias_warning(series.topic, w, series.t, opts.gate)


def prepare_wrench(series: Series, tree: TfTree | None, base: str | None,
                   opts: WrenchOptions, *, check_bias: bool = True
                   ) -> tuple[Series, list[str], list[str], dict[str, Any]]:
    """Bias, tool weight and frame of the wrench series.

    Returns the new series (frame_id = the base when rotated), notes (what was done),
    warnings, and a JSON-ready summary for ``Streams.info["wrench"]``. ``check_bias=False``:
    without the quiet-period warning of ``wrench_bias = "none"`` (see :func:`bias_warning`).
    """
    frame = series.frame_id.strip().strip("/")
    base_n = base.strip().strip("/") if base else None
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
    w = np.asarray(series.values, dtype=np.float64)
    if w.shape[1] == 3:
        w = np.column_stack([w, np.full((w.shape[0], 3), np.nan)])
    elif w is series.values and (opts.tool_mass or opts.bias != "none" or rot is not None):
        w = w.copy()  # changed in place below; unchanged, the logged values are used as-is
    topic = series.topic
    if opts.tool_mass:
        g_s = (rot.inv().apply(opts.tool_mass * GRAVITY) if rot is not None
               else np.broadcast_to(opts.tool_mass * GRAVITY, (w.shape[0], 3)))
        w[:, :3] -= g_s
        w[:, 3:] -= np.cross(np.asarray(opts.tool_com), g_s)
        notes.append(f"wrench {topic}: removed the tool's weight ({opts.tool_mass:g} kg, "
                     f"centre of mass {_fmt(opts.tool_com)} m in {frame or 'the sensor frame'})")
    if opts.bias == "auto":
        b, nq = quiet_bias(w, series.t, opts.gate)
        w -= np.nan_to_num(b)
        info.update(bias=[float(x) for x in b], bias_source="auto", quiet_samples=nq)
        notes.append(f"wrench {topic}: bias {_fmt(b[:3])} N"
                     + (f", {_fmt(b[3:])} N m" if np.isfinite(b[3:]).all() else "")
                     + f" (streams.wrench_bias = \"auto\", from {nq} quiet samples below half "
                     f"the {opts.gate:g} N gate) removed in {frame or 'the logged frame'}")
    elif isinstance(opts.bias, tuple):
        b = np.zeros(6)
        b[: len(opts.bias)] = opts.bias
        w -= b
        info.update(bias=[float(x) for x in b], bias_source="config")
        notes.append(f"wrench {topic}: bias {_fmt(b[:3])} N (streams.wrench_bias) removed")
    elif check_bias:
        warnings.extend(_bias_warning(topic, w, series.t, opts.gate))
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


__all__ = ["GRAVITY", "WrenchOptions", "bias_warning", "check_options", "prepare_wrench",
           "quiet_bias"]
