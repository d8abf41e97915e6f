"""Interaction segments: where the force gate is on, cleaned by hysteresis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Segment:
    """An interaction interval [t_start, t_end] in seconds from the first sample."""

    t_start: float
    t_end: float

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start

    def contains(self, t: NDArray[np.float64]) -> NDArray[np.bool_]:
        return (t >= self.t_start) & (t <= self.t_end)


def gate_segments(t: NDArray[np.float64], gate: NDArray[np.bool_], merge_gap: float = 0.5,
                  min_duration: float = 0.2) -> list[Segment]:
    """Runs of ``gate`` as segments: gaps under ``merge_gap`` merged, blips under
    ``min_duration`` dropped (after merging). ``t`` in seconds from the first sample."""
    g = np.asarray(gate, dtype=bool)
    if g.size == 0 or not g.any():
        return []
    d = np.diff(np.concatenate([[0], g.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    runs: list[list[float]] = []
    for s, e in zip(starts, ends, strict=True):
        ts, te = float(t[s]), float(t[e])
        if runs and ts - runs[-1][1] < merge_gap:
            runs[-1][1] = te
        else:
            runs.append([ts, te])
    return [Segment(a, b) for a, b in runs if b - a >= min_duration]


def interaction_segments(t: NDArray[np.float64], force_norm: NDArray[np.float64],
                         threshold: float, merge_gap: float = 0.5,
                         min_duration: float = 0.2) -> list[Segment]:
    """Segments where ||F_ext|| > threshold (the paper's gate), with hysteresis."""
    return gate_segments(t, np.asarray(force_norm) > threshold, merge_gap, min_duration)
