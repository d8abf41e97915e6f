"""Adaptation layer: the law of Eqs. 4-7, its offline replay and an online adapter."""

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
