"""Settings of the physics simulator and their per-task defaults.

The defaults make logs that look like the paper's closed-loop experiments (Sec. III) and that
the offline replay can fit: one long interaction (polishing: 5-45 s of 60 s; pick-and-place:
the human corrects the pick target, then the place target), a human of gain K_h = 400 N s/m
against the controller's D = 150 N s/m (Eq. 8's alpha ~ 0.73), a 20 N press that keeps the force
gate open, and adaptation rates that converge within a 30-40 s interaction.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from numbers import Integral, Real
from typing import Any

import numpy as np

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.ds import make_task
from dsreplay.ds.base import Task
from dsreplay.ds.params import Parameters
from dsreplay.errors import ConfigError
from dsreplay.sim.physics.controller import ControllerGains
from dsreplay.sim.physics.human import HumanConfig, Interaction
from dsreplay.sim.physics.sensor import SensorConfig
from dsreplay.validation import Boolean, Interval, Table, check, check_keys

#: Default intent of the polishing human (cx, cy, a, b, phi): centre moved 5-6 cm, a more
#: elongated, rotated ellipse -- within reach of the LWR 4+ on the default table.
POLISHING_STAR = (-0.45, 0.05, 0.13, 0.08, 0.5)

#: Default via point of the simulated pick-and-place (the registry's via at z = 0.65 m is out
#: of the LWR 4+'s reach with a 13 cm tool pointing down).
PICKPLACE_VIA = (-0.50, 0.0, 0.55)
#: Default intended pick and place targets (heights unchanged: the paper adapts x and y).
PICKPLACE_PICK_STAR = (-0.50, -0.10, 0.35)
PICKPLACE_PLACE_STAR = (-0.66, 0.24, 0.35)


def default_parameters(task: Task) -> Parameters:
    """Theta(0), bounds and adapt flags the simulator uses by default for ``task``.

    Polishing: the registry's. Pick-and-place: the registry's, with the via point moved into
    reach and the target heights not adapted (the paper adapts the 2 horizontal coordinates of
    the active target, Sec. IV).
    """
    params = task.parameters
    if task.kind != "pickplace":
        return params
    overrides: dict[str, dict[str, Any]] = {}
    for axis, value in zip(("x", "y", "z"), PICKPLACE_VIA, strict=True):
        if f"via.{axis}" in params.names:
            overrides[f"via.{axis}"] = {"init": value}
    for label in ("pick", "place"):
        if f"{label}.z" in params.names:
            overrides[f"{label}.z"] = {"adapt": False}
    return params.updated(overrides)


def default_hyper(task: Task) -> Hyperparameters:
    """Adaptation settings that converge within a 30-40 s interaction in the simulator.

    Polishing: the paper's h, window (5 s), K (10) and dt (0.05 s) with a larger rate
    epsilon = 1.5 (normalised units); pick-and-place: the paper's K = 1 with epsilon = 5.
    """
    if task.kind == "pickplace":
        return Hyperparameters(epsilon=5.0, h=0.01, window=0.0, samples=1, dt=0.05)
    return Hyperparameters(epsilon=1.5, h=0.01, window=5.0, samples=10, dt=0.05)


def default_gains(task: Task) -> ControllerGains:
    """Eq. 2's D = 150 N s/m; pick-and-place stiffer in z (D_z = 400 N s/m) so that the
    human's 12 N press sinks the gripper by ~1.5 cm only (K_p = 2/s)."""
    if "z" in task.axes:
        return ControllerGains(damping_z=400.0)
    return ControllerGains()


def default_human(task: Task, params: Parameters, duration: float) -> HumanConfig:
    """One intent per task, fitted into ``duration``.

    Polishing: guidance toward :data:`POLISHING_STAR` over 5-45 s (of the default 60 s;
    shorter runs scale it down). Pick-and-place: the human corrects the pick target from 1 s
    while the robot reaches for it, then the place target (each engagement waits for a turn of
    its DS that leaves time to hold the robot in it, :func:`~dsreplay.sim.truth.can_engage`).
    """
    if task.kind == "pickplace":
        star = params.init.copy()
        for label, target in (("pick", PICKPLACE_PICK_STAR), ("place", PICKPLACE_PLACE_STAR)):
            for axis, value in zip(("x", "y", "z"), target, strict=True):
                name = f"{label}.{axis}"
                if name in params.names:
                    star[params.index(name)] = value
        theta = tuple(float(v) for v in star)
        scale = min(1.0, duration / 60.0)
        a, b, c = 1.0 * scale, 20.0 * scale, 48.0 * scale
        return HumanConfig(
            interactions=(Interaction(a, b, theta, "pick"), Interaction(b, c, theta, "place")),
            k_h=400.0, press=15.0)
    if task.kind == "polishing" and params.p == 5:
        scale = min(1.0, duration / 60.0)
        return HumanConfig(interactions=(Interaction(5.0 * scale, 45.0 * scale,
                                                     POLISHING_STAR),))
    return HumanConfig()


_POSITIVE = [Interval(Real, 0, None, closed="neither")]
_NONNEG = [Interval(Real, 0, None)]
#: Declared constraints of ``[sim]``'s scalars (checked by :func:`dsreplay.validation.check`).
CONSTRAINTS: Table = {
    "duration": _POSITIVE,  # logged time [s]; 60 s, the paper's polishing run (Sec. III-A)
    "settle": _NONNEG,  # [s]
    "rate": [Interval(Real, 200, None)],  # [Hz]: the impedance controller needs >= 200 Hz
    "log_rate": _POSITIVE,  # [Hz]; must also divide rate (checked in resolved())
    "surface_z": [Interval(Real)],  # [m]
    "preload": _NONNEG,  # [N]
    "friction": _NONNEG,
    "pad_stiffness": _POSITIVE,  # [N/m]
    "adapt": [Boolean()],
    "seed": [Interval(Integral, 0, None)],  # numpy's generators need a seed >= 0
}


@dataclass(frozen=True)
class SimConfig:
    """Everything :func:`~dsreplay.sim.physics.simulate` needs. ``None`` = per-task default.

    Attributes:
        task: registered task kind (``"polishing"``, ``"pickplace"`` or a user DS).
        constants: DS constants (the ``[task.ds]`` table of a config).
        axes: position axes the DS lives on (default: the task's).
        params: the robot's Theta(0), bounds and adapt flags (:func:`default_parameters`).
        hyper: the online law's settings (:func:`default_hyper`).
        adapt: run the law online (closed loop, on by default); ``False`` logs a robot that
            keeps Theta(0) (the switching rule of pick-and-place still runs).
        human: the human's intervals, intents, gain, press and noise (:func:`default_human`).
        sensor: noise, bias, filtering and frame of the logged signals.
        gains: the impedance controller's gains (Eq. 2) (:func:`default_gains`).
        robot: robosuite robot (``"LWR4"`` = KUKA LWR 4+, ``"IIWA"``, ``"Panda"``, ...).
        duration: logged time [s]; settle: unlogged time before it, robot holding still [s].
        rate: control and physics rate [Hz]; log_rate: logging rate [Hz] (divides rate).
        x0: start position on the DS axes (polishing: on the initial limit cycle;
            pick-and-place: the via point).
        surface_z: table top height in base_link [m]; table_center: its (x, y) [m].
        preload: contact force the controller keeps on the table when nobody pushes [N].
        friction: sliding friction coefficient between pad and table (wet polishing).
        pad_stiffness: spring of the sprung polishing pad [N/m].
        seed: random seed (noise, bias).
    """

    task: str = "polishing"
    constants: Mapping[str, float] = field(default_factory=dict)
    axes: tuple[str, ...] | None = None
    params: Parameters | None = None
    hyper: Hyperparameters | None = None
    adapt: bool = True
    human: HumanConfig | None = None
    sensor: SensorConfig = field(default_factory=SensorConfig)
    gains: ControllerGains | None = None
    robot: str = "LWR4"
    duration: float = 60.0
    settle: float = 1.0
    rate: float = 500.0
    log_rate: float = 500.0
    x0: tuple[float, ...] | None = None
    surface_z: float = -0.20
    table_center: tuple[float, float] = (-0.5, 0.0)
    preload: float = 2.0
    friction: float = 0.05
    pad_stiffness: float = 800.0
    seed: int = 0

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], prefix: str = "sim") -> SimConfig:
        """Build from a (TOML/JSON) table shaped like :meth:`to_dict`; every key optional.

        ``params`` holds per-parameter overrides ``{name: {init, min, max, adapt}}``;
        ``hyper`` overrides of the default law settings; ``human`` overrides of the default
        human, whose ``interactions`` list ``{t_start, t_end, theta_star, mode}`` tables with
        ``theta_star`` either the whole Theta (a list of p values) or ``{name: value}`` (the
        other parameters keep Theta(0)). Unknown keys raise :class:`ConfigError`.
        """
        check_keys(prefix, (f.name for f in dataclasses.fields(cls)), values)
        v = dict(values)
        check(prefix, CONSTRAINTS, v)
        out: dict[str, Any] = {}
        for key in ("task", "robot"):
            if key in v:
                if not isinstance(v[key], str):
                    raise ConfigError(f"{prefix}.{key}", f"must be a string, got {v[key]!r}")
                out[key] = v[key]
        for key in ("duration", "settle", "rate", "log_rate", "surface_z", "preload",
                    "friction", "pad_stiffness"):
            if key in v:
                out[key] = _number(v[key], f"{prefix}.{key}")
        for key in ("seed", "adapt"):
            if key in v:
                out[key] = v[key]
        if "constants" in v:
            if not isinstance(v["constants"], Mapping):
                raise ConfigError(f"{prefix}.constants", "must be a table of DS constants")
            out["constants"] = dict(v["constants"])
        for key, n in (("axes", None), ("x0", None), ("table_center", 2)):
            if key in v and v[key] is not None:
                seq = v[key]
                if not isinstance(seq, list | tuple) or (n is not None and len(seq) != n):
                    raise ConfigError(f"{prefix}.{key}", f"must be a list, got {seq!r}")
                out[key] = tuple(seq) if key == "axes" else tuple(
                    _number(x, f"{prefix}.{key}") for x in seq)
        base = cls(**out)
        task = make_task(base.task, dict(base.constants), base.axes)
        params = default_parameters(task)
        if "params" in v:
            if not isinstance(v["params"], Mapping):
                raise ConfigError(f"{prefix}.params", "must be a table of {init, min, max, "
                                  "adapt} per parameter")
            params = params.updated(v["params"])
        task = task.with_parameters(params)
        hyper = default_hyper(task)
        if "hyper" in v:
            if not isinstance(v["hyper"], Mapping):
                raise ConfigError(f"{prefix}.hyper", "must be a table")
            hyper = Hyperparameters.from_dict({**hyper.as_dict(), **dict(v["hyper"])},
                                              prefix=f"{prefix}.hyper")
        human = default_human(task, params, base.duration)
        if "human" in v:
            human = _human_from(v["human"], human, task, params, f"{prefix}.human")
        sensor = SensorConfig()
        if "sensor" in v:
            sensor = _dataclass_from(SensorConfig, v["sensor"], f"{prefix}.sensor")
        gains = default_gains(task)
        if "gains" in v:
            if not isinstance(v["gains"], Mapping):
                raise ConfigError(f"{prefix}.gains", "must be a table")
            gains = _dataclass_from(ControllerGains, {**gains.as_dict(), **dict(v["gains"])},
                                    f"{prefix}.gains")
        return replace(base, params=params, hyper=hyper, human=human, sensor=sensor,
                       gains=gains)

    def make_task(self) -> Task:
        task = make_task(self.task, dict(self.constants), self.axes)
        if self.params is not None:
            task = task.with_parameters(self.params)
        return task

    def resolved(self) -> SimConfig:
        """A copy with every ``None`` replaced by its per-task default, validated."""
        check("sim", CONSTRAINTS, self)
        ratio = self.rate / self.log_rate
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError("sim.log_rate", f"must divide the control rate {self.rate} Hz, "
                              f"got {self.log_rate}")
        base = make_task(self.task, dict(self.constants), self.axes)
        params = self.params if self.params is not None else default_parameters(base)
        task = base.with_parameters(params)
        hyper = self.hyper if self.hyper is not None else default_hyper(task)
        human = self.human if self.human is not None else default_human(
            task, params, self.duration)
        human.validate(task, self.duration)
        self.sensor.validate()
        if self.x0 is not None and len(self.x0) != task.dim:
            raise ConfigError("sim.x0", f"needs {task.dim} values on axes {list(task.axes)}")
        gains = self.gains if self.gains is not None else default_gains(task)
        return replace(self, axes=tuple(task.axes), params=params, hyper=hyper, human=human,
                       gains=gains)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (after :meth:`resolved`)."""
        cfg = self.resolved()
        assert cfg.params is not None and cfg.hyper is not None and cfg.human is not None
        assert cfg.gains is not None
        h = cfg.human
        return {
            "task": cfg.task, "constants": {k: float(v) for k, v in cfg.constants.items()},
            "axes": list(cfg.axes or ()), "params": cfg.params.as_dict(),
            "hyper": cfg.hyper.as_dict(), "adapt": cfg.adapt,
            "human": {
                "interactions": [{"t_start": it.t_start, "t_end": it.t_end,
                                  "theta_star": list(it.theta_star), "mode": it.mode}
                                 for it in h.interactions],
                "k_h": h.k_h, "press": h.press, "press_direction": list(h.press_direction),
                "noise": h.noise, "noise_tau": h.noise_tau, "ramp": h.ramp,
                "max_force": h.max_force, "rate": h.rate,
            },
            "sensor": {k: getattr(cfg.sensor, k) for k in cfg.sensor.__dataclass_fields__},
            "gains": cfg.gains.as_dict(), "robot": cfg.robot, "duration": cfg.duration,
            "settle": cfg.settle, "rate": cfg.rate, "log_rate": cfg.log_rate,
            "x0": None if cfg.x0 is None else list(cfg.x0), "surface_z": cfg.surface_z,
            "table_center": list(cfg.table_center), "preload": cfg.preload,
            "friction": cfg.friction, "pad_stiffness": cfg.pad_stiffness, "seed": cfg.seed,
        }


def _number(x: Any, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise ConfigError(where, f"must be a finite number, got {x!r}")
    return float(x)


def _dataclass_from(cls: type[Any], values: Any, where: str) -> Any:
    if not isinstance(values, Mapping):
        raise ConfigError(where, "must be a table")
    known = {f.name for f in dataclasses.fields(cls)}
    for key in values:
        if key not in known:
            raise ConfigError(f"{where}.{key}", f"unknown key; expected one of "
                              f"{', '.join(sorted(known))}")
    vals = {k: (tuple(x) if isinstance(x, list) else x) for k, x in values.items()}
    try:
        return cls(**vals)
    except TypeError as exc:
        raise ConfigError(where, str(exc)) from None


def _theta_star(value: Any, params: Parameters, where: str) -> tuple[float, ...]:
    if isinstance(value, Mapping):
        star = params.init.copy()
        for name, x in value.items():
            if name not in params.names:
                raise ConfigError(f"{where}.{name}", f"unknown parameter; expected one of "
                                  f"{', '.join(params.names)}")
            star[params.index(name)] = _number(x, f"{where}.{name}")
        return tuple(float(x) for x in star)
    if not isinstance(value, list | tuple) or len(value) != params.p:
        raise ConfigError(where, f"must list {params.p} values ({', '.join(params.names)}) or "
                          f"be a table {{name = value}}")
    return tuple(_number(x, where) for x in value)


def _human_from(values: Any, default: HumanConfig, task: Task, params: Parameters,
                where: str) -> HumanConfig:
    if not isinstance(values, Mapping):
        raise ConfigError(where, "must be a table")
    vals = dict(values)
    its = default.interactions
    if "interactions" in vals:
        raw = vals.pop("interactions")
        if not isinstance(raw, list | tuple):
            raise ConfigError(f"{where}.interactions", "must be a list of tables")
        items = []
        for i, it in enumerate(raw):
            w = f"{where}.interactions[{i}]"
            if not isinstance(it, Mapping):
                raise ConfigError(w, "must be a table {t_start, t_end, theta_star, mode}")
            for key in it:
                if key not in ("t_start", "t_end", "theta_star", "mode"):
                    raise ConfigError(f"{w}.{key}", "unknown key; expected t_start, t_end, "
                                      "theta_star, mode")
            if "t_start" not in it or "t_end" not in it:
                raise ConfigError(w, "needs t_start and t_end")
            star = (_theta_star(it["theta_star"], params, f"{w}.theta_star")
                    if "theta_star" in it else tuple(float(x) for x in params.init))
            mode = it.get("mode")
            if mode is not None and not isinstance(mode, str):
                raise ConfigError(f"{w}.mode", f"must be a mode name, got {mode!r}")
            items.append(Interaction(_number(it["t_start"], f"{w}.t_start"),
                                     _number(it["t_end"], f"{w}.t_end"), star, mode))
        its = tuple(items)
    base = {f.name: getattr(default, f.name) for f in dataclasses.fields(HumanConfig)}
    base.update(vals)
    base["interactions"] = its
    human: HumanConfig = _dataclass_from(HumanConfig, base, where)
    del task
    return human


def start_position(task: Task, params: Parameters, x0: tuple[float, ...] | None,
                   axis_index: list[int], surface_z: float) -> np.ndarray[Any, Any]:
    """3-D start of the TCP in base_link: on the initial limit cycle / at the via point."""
    p = np.array([-0.5, 0.0, surface_z])
    if x0 is not None:
        p[axis_index] = x0
    elif task.settings.get("ds") == "polishing":
        mode = task.modes[task.cycle[0]]
        cx, cy, a, _, phi = params.init[list(mode.index)]
        r = float(mode.ds.constants().get("radius", 1.0))
        p[axis_index] = [cx + r * a * np.cos(phi), cy + r * a * np.sin(phi)]
    elif task.kind == "pickplace":
        via = [task.modes[i] for i in range(len(task.modes)) if task.modes[i].name == "via"]
        src = via[0] if via else task.modes[task.cycle[0]]
        p[axis_index] = params.init[list(src.index)]
    else:
        mode = task.modes[task.cycle[0]]
        p[axis_index[:len(mode.index)]] = params.init[list(mode.index)][:len(axis_index)]
    return p
