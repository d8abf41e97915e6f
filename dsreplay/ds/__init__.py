"""Dynamical systems layer: f(x; Theta), T(Theta) (Eq. 3), tasks and their registry."""

from dsreplay.ds.base import DynamicalSystem, Mode, Task, limit_norm, single_mode_task
from dsreplay.ds.params import Parameters
from dsreplay.ds.pickplace import AttractorDS
from dsreplay.ds.polishing import PolishingDS, ellipse_errors
from dsreplay.ds.registry import available_tasks, make_task, register_ds, register_task

__all__ = [
    "AttractorDS",
    "DynamicalSystem",
    "Mode",
    "Parameters",
    "PolishingDS",
    "Task",
    "available_tasks",
    "ellipse_errors",
    "limit_norm",
    "make_task",
    "register_ds",
    "register_task",
    "single_mode_task",
]
