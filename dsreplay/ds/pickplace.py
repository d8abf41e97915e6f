"""Pick-and-place: three linear attractors cycled pick -> via -> place -> via (Sec. II-B-2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from dsreplay.ds import _kernels
from dsreplay.ds.base import Array, DynamicalSystem, limit_norm


@dataclass(frozen=True)
class AttractorDS(DynamicalSystem):
    """f(x; xbar) = -kp (x - xbar), norm-clipped to ``velocity_limit``; Theta = xbar.

    ``kp`` is the diagonal gain K_p (one value for every axis) [1/s].
    """

    kp: float = 2.0
    velocity_limit: float = 0.2
    label: str = "target"
    axis_names: tuple[str, ...] = ("x", "y", "z")

    name: ClassVar[str] = "attractor"

    @property
    def dim(self) -> int:  # type: ignore[override]
        return len(self.axis_names)

    @property
    def param_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(f"{self.label}.{a}" for a in self.axis_names)

    def __call__(self, x: Array, theta: Array) -> Array:
        """xdot_d = -K_p (x - xbar) with the velocity limit."""
        return limit_norm(_kernels.attractor(x, theta, self.kp), self.velocity_limit)

    def compiled_kernel(self) -> int | None:
        return _kernels.ATTRACTOR if type(self) is AttractorDS else None

    def constants(self) -> dict[str, float]:
        return {"kp": self.kp, "velocity_limit": self.velocity_limit}


PICKPLACE_CYCLE = ("pick", "via", "place", "via")
