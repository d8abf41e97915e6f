"""Adapted parameters Theta: names, initial values, bounds and which ones adapt."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Parameters:
    """The parameter vector Theta = [theta_1 ... theta_p] of a task (Sec. II-B).

    Attributes:
        names: parameter names, e.g. ``("cx", "cy", "a", "b", "phi")``.
        init: Theta(0), the robot's parameters before any interaction.
        lower, upper: bounds; the normalised coordinate is u = (theta - lower) / (upper - lower).
        adapt: which parameters the law may move (a fixed target has ``adapt = False``).
        prefix: config key prefix used in error messages.
    """

    names: tuple[str, ...]
    init: FloatArray
    lower: FloatArray
    upper: FloatArray
    adapt: NDArray[np.bool_]
    prefix: str = field(default="task.params", compare=False)

    def __post_init__(self) -> None:
        p = len(self.names)
        for attr in ("init", "lower", "upper"):
            arr = np.asarray(getattr(self, attr), dtype=np.float64)
            if arr.shape != (p,):
                raise ConfigError(f"{self.prefix}.{attr}", f"expected {p} values, got {arr.shape}")
            object.__setattr__(self, attr, arr)
        adapt = np.asarray(self.adapt, dtype=bool)
        if adapt.shape != (p,):
            raise ConfigError(f"{self.prefix}.adapt", f"expected {p} flags, got {adapt.shape}")
        object.__setattr__(self, "adapt", adapt)
        if len(set(self.names)) != p:
            raise ConfigError(self.prefix, f"parameter names must be unique: {self.names}")
        for i, name in enumerate(self.names):
            key = f"{self.prefix}.{name}"
            lo, hi, x0 = self.lower[i], self.upper[i], self.init[i]
            if not np.isfinite(x0):
                raise ConfigError(f"{key}.init", "must be a finite number")
            if np.isnan(lo) or np.isnan(hi) or not lo < hi:
                raise ConfigError(f"{key}.min", f"min ({lo}) must be below max ({hi})")
            if not lo <= x0 <= hi:
                raise ConfigError(f"{key}.init", f"{x0} lies outside its bounds [{lo}, {hi}]")

    @property
    def p(self) -> int:
        return len(self.names)

    @property
    def span(self) -> FloatArray:
        """upper - lower (inf where unbounded)."""
        return np.asarray(self.upper - self.lower, dtype=np.float64)

    @property
    def bounded(self) -> bool:
        return bool(np.all(np.isfinite(self.lower) & np.isfinite(self.upper)))

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise ConfigError(f"{self.prefix}.{name}", f"unknown parameter; known: "
                              f"{', '.join(self.names)}") from None

    def normalize(self, theta: FloatArray) -> FloatArray:
        """u = (theta - lower) / (upper - lower), the authors' normalised coordinates."""
        return np.asarray((np.asarray(theta) - self.lower) / self.span, dtype=np.float64)

    def denormalize(self, u: FloatArray) -> FloatArray:
        return np.asarray(self.lower + np.asarray(u) * self.span, dtype=np.float64)

    def with_init(self, init: Sequence[float] | FloatArray) -> Parameters:
        return Parameters(self.names, np.asarray(init, dtype=np.float64), self.lower,
                          self.upper, self.adapt, self.prefix)

    def updated(self, overrides: Mapping[str, Mapping[str, Any]]) -> Parameters:
        """A copy with per-parameter overrides ``{name: {"init"|"min"|"max"|"adapt": v}}``."""
        init, lower, upper = self.init.copy(), self.lower.copy(), self.upper.copy()
        adapt = self.adapt.copy()
        for name, spec in overrides.items():
            i = self.index(name)
            for key, value in spec.items():
                where = f"{self.prefix}.{name}.{key}"
                if key == "adapt":
                    if not isinstance(value, bool):
                        raise ConfigError(where, f"must be true or false, got {value!r}")
                    adapt[i] = value
                    continue
                if key not in ("init", "min", "max"):
                    raise ConfigError(where, "unknown key; expected init, min, max or adapt")
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ConfigError(where, f"must be a number, got {value!r}")
                {"init": init, "min": lower, "max": upper}[key][i] = float(value)
        return Parameters(self.names, init, lower, upper, adapt, self.prefix)

    def as_dict(self) -> dict[str, dict[str, Any]]:
        return {n: {"init": float(self.init[i]), "min": float(self.lower[i]),
                    "max": float(self.upper[i]), "adapt": bool(self.adapt[i])}
                for i, n in enumerate(self.names)}


def format_theta(names: Sequence[str], values: Sequence[float] | None,
                 ci: Sequence[float | None] | None = None) -> str:
    """``cx=-0.4500±0.0012 cy=...``: Theta by name, with its 95 % half-widths where given."""
    if values is None:
        return "-"
    parts = []
    for j, n in enumerate(names):
        s = f"{n}={values[j]:.4f}"
        if ci is not None and ci[j] is not None:
            s += f"±{ci[j]:.4f}"
        parts.append(s)
    return " ".join(parts)
