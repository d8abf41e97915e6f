"""Task registry: built-in and user dynamical systems, looked up by name.

A factory takes the DS constants (``[task.ds]`` of the config) and the axes and returns a
:class:`~dsreplay.ds.base.Task`. The built-ins are registered through the same path as user
systems::

    from dsreplay.ds import DynamicalSystem, register_ds

    @register_ds("spiral", defaults={"k": {"init": 1.0, "min": 0.1, "max": 5.0}})
    class Spiral(DynamicalSystem):
        param_names = ("k",)
        dim = 2
        def __call__(self, x, theta): ...
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from importlib import metadata as importlib_metadata
from typing import Any, TypeVar

import numpy as np

from dsreplay.ds.base import DynamicalSystem, Mode, Task, single_mode_task
from dsreplay.ds.params import Parameters
from dsreplay.ds.pickplace import PICKPLACE_CYCLE, AttractorDS
from dsreplay.ds.polishing import PolishingDS
from dsreplay.errors import ConfigError

TaskFactory = Callable[[Mapping[str, Any], Sequence[str] | None], Task]

_REGISTRY: dict[str, TaskFactory] = {}
#: Every registration in order (a name registered twice appears twice): lets a plugin loader
#: see what one import registered, even when it replaces an earlier task of the same name.
_HISTORY: list[str] = []

#: Entry-point group of installed packages that provide tasks: ``spiral = "mypkg.spiral"``;
#: loaded lazily, when a task of that name is asked for and not yet registered.
ENTRY_POINT_GROUP = "dsreplay.tasks"

D = TypeVar("D", bound=type[DynamicalSystem])


def register_task(name: str) -> Callable[[TaskFactory], TaskFactory]:
    """Register a task factory ``factory(constants, axes) -> Task`` under ``name``."""

    def deco(factory: TaskFactory) -> TaskFactory:
        _REGISTRY[name] = factory
        _HISTORY.append(name)
        return factory

    return deco


def _constants(cls: type[Any], constants: Mapping[str, Any], allowed: Sequence[str],
               kind: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in constants.items():
        if key not in allowed:
            raise ConfigError(f"task.ds.{key}", f"unknown constant for {kind!r}; expected one "
                              f"of {', '.join(allowed)}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"task.ds.{key}", f"must be a number, got {value!r}")
        if not np.isfinite(value) or value <= 0:
            raise ConfigError(f"task.ds.{key}", f"must be a positive number, got {value!r}")
        out[key] = float(value)
    return out


def register_ds(name: str, defaults: Mapping[str, Mapping[str, Any]],
                axes: Sequence[str] = ("x", "y")) -> Callable[[D], D]:
    """Register a single-mode task built from a :class:`DynamicalSystem` subclass.

    ``defaults`` gives each parameter's ``init``, ``min``, ``max`` (and optionally
    ``adapt``); constants of the config's ``[task.ds]`` go to the class constructor.
    """

    def deco(cls: D) -> D:
        def factory(constants: Mapping[str, Any], task_axes: Sequence[str] | None) -> Task:
            try:
                ds = cls(**dict(constants))
            except TypeError as exc:
                raise ConfigError("task.ds", f"bad constants for {name!r}: {exc}") from None
            names = tuple(ds.param_names)
            missing = [n for n in names if n not in defaults]
            if missing:
                raise ConfigError("task.params", f"no defaults for {missing} of {name!r}")
            params = Parameters(
                names,
                np.array([defaults[n]["init"] for n in names], dtype=float),
                np.array([defaults[n].get("min", -np.inf) for n in names], dtype=float),
                np.array([defaults[n].get("max", np.inf) for n in names], dtype=float),
                np.array([defaults[n].get("adapt", True) for n in names], dtype=bool),
            )
            return single_mode_task(name, ds, params, tuple(task_axes or axes))

        _REGISTRY[name] = factory
        _HISTORY.append(name)
        return cls

    return deco


def available_tasks() -> list[str]:
    """Names of the registered tasks (entry points not yet loaded are not listed)."""
    return sorted(_REGISTRY)


def registrations() -> int:
    """How many registrations so far; ``registered_since(n)`` lists those after ``n``."""
    return len(_HISTORY)


def registered_since(n: int) -> list[str]:
    return sorted(set(_HISTORY[n:]))


def entry_point_tasks() -> dict[str, str]:
    """Installed ``dsreplay.tasks`` entry points: task name -> ``module[:object]``."""
    return {ep.name: ep.value for ep in importlib_metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _load_entry_point(kind: str) -> bool:
    """Import the ``dsreplay.tasks`` entry point named ``kind``; True if it registered it."""
    eps = [ep for ep in importlib_metadata.entry_points(group=ENTRY_POINT_GROUP)
           if ep.name == kind]
    if not eps:
        return False
    ep = eps[0]
    where = f"entry point {ENTRY_POINT_GROUP}:{kind} ({ep.value})"
    try:
        ep.load()
    except Exception as exc:
        raise ConfigError("task.kind", f"{where}: import failed: {type(exc).__name__}: "
                          f"{exc}") from None
    if kind not in _REGISTRY:
        raise ConfigError("task.kind", f"{where} was imported but registered no task "
                          f"{kind!r} (call register_ds({kind!r}, ...) at import)")
    return True


def make_task(kind: str, constants: Mapping[str, Any] | None = None,
              axes: Sequence[str] | None = None) -> Task:
    """Build the registered task ``kind`` with DS ``constants`` on ``axes``.

    An unknown ``kind`` is looked up in the ``dsreplay.tasks`` entry points first.
    """
    if kind not in _REGISTRY and not _load_entry_point(kind):
        installed = sorted(set(entry_point_tasks()) - set(_REGISTRY))
        raise ConfigError("task.kind", f"unknown task {kind!r}; registered: "
                          f"{', '.join(available_tasks())}"
                          + (f"; installed: {', '.join(installed)}" if installed else "")
                          + f"; a DS of your own: --plugin FILE.py or MODULE (or a "
                          f"{ENTRY_POINT_GROUP} entry point)")
    factory = _REGISTRY[kind]
    return factory(dict(constants or {}), None if axes is None else tuple(axes))


POLISHING_DEFAULTS: dict[str, dict[str, Any]] = {
    "cx": {"init": -0.5, "min": -0.7, "max": -0.3},
    "cy": {"init": 0.0, "min": -0.2, "max": 0.2},
    "a": {"init": 0.10, "min": 0.04, "max": 0.20},
    "b": {"init": 0.10, "min": 0.04, "max": 0.20},
    "phi": {"init": 0.0, "min": -np.pi / 2, "max": np.pi / 2},
}


PICKPLACE_DEFAULTS: dict[str, dict[str, Any]] = {
    "pick": {"init": [-0.60, -0.20, 0.35], "min": [-0.8, -0.4, 0.3], "max": [-0.3, 0.4, 0.7]},
    "via": {"init": [-0.55, 0.00, 0.65], "min": [-0.8, -0.4, 0.3], "max": [-0.3, 0.4, 0.8],
            "adapt": False},
    "place": {"init": [-0.60, 0.20, 0.35], "min": [-0.8, -0.4, 0.3], "max": [-0.3, 0.4, 0.7]},
}


@register_task("pickplace")
def _pickplace(constants: Mapping[str, Any], axes: Sequence[str] | None) -> Task:
    """Three attractors (pick, via, place) cycled pick -> via -> place -> via."""
    axes = tuple(axes or ("x", "y", "z"))
    allowed = ("kp", "velocity_limit", "switch_radius")
    c = _constants(AttractorDS, constants, allowed, "pickplace")
    switch_radius = c.pop("switch_radius", 0.05)
    lookup = {"x": 0, "y": 1, "z": 2}
    modes, names, init, lo, hi, adapt = [], [], [], [], [], []
    for i, label in enumerate(("pick", "via", "place")):
        ds = AttractorDS(label=label, axis_names=axes, **c)
        modes.append(Mode(label, ds, tuple(range(i * len(axes), (i + 1) * len(axes)))))
        spec = PICKPLACE_DEFAULTS[label]
        cols = [lookup[a] for a in axes]
        names += list(ds.param_names)
        init += [spec["init"][j] for j in cols]
        lo += [spec["min"][j] for j in cols]
        hi += [spec["max"][j] for j in cols]
        adapt += [spec.get("adapt", True)] * len(axes)
    params = Parameters(tuple(names), np.array(init), np.array(lo), np.array(hi),
                        np.array(adapt, dtype=bool))
    cycle = tuple(("pick", "via", "place").index(n) for n in PICKPLACE_CYCLE)
    return Task("pickplace", tuple(modes), cycle, params, "attractor", switch_radius, axes,
                {"ds": "attractor"})


@register_task("polishing")
def _polishing(constants: Mapping[str, Any], axes: Sequence[str] | None) -> Task:
    """The 5-parameter ellipse limit cycle on the table plane."""
    allowed = [f.name for f in dataclasses.fields(PolishingDS)]
    ds = PolishingDS(**_constants(PolishingDS, constants, allowed, "polishing"))
    d = POLISHING_DEFAULTS
    names = ds.param_names
    params = Parameters(names, np.array([d[n]["init"] for n in names]),
                        np.array([d[n]["min"] for n in names]),
                        np.array([d[n]["max"] for n in names]), np.ones(5, dtype=bool))
    task = single_mode_task("polishing", ds, params, tuple(axes or ("x", "y")))
    return Task(task.kind, task.modes, task.cycle, task.parameters, task.switching,
                task.switch_radius, task.axes, {"ds": "polishing"})


#: Bounds of the single attractor's target [m] (any point within a metre of the base).
ATTRACTOR_DEFAULTS: dict[str, float] = {"init": 0.0, "min": -1.0, "max": 1.0}


@register_task("attractor")
def _attractor(constants: Mapping[str, Any], axes: Sequence[str] | None) -> Task:
    """One linear attractor xdot = -kp (x - target), the target adapted (demonstrations).

    Constants ``kp`` [1/s] (default 2) and ``velocity_limit`` [m/s] (default 1 m/s: well
    above hand-guided motion). The target is ``[task.targets] target = { init = [...] }``.
    """
    axes = tuple(axes or ("x", "y"))
    c = _constants(AttractorDS, constants, ("kp", "velocity_limit"), "attractor")
    c.setdefault("velocity_limit", 1.0)
    ds = AttractorDS(label="target", axis_names=axes, **c)
    p = len(axes)
    d = ATTRACTOR_DEFAULTS
    params = Parameters(ds.param_names, np.full(p, d["init"]), np.full(p, d["min"]),
                        np.full(p, d["max"]), np.ones(p, dtype=bool))
    return Task("attractor", (Mode("target", ds, tuple(range(p))),), (0,), params, "none",
                0.0, axes, {"ds": "attractor"})
