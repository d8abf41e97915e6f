"""The :class:`Streams` container: x_r, xdot_r and F_ext on one clock."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.errors import DataError

AXIS_NAMES = ("x", "y", "z")

FloatArray = NDArray[np.float64]


def take_columns(a: NDArray[Any], idx: list[int]) -> NDArray[Any]:
    """``np.ascontiguousarray(a[:, idx])`` in one copy (a run of columns is sliced: numpy's
    fancy indexing gives a strided array that ascontiguousarray then copies again)."""
    if idx and idx == list(range(idx[0], idx[0] + len(idx))):
        return np.array(a[:, idx[0]:idx[0] + len(idx)], order="C")
    return np.ascontiguousarray(a[:, idx])


def _frozen(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Streams:
    """The robot's streams, sampled on one clock (the pose clock).

    Attributes:
        t: (N,) seconds from the first sample, strictly increasing.
        position: (N, 3) end-effector position x_r in the base frame [m].
        wrench: (N, 6) external wrench F_ext: force xyz [N], torque xyz [N m] (NaN if absent).
        velocity: (N, 3) end-effector linear velocity xdot_r [m/s], measured or estimated;
            ``None`` until the velocity layer fills it.
        axes: the position axes the DS lives on, e.g. ``("x", "y")``.
        t0: absolute time of the first sample [s since the epoch, or log clock].
        orientation: (N, 4) quaternion xyzw, if the log has it.
        extras: other aligned series, e.g. ``"theta"`` (the robot's own online Theta(t)),
            ``"mode"``, ``"xdot_d"``, ``"velocity_raw"``.
        info: provenance (topics, types, counts, rates, what was dropped).
    """

    t: FloatArray
    position: FloatArray
    wrench: FloatArray
    velocity: FloatArray | None = None
    axes: tuple[str, ...] = ("x", "y")
    t0: float = 0.0
    orientation: FloatArray | None = None
    extras: dict[str, NDArray[Any]] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        n = t.shape[0] if t.ndim == 1 else -1
        if n < 2:
            raise DataError("streams need at least 2 samples on a 1-D clock")
        if not np.all(t[1:] > t[:-1]):  # np.diff(t) > 0, without the float copy
            raise DataError("stream times must be strictly increasing")
        for name, arr, width in (
            ("position", self.position, 3),
            ("wrench", self.wrench, 6),
            ("velocity", self.velocity, 3),
        ):
            if arr is None:
                continue
            if np.shape(arr) != (n, width):
                raise DataError(f"{name} must have shape ({n}, {width}), got {np.shape(arr)}")
        bad = [a for a in self.axes if a not in AXIS_NAMES]
        if bad or not self.axes or len(set(self.axes)) != len(self.axes):
            raise DataError(f"axes must be distinct names among {AXIS_NAMES}, got {self.axes}")

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])

    @property
    def axis_index(self) -> list[int]:
        """Column indices of :attr:`axes` in the 3-D position."""
        return [AXIS_NAMES.index(a) for a in self.axes]

    # x, xdot and force_norm are computed once per Streams (read-only arrays): the analysis
    # asks for them once per segment, and an hour-long log has dozens of segments.
    @cached_property
    def x(self) -> FloatArray:
        """(N, m) x_r on the DS axes."""
        return _frozen(take_columns(self.position, self.axis_index))

    @cached_property
    def xdot(self) -> FloatArray:
        """(N, m) xdot_r on the DS axes; raises if no velocity is available."""
        if self.velocity is None:
            raise DataError("streams carry no velocity: estimate it first (dsreplay.velocity)")
        return _frozen(take_columns(self.velocity, self.axis_index))

    @cached_property
    def force_norm(self) -> FloatArray:
        """(N,) ||F_ext|| of the force part, the quantity the adaptation gate thresholds."""
        f = self.wrench[:, :3]  # no copy: ||F|| of rows without NaN is that of nan_to_num(F)
        sq = np.einsum("ij,ij->i", f, f)
        if np.isnan(sq).any():  # a NaN force counts as 0
            f = np.nan_to_num(f)
            sq = np.einsum("ij,ij->i", f, f)
        return _frozen(np.asarray(np.sqrt(sq), dtype=np.float64))

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def with_velocity(self, velocity: FloatArray, **info: Any) -> Streams:
        """A copy with ``velocity`` set (and ``info`` updated)."""
        return replace(self, velocity=np.asarray(velocity, dtype=np.float64),
                       info={**self.info, **info})
