"""Adaptation layer: the law of Eqs. 4-7, its offline replay and an online adapter.

The names below are imported on first use: ``from dsreplay.adaptation.hyper import
Hyperparameters`` (the configuration) does not start numba, which the replay needs.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dsreplay.adaptation.hyper import Hyperparameters
    from dsreplay.adaptation.law import StepResult, law_step, window_gradient
    from dsreplay.adaptation.online import OnlineAdapter
    from dsreplay.adaptation.replay import (
        ReplayResult,
        Windows,
        make_windows,
        replay,
        replay_many,
    )
    from dsreplay.ds.params import Parameters

_WHERE = {
    "Hyperparameters": "dsreplay.adaptation.hyper",
    "OnlineAdapter": "dsreplay.adaptation.online",
    "Parameters": "dsreplay.ds.params",
    "ReplayResult": "dsreplay.adaptation.replay",
    "StepResult": "dsreplay.adaptation.law",
    "Windows": "dsreplay.adaptation.replay",
    "law_step": "dsreplay.adaptation.law",
    "make_windows": "dsreplay.adaptation.replay",
    "replay": "dsreplay.adaptation.replay",
    "replay_many": "dsreplay.adaptation.replay",
    "window_gradient": "dsreplay.adaptation.law",
}

__all__ = [
    "Hyperparameters",
    "OnlineAdapter",
    "Parameters",
    "ReplayResult",
    "StepResult",
    "Windows",
    "law_step",
    "make_windows",
    "replay",
    "replay_many",
    "window_gradient",
]


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(where), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_WHERE])
