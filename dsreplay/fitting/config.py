"""The fit configuration: TOML file, the log's embedded config, ``--task`` and ``--set``.

Layers, later ones winning: built-in defaults < the config embedded in the log (metadata
record ``dsreplay.config``, written by ``dsreplay simulate``) < ``--config FILE`` <
``--task KIND`` (a built-in with its defaults: replaces the task section) < ``--set k=v``.
Every key is validated; an unknown key or a bad value raises :class:`ConfigError` naming it.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.analysis.analyze import AnalysisConfig
from dsreplay.ds.base import Task
from dsreplay.ds.registry import make_task
from dsreplay.errors import ConfigError
from dsreplay.streams.validate import Limits
from dsreplay.streams.wrench import check_options as check_wrench_options
from dsreplay.validation import NoneValue, Options, String, Table, check
from dsreplay.velocity.config import VelocityConfig

SECTIONS = ("streams", "task", "adaptation", "velocity", "analysis")
STREAM_KEYS = ("pose", "twist", "wrench", "axes", "time_source", "child_frame", "pose_field",
               "twist_field", "wrench_field", "theta", "mode", "xdot_d", "pose_frame",
               "base_frame", "wrench_frame")  # strings; wrench_bias, tool_mass, tool_com: H4
#: Declared constraints of ``[streams]``' string keys (wrench keys: streams.wrench, limits:
#: streams.validate; axes: distinct x, y, z, checked in _streams).
STREAMS_CONSTRAINTS: Table = {
    **{k: [NoneValue(), String()] for k in STREAM_KEYS
       if k not in ("axes", "time_source", "wrench_frame")},
    "time_source": [Options({"header", "log"})],
}
TASK_KEYS = ("kind", "ds", "params", "targets", "mode")  # mode: online | demonstration

#: The task's default hyper-parameters, where the paper gives them (Sec. III).
TASK_ADAPTATION_DEFAULTS: dict[str, dict[str, Any]] = {
    "polishing": {},
    "pickplace": {"samples": 1, "window": 0.0},
}


def parse_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("--config", f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError("--config", f"{path} is not UTF-8 text (byte {exc.start}); save "
                          "it as UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("--config", f"{path} is not valid TOML: {exc}") from None


def parse_set(items: Iterable[str]) -> dict[str, Any]:
    """``["adaptation.epsilon=0.2", 'streams.axes=["x","y"]']`` -> nested dict.

    Values are TOML literals (numbers, booleans, arrays, quoted strings); anything else is
    taken as a plain string.
    """
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError("--set", f"expected KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or any(not p for p in parts) or len(parts) < 2:
            raise ConfigError("--set", f"expected SECTION.KEY=VALUE, got {item!r}")
        try:
            value: Any = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(key, "conflicts with another --set")
        node[parts[-1]] = value
    return out


def merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge; ``top`` wins."""
    out = copy.deepcopy(dict(base))
    for k, v in top.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


@dataclass(frozen=True)
class StreamsSection:
    """``[streams]``: topics (None = detect by type), axes, time source, extras."""

    pose: str | None = None
    twist: str | None = None
    wrench: str | None = None
    axes: tuple[str, ...] | None = None
    time_source: Literal["header", "log"] = "header"
    child_frame: str | None = None
    pose_field: str | None = None
    twist_field: str | None = None
    wrench_field: str | None = None
    theta: str | None = None
    mode: str | None = None
    xdot_d: str | None = None
    pose_frame: str | None = None  # the tf tree (streams/tf.py); wrench keys: streams/wrench.py
    base_frame: str | None = None
    wrench_frame: str = "auto"
    wrench_bias: str | tuple[float, ...] = "none"
    tool_mass: float | None = None
    tool_com: tuple[float, float, float] | None = None
    limits: Limits = field(default_factory=Limits)  # [streams.limits], streams/validate.py


@dataclass(frozen=True)
class FitConfig:
    """A validated configuration for :func:`dsreplay.fitting.fit`."""

    streams: StreamsSection = field(default_factory=StreamsSection)
    task_kind: str = "polishing"
    task_section: dict[str, Any] = field(default_factory=dict)
    hyper: Hyperparameters = field(default_factory=Hyperparameters)
    velocity: VelocityConfig = field(default_factory=VelocityConfig)
    analysis: AnalysisConfig = field(default_factory=AnalysisConfig)
    raw: dict[str, Any] = field(default_factory=dict)

    def build_task(self, axes: tuple[str, ...] | None = None) -> Task:
        return build_task(self.task_section, axes or self.streams.axes)

    def as_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(self.raw, default=str))  # type: ignore[no-any-return]


def _section(raw: Mapping[str, Any], name: str) -> dict[str, Any]:
    sec = raw.get(name, {})
    if not isinstance(sec, Mapping):
        raise ConfigError(name, f"must be a table, got {type(sec).__name__}")
    return dict(sec)


def _dataclass_from(cls: type[Any], values: Mapping[str, Any], prefix: str) -> Any:
    known = {f.name for f in dataclasses.fields(cls)}
    for key in values:
        if key not in known:
            raise ConfigError(f"{prefix}.{key}", f"unknown key; expected one of "
                              f"{', '.join(sorted(known))}")
    try:
        return cls(**dict(values))
    except TypeError as exc:
        raise ConfigError(prefix, str(exc)) from None


def _streams(values: Mapping[str, Any]) -> StreamsSection:
    vals = dict(values)
    for key, v in vals.items():
        if key == "axes":
            if (not isinstance(v, list | tuple) or not v
                    or not all(a in ("x", "y", "z") for a in v) or len(set(v)) != len(v)):
                raise ConfigError("streams.axes", f"must be a list of distinct axes among "
                                  f"x, y, z, got {v!r}")
            vals[key] = tuple(v)
        elif key == "limits":
            vals[key] = Limits.from_mapping(v)
    check("streams", STREAMS_CONSTRAINTS, vals)  # H12: declared once (dsreplay/validation.py)
    _f, vals["wrench_bias"], vals["tool_mass"], vals["tool_com"] = check_wrench_options(
        vals.get("wrench_frame", "auto"), vals.get("wrench_bias", "none"),
        vals.get("tool_mass"), vals.get("tool_com"))
    return _dataclass_from(StreamsSection, vals, "streams")  # type: ignore[no-any-return]


def _param_overrides(task: Task, sec: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """``[task.params]`` and ``[task.targets]`` as per-parameter overrides."""
    over: dict[str, dict[str, Any]] = {}
    params = sec.get("params", {}) or {}
    if not isinstance(params, Mapping):
        raise ConfigError("task.params", "must be a table of {init, min, max, adapt}")
    for name, spec in params.items():
        if not isinstance(spec, Mapping):
            raise ConfigError(f"task.params.{name}", "must be a table like "
                              "{ init = ..., min = ..., max = ... }")
        over[name] = dict(spec)
    targets = sec.get("targets", {}) or {}
    if not isinstance(targets, Mapping):
        raise ConfigError("task.targets", "must be a table of targets")
    for label, spec in targets.items():
        where = f"task.targets.{label}"
        if label not in task.mode_names:
            raise ConfigError(where, f"unknown target; expected one of "
                              f"{', '.join(task.mode_names)}")
        if not isinstance(spec, Mapping):
            raise ConfigError(where, "must be a table like { init = [x, y, z], ... }")
        for key, value in spec.items():
            if key == "adapt":
                for a in task.axes:
                    over.setdefault(f"{label}.{a}", {})["adapt"] = value
                continue
            if key not in ("init", "min", "max"):
                raise ConfigError(f"{where}.{key}", "unknown key; expected init, min, max, adapt")
            if not isinstance(value, list) or len(value) != len(task.axes):
                raise ConfigError(f"{where}.{key}", f"must list {len(task.axes)} values "
                                  f"(axes {', '.join(task.axes)})")
            for a, v in zip(task.axes, value, strict=True):
                over.setdefault(f"{label}.{a}", {})[key] = v
    return over


def build_task(sec: Mapping[str, Any], axes: tuple[str, ...] | None) -> Task:
    for key in sec:
        if key not in TASK_KEYS:
            raise ConfigError(f"task.{key}", f"unknown key; expected one of "
                              f"{', '.join(TASK_KEYS)}")
    kind = sec.get("kind", "polishing")
    if not isinstance(kind, str):
        raise ConfigError("task.kind", f"must be a string, got {kind!r}")
    ds = sec.get("ds", {}) or {}
    if not isinstance(ds, Mapping):
        raise ConfigError("task.ds", "must be a table of constants")
    task = make_task(kind, ds, axes)
    over = _param_overrides(task, sec)
    return task.with_parameters(task.parameters.updated(over)) if over else task


BUDGET_EVALUATIONS = 2e9
"""Most window samples (updates x K) one replay may evaluate."""
BUDGET_BYTES = 2 << 30
"""Most memory one replay's per-update arrays (windows, Theta(t)) may take [bytes]."""
BUDGET_SIM_SAMPLES = 2e7
"""Most samples ``dsreplay simulate`` may log (11 h at 500 Hz)."""


def check_budget(hyper: Any, duration: float, n_params: int, n_axes: int) -> None:
    """Refuse, before any work, a replay whose size the settings make impossible: the number
    of updates (duration / dt) times K, and the memory of its windows and Theta(t)."""
    updates = duration / hyper.dt + 1
    evals = updates * hyper.samples
    nbytes = updates * (2 * hyper.samples * n_axes + n_params + 6) * 8
    if evals > BUDGET_EVALUATIONS or nbytes > BUDGET_BYTES:
        raise ConfigError(
            "adaptation.dt" if hyper.samples <= 100 else "adaptation.samples",
            f"{updates:.3g} updates (a {duration:.1f} s log at dt = {hyper.dt:g} s) x K = "
            f"{hyper.samples} samples = {evals:.3g} window samples and {nbytes / 2**30:.1f} GiB; "
            f"the limit is {BUDGET_EVALUATIONS:.0e} samples and {BUDGET_BYTES >> 30} GiB: "
            "raise adaptation.dt or lower adaptation.samples")


def check_simulation(duration: float, log_rate: float) -> None:
    """Refuse a simulation that would log more than BUDGET_SIM_SAMPLES samples."""
    if not (duration > 0 and duration < float("inf")):
        raise ConfigError("--duration", f"must be a finite number > 0, got {duration}")
    n = duration * log_rate
    if n > BUDGET_SIM_SAMPLES:
        raise ConfigError("--duration", f"{duration:g} s at {log_rate:g} Hz logs {n:.3g} "
                          f"samples, more than the {BUDGET_SIM_SAMPLES:.0e} one log may hold; "
                          "shorten --duration or lower --log-rate")


def resolve(layers: Iterable[Mapping[str, Any]], task_override: str | None = None,
            sets: Mapping[str, Any] | None = None) -> FitConfig:
    """Merge ``layers`` (lowest first), apply ``--task`` and ``--set``, validate."""
    raw: dict[str, Any] = {}
    for layer in layers:
        for key in layer:
            if key not in SECTIONS:
                raise ConfigError(key, f"unknown section; expected one of {', '.join(SECTIONS)}")
        raw = merge(raw, layer)
    if task_override is not None:
        raw["task"] = {"kind": task_override}
    if sets:
        for key in sets:
            if key not in SECTIONS:
                raise ConfigError(key, f"unknown section; expected one of {', '.join(SECTIONS)}")
        raw = merge(raw, sets)
    streams = _streams(_section(raw, "streams"))
    task_sec = _section(raw, "task")
    kind = str(task_sec.get("kind", "polishing"))
    task = build_task(task_sec, streams.axes)  # validates the task section now
    if streams.axes is None:
        streams = dataclasses.replace(streams, axes=task.axes)
    adapt_vals = {**TASK_ADAPTATION_DEFAULTS.get(kind, {}), **_section(raw, "adaptation")}
    hyper = Hyperparameters.from_dict(adapt_vals)
    vel_vals = {"filter_measured": True, **_section(raw, "velocity")}
    velocity = _dataclass_from(VelocityConfig, vel_vals, "velocity")
    analysis = _dataclass_from(AnalysisConfig, _section(raw, "analysis"), "analysis")
    return FitConfig(streams, kind, task_sec, hyper, velocity, analysis, raw)
