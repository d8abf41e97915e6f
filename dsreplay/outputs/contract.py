"""The results contract: what results.json holds, as frozen dataclasses (issue 11 item 1).

The dataclasses describe results.json as ``fit`` writes it (they do not rename its keys).
:func:`from_json` reads a results dictionary into them, :func:`to_json` gives it back (the two
round-trip); :func:`json_schema` is generated from the fields and their type hints and is
published with the package as ``dsreplay/outputs/results.schema.json`` (``dsreplay schema``).

Every record keeps keys it does not type in ``extra`` (the schema allows them: a newer writer
may add a key without breaking an older reader); keys whose field is marked optional are left
out of the JSON when they were absent from what was read (``absent``). Numbers that can be
NaN are ``float | None`` (results.json writes NaN as null).
"""

# ruff: noqa: RUF009  (opt()/doc() return dataclasses.field)
from __future__ import annotations

import dataclasses
import functools
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

from dsreplay.errors import DataError
from dsreplay.outputs.version import SCHEMA_VERSION  # bumped when a key changes meaning

SCHEMA_FILE = Path(__file__).with_name("results.schema.json")

Num = float | None
T = TypeVar("T", bound="Record")


def opt(description: str = "", default: Any = None) -> Any:
    """A key that results.json may leave out (``None`` when it does)."""
    return field(default=default, metadata={"optional": True, "description": description})


def doc(description: str) -> Any:
    """A required key with a description (units in brackets) for the schema."""
    return field(metadata={"description": description})


@dataclass(frozen=True, kw_only=True)
class Record:
    """Base of every record: keys not typed here, kept as they were."""

    extra: dict[str, Any] = field(default_factory=dict, metadata={"extra": True})
    absent: frozenset[str] = field(default=frozenset(), metadata={"extra": True},
                                   compare=False, repr=False)


@dataclass(frozen=True, kw_only=True)
class StreamSummary(Record):
    stream: str
    topic: str
    msgtype: str | None = opt()
    count: int | None = opt("messages on the topic")
    samples: int | None = opt("samples kept (K of the whole log)")
    rate: Num = opt("median rate [Hz]")
    dropped: int | None = opt()
    lost: int | None = opt()
    time_source: str | None = opt("header | log")
    frame_id: str | None = opt()


@dataclass(frozen=True, kw_only=True)
class InputSummary(Record):
    path: str | None = opt("the log, as given to fit")
    format: str | None = opt()
    sha256: str | None = opt()
    streams: dict[str, StreamSummary] | None = opt("the streams read, by role")
    warnings: list[str] | None = opt()
    log_duration: Num = opt("[s]")
    duration: Num = opt("the span used [s]")
    samples: int | None = opt()
    notes: list[str] | None = opt()
    logs: list[dict[str, Any]] | None = opt("demonstration mode: each log's own input summary")


@dataclass(frozen=True, kw_only=True)
class ParamSpec(Record):
    init: float = doc("theta0 of the parameter")
    min: float = doc("lower bound")
    max: float = doc("upper bound")
    adapt: bool


@dataclass(frozen=True, kw_only=True)
class TaskSummary(Record):
    kind: str
    axes: list[str]
    modes: list[str]
    cycle: list[str] | None = opt()
    switching: str | None = opt("none | attractor | ...")
    switch_radius: Num = opt("[m]")
    constants: dict[str, dict[str, Any]] | None = opt("each mode's DS constants")
    params: dict[str, ParamSpec] | None = opt("the parameter vector theta, in order")


@dataclass(frozen=True, kw_only=True)
class Hyperparameters(Record):
    epsilon: float = doc("step size epsilon of Eq. 7")
    h: float = doc("finite-difference step h of Eq. 6")
    window: float = doc("the window Delta t_s of Eq. 5 [s]")
    samples: int = doc("samples K per window")
    dt: float = doc("update period [s]")
    force_threshold: float = doc("the gate on ||F_ext|| [N]")
    normalize: bool
    cost: str | None = opt()
    step: str | None = opt()


@dataclass(frozen=True, kw_only=True)
class ReplaySummary(Record):
    updates: int
    adapting_updates: int
    engine: str | None = opt()
    robot_theta: str | None = opt("where Theta_r came from: logged | replay | fixed")


@dataclass(frozen=True, kw_only=True)
class StreamsReport(Record):
    rejected: dict[str, Any] | None = opt("samples rejected by validation, by stream")


@dataclass(frozen=True, kw_only=True)
class ParameterConvergence(Record):
    name: str
    distance: Num = opt()
    distance_start: Num = opt()
    tolerance: Num = opt()
    observed_rate: Num = opt("[1/s]")
    convergence_time: Num = opt("[s]")
    time_needed_fitted: Num = opt("[s]")
    time_needed_eq12: Num = opt("[s]")
    status: str | None = opt()
    reason: str | None = opt()


@dataclass(frozen=True, kw_only=True)
class Convergence(Record):
    status: str = doc("converged | not converged | ...")
    reason: str | None = opt()
    cost_start: Num = opt("J at the segment's start [m^2/s^2]")
    cost_end: Num = opt("J at the segment's end [m^2/s^2]")
    noise_floor: Num = opt("[m^2/s^2]")
    tolerance: Num = opt()
    parameters: list[ParameterConvergence] | None = opt()


@dataclass(frozen=True, kw_only=True)
class Direction(Record):
    eigenvalue: Num
    direction: dict[str, float] | None = opt("the eigenvector, by parameter")
    label: str | None = opt()


@dataclass(frozen=True, kw_only=True)
class Rate(Record):
    label: str | None = opt()
    eigenvalue: Num = opt()
    predicted_rate: Num = opt("[1/s]")
    observed_rate: Num = opt("[1/s]")
    ratio: Num = opt()
    observed_note: str | None = opt("why observed_rate or ratio is null (null when both are "
                                    "given)")


@dataclass(frozen=True, kw_only=True)
class Excitation(Record):
    """Persistent excitation (Eq. 10) over one window or on average."""

    satisfied: bool | None
    rank: int | None = opt()
    size: int | None = opt()
    min_eigenvalue: Num = opt("lambda_min")
    condition: Num = opt()
    delta: Num = opt()
    unexcited: list[Direction] | None = opt()
    eigenvalues: list[Num] | None = opt()
    predicted_rates: list[Num] | None = opt("[1/s]")
    params: list[str] | None = opt()


@dataclass(frozen=True, kw_only=True)
class PE(Excitation):
    observed_rate: Num = opt("[1/s]")
    window: Num = opt("[s]")
    worst_window: list[float] | None = opt("[t_start, t_end] of the worst window [s]")
    average: Excitation | None = opt()
    rates: list[Rate] | None = opt()


@dataclass(frozen=True, kw_only=True)
class Residuals(Record):
    lag1_autocorrelation: Num = opt()
    ljung_box_q: Num = opt()
    ljung_box_lags: int | None = opt()
    ljung_box_p: Num = opt()
    effective_samples: Num = opt()
    acceleration_correlation: Num = opt()
    bandwidth: int | None = opt()


@dataclass(frozen=True, kw_only=True)
class Estimate(Record):
    """The batch estimate of Theta* over a segment (Eq. 8 human)."""

    alpha: Num = opt()
    alpha_ci: Num = opt("95 % half-width")
    alpha_fitted: bool | None = opt()
    rms_residual: Num = opt("[m/s]")
    n_samples: int | None = opt()
    success: bool | None = opt()
    message: str | None = opt()
    model: str | None = opt("eq8 | eq8-lag | force")
    tau: Num = opt("[s]")
    tau_ci: Num = opt("[s]")
    friction: Num = opt()
    friction_ci: Num = opt()
    drift: list[Num] | None = opt()
    tau_anisotropy: list[Num] | None = opt()
    lag_wald: Num = opt()
    hausman: Num = opt()
    ci_method: str | None = opt()
    theta_star_ci_iid: list[Num] | None = opt()
    k_h: Num = opt("[N/m]")
    k_h_ci: Num = opt("[N/m]")
    force_offset: list[Num] | None = opt("[N]")
    force_rms_velocity: Num = opt("[m/s]")
    force_hausman: Num = opt()
    residuals: Residuals | None = opt()
    at_bound: list[str] | None = opt("parameters whose Theta* is at a bound")
    fitted: list[bool] | None = opt("per parameter: whether Theta* was fitted (else held)")


@dataclass(frozen=True, kw_only=True)
class ErrorVsTruth(Record):
    truth_segment: list[float] = doc("[t_start, t_end] of the truth's segment [s]")
    compared: list[str]
    theta_end: dict[str, Num] | None
    theta_star: dict[str, Num] | None


@dataclass(frozen=True, kw_only=True)
class Demonstration(Record):
    """Demonstration mode: one demonstration (a log, or a part of one between gaps)."""

    index: int
    log: str
    t_start: float = doc("[s]")
    t_end: float = doc("[s]")
    samples: int | None = opt()
    start_point: list[float] | None = opt("[m]")
    end_point: list[float] | None = opt("[m]")
    theta_star: list[Num] | None = opt()
    theta_star_ci: list[Num] | None = opt("95 % half-widths")


@dataclass(frozen=True, kw_only=True)
class SegmentVerdict(Record):
    """One interaction segment: its verdicts and its Theta*."""

    t_start: float = doc("[s] from the log's first sample")
    t_end: float = doc("[s] from the log's first sample")
    theta_end: list[Num] = doc("Theta at the segment's end")
    adapted: list[str]
    converged: bool
    convergence_time: Num = doc("[s]")
    convergence: Convergence
    pe: PE
    theta_star: list[Num] | None
    theta_star_ci: list[Num] | None = doc("95 % half-widths; null where not fitted")
    estimate: Estimate | None = opt()
    error_vs_truth: ErrorVsTruth | None = opt()
    demonstration: Demonstration | None = opt("demonstration mode: where the segment came from")


@dataclass(frozen=True, kw_only=True)
class Provenance(Record):
    command: list[str]
    versions: dict[str, str]


@dataclass(frozen=True, kw_only=True)
class Results(Record):
    """results.json of one ``dsreplay fit``."""

    schema_version: str = field(default=SCHEMA_VERSION, metadata={
        "description": "the version of this schema"})
    dsreplay_version: str
    input: InputSummary
    task: TaskSummary
    param_names: list[str]
    theta0: list[float]
    theta_final: list[Num]
    hyperparameters: Hyperparameters
    replay: ReplaySummary | None = opt()
    velocity: dict[str, Any] | None = opt("how the velocity was estimated")
    streams: StreamsReport | None = opt()
    segments: list[SegmentVerdict]
    config: dict[str, Any] = doc("the resolved configuration (as a TOML file would hold it)")
    provenance: Provenance
    ground_truth: dict[str, Any] | None = opt("the simulator's truth, if the log has one")
    timing_s: dict[str, float] | None = opt("wall time by stage [s]")
    warnings: list[str] | None = opt()
    mode: str | None = opt("online (default) | demonstration")
    joint: dict[str, Any] | None = opt("demonstration mode: the joint fit over all logs")
    demonstrations: list[Demonstration] | None = opt("demonstration mode: Theta* per demonstration")


# -- conversion --------------------------------------------------------------------------

def _is_record(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, Record)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def _convert(tp: Any, value: Any, where: str) -> Any:
    if tp is Any:
        return value
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, where)
            except DataError as err:
                errors.append(str(err))
        raise DataError(errors[0] if errors else f"{where}: unexpected null")
    if origin is list:
        if not isinstance(value, list):
            raise DataError(f"{where}: expected a list, not {type(value).__name__}")
        (item,) = get_args(tp)
        return [_convert(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise DataError(f"{where}: expected an object, not {type(value).__name__}")
        _, item = get_args(tp)
        return {k: _convert(item, v, f"{where}.{k}") for k, v in value.items()}
    if _is_record(tp):
        if not isinstance(value, dict):
            raise DataError(f"{where}: expected an object, not {type(value).__name__}")
        return _record(tp, value, where)
    ok = {float: (int, float), int: (int,), bool: (bool,), str: (str,)}.get(tp)
    if ok is None:
        raise TypeError(f"no conversion for {tp!r}")
    if not isinstance(value, ok) or (tp is not bool and isinstance(value, bool)):
        raise DataError(f"{where}: expected {tp.__name__}, not {type(value).__name__}")
    return value


def _record(cls: type[T], data: dict[str, Any], where: str) -> T:
    hints = _hints(typing.cast(type, cls))
    kwargs: dict[str, Any] = {}
    known = set()
    for f in dataclasses.fields(cls):
        if f.metadata.get("extra"):
            continue
        known.add(f.name)
        if f.name in data:
            kwargs[f.name] = _convert(hints[f.name], data[f.name], f"{where}.{f.name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise DataError(f"{where}: no {f.name!r}")
    kwargs["absent"] = frozenset(f.name for f in dataclasses.fields(cls)
                                 if f.metadata.get("optional") and f.name not in data)
    kwargs["extra"] = {k: v for k, v in data.items() if k not in known}
    return cls(**kwargs)


def _dump(value: Any) -> Any:
    if isinstance(value, Record):
        out: dict[str, Any] = {}
        for f in dataclasses.fields(value):
            if f.metadata.get("extra"):
                continue
            v = getattr(value, f.name)
            if v is None and f.name in value.absent:
                continue
            out[f.name] = _dump(v)
        out.update(value.extra)
        return out
    if isinstance(value, list):
        return [_dump(v) for v in value]
    if isinstance(value, dict):
        return {k: _dump(v) for k, v in value.items()}
    return value


def from_json(data: dict[str, Any] | str) -> Results:
    """A results dictionary (or its JSON text) as :class:`Results`; a key of the wrong
    type or a missing required key is a :class:`~dsreplay.errors.DataError`."""
    if isinstance(data, str):
        try:
            data = json.loads(data)
        except ValueError as err:
            raise DataError(f"results.json is not JSON: {err}") from None
    if not isinstance(data, dict):
        raise DataError("results.json: expected an object")
    return _record(Results, data, "results")


def to_json(results: Results) -> dict[str, Any]:
    """The results dictionary of ``results`` (what results.json holds)."""
    out = _dump(results)
    assert isinstance(out, dict)
    return out


def load_results(path: str | Path) -> Results:
    """results.json of a result folder (or the file itself) as :class:`Results`."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise DataError(f"{p}: {err.strerror or err}") from None
    return from_json(text)


# -- the schema --------------------------------------------------------------------------

_PRIMITIVE = {float: "number", int: "integer", bool: "boolean", str: "string",
              type(None): "null"}


def _schema_of(tp: Any, defs: dict[str, Any]) -> dict[str, Any]:
    if tp is Any:
        return {}
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if all(a in _PRIMITIVE for a in args):
            return {"type": [_PRIMITIVE[a] for a in args]}
        return {"anyOf": [_schema_of(a, defs) for a in args]}
    if origin is list:
        return {"type": "array", "items": _schema_of(get_args(tp)[0], defs)}
    if origin is dict:
        return {"type": "object", "additionalProperties": _schema_of(get_args(tp)[1], defs)}
    if _is_record(tp):
        name = tp.__name__
        if name not in defs:
            defs[name] = {}  # placeholder against recursion
            defs[name] = _record_schema(tp, defs)
        return {"$ref": f"#/$defs/{name}"}
    if tp in _PRIMITIVE:
        return {"type": _PRIMITIVE[tp]}
    raise TypeError(f"no schema for {tp!r}")


def _record_schema(cls: type, defs: dict[str, Any]) -> dict[str, Any]:
    hints = _hints(cls)
    props: dict[str, Any] = {}
    required = []
    for f in dataclasses.fields(cls):
        if f.metadata.get("extra"):
            continue
        s = _schema_of(hints[f.name], defs)
        if f.metadata.get("description"):
            s = {**s, "description": f.metadata["description"]}
        props[f.name] = s
        if not f.metadata.get("optional"):
            required.append(f.name)
    out: dict[str, Any] = {"type": "object"}
    if cls.__doc__ and not cls.__doc__.startswith(cls.__name__ + "("):
        out["description"] = " ".join(cls.__doc__.split())
    out.update({"properties": props, "required": required, "additionalProperties": True})
    return out


def json_schema() -> dict[str, Any]:
    """The JSON Schema (2020-12) of results.json, generated from :class:`Results`."""
    defs: dict[str, Any] = {}
    root = _record_schema(Results, defs)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"https://dsreplay/results.schema.json?v={SCHEMA_VERSION}",
            "title": "dsreplay results.json", **root, "$defs": defs}


def schema_text() -> str:
    return json.dumps(json_schema(), indent=2) + "\n"


def published_schema() -> dict[str, Any]:
    """The schema file shipped with the package."""
    return typing.cast(dict[str, Any], json.loads(SCHEMA_FILE.read_text(encoding="utf-8")))


if __name__ == "__main__":  # regenerate the published file: python -m dsreplay.outputs.contract
    SCHEMA_FILE.write_text(schema_text(), encoding="utf-8")
