"""Option parsing shared by the simulators and ``dsreplay simulate``."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dsreplay.ds.base import Task
from dsreplay.errors import ConfigError


def parse_intent(task: Task, text: str | None, base: NDArray[np.float64]) -> NDArray[np.float64]:
    """``"cx=-0.45,cy=0.08"`` -> the whole Theta*: named values over ``base``."""
    star = np.asarray(base, dtype=np.float64).copy()
    if not text:
        return star
    for item in text.split(","):
        if "=" not in item:
            raise ConfigError("--intent", f"expected NAME=VALUE items, got {item!r}")
        name, value = (s.strip() for s in item.split("=", 1))
        if name not in task.param_names:
            raise ConfigError("--intent", f"unknown parameter {name!r}; expected one of "
                              f"{', '.join(task.param_names)}")
        try:
            star[task.param_names.index(name)] = float(value)
        except ValueError:
            raise ConfigError("--intent", f"{name}: {value!r} is not a number") from None
    return star


def parse_intervals(text: str, duration: float) -> list[tuple[float, float]]:
    """``"10-40,55-85"`` -> [(10, 40), (55, 85)], checked against the duration."""
    spans = []
    for item in text.split(","):
        try:
            a, b = (float(v) for v in item.split("-"))
        except ValueError:
            raise ConfigError("--interactions", f"expected START-END in seconds, got "
                              f"{item!r}") from None
        if not 0 <= a < b <= duration:
            raise ConfigError("--interactions", f"{item}: need 0 <= start < end <= duration "
                              f"({duration} s)")
        spans.append((a, b))
    return spans
