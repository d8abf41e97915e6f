"""Convergence verdicts: Theta settles and J falls within a segment."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Convergence:
    """Verdict for one segment.

    Attributes:
        converged: Theta settled (stayed within ``tolerance`` of its final value, in normalised
            units, for at least ``hold`` seconds and ``hold_fraction`` of the segment up to its
            end: a slow drift that only looks settled at the end does not count) and J fell
            (see ``cost_end``).
        convergence_time: seconds from the segment start to settling (None if never).
        cost_start, cost_end: median J over the first and last fifth of the segment; J falls
            when ``cost_end`` is below ``cost_ratio`` times the peak of J's moving average
            (a tenth of the segment wide): the human's push first raises the error.
        observed_rate: decay rate [1/s] of ||u(t) - u_end|| before settling (log-linear fit).
        reason: why not, when not converged.
    """

    converged: bool
    convergence_time: float | None
    cost_start: float
    cost_end: float
    observed_rate: float | None
    tolerance: float
    reason: str = ""


def observed_decay_rate(t: FloatArray, dist: FloatArray) -> float | None:
    """-slope of log(dist) over the part where dist is between 5% and 80% of its start."""
    if dist.size < 5 or dist[0] <= 0:
        return None
    d0 = float(dist[0])
    sel = (dist > 0.05 * d0) & (dist < 0.8 * d0)
    if sel.sum() < 5:
        return None
    slope = np.polyfit(t[sel], np.log(dist[sel]), 1)[0]
    return float(-slope)


def segment_convergence(t: FloatArray, u: FloatArray, cost: FloatArray, *,
                        tolerance: float = 0.02, hold: float = 1.0,
                        hold_fraction: float = 0.25, cost_ratio: float = 0.9) -> Convergence:
    """Verdict from the updates of one segment: times ``t`` [s], coordinates ``u`` (U, q)
    of the adapted parameters (normalised), and costs ``cost`` (U,)."""
    if t.size < 3 or u.shape[1] == 0:
        return Convergence(False, None, float("nan"), float("nan"), None, tolerance,
                           "too few updates or no adapted parameter in the segment")
    dev = np.max(np.abs(u - u[-1]), axis=1)
    outside = np.flatnonzero(dev > tolerance)
    i_settle = 0 if outside.size == 0 else int(outside[-1] + 1)
    i_settle = min(i_settle, t.size - 1)
    held = float(t[-1] - t[i_settle])
    fifth = max(1, t.size // 5)
    c0 = float(np.median(cost[:fifth]))
    c1 = float(np.median(cost[-fifth:]))
    tenth = max(1, t.size // 10)
    smooth = np.convolve(cost, np.ones(tenth) / tenth, mode="valid")
    peak = float(smooth.max()) if smooth.size else c0
    falls = c1 < cost_ratio * peak or peak <= 1e-12
    dist = np.linalg.norm(u - u[-1], axis=1)
    rate = observed_decay_rate(t[: i_settle + 1] - t[0], dist[: i_settle + 1])
    need_hold = max(hold, hold_fraction * float(t[-1] - t[0]))
    reasons = []
    if held < need_hold:
        reasons.append(f"Theta still moving: settled for {held:.2f} s < {need_hold:.2f} s")
    if not falls:
        reasons.append(f"J did not fall (peak {peak:.3g} -> {c1:.3g} at the end)")
    ok = not reasons
    return Convergence(ok, float(t[i_settle] - t[0]) if held >= need_hold else None, c0, c1,
                       rate, tolerance, "; ".join(reasons))
