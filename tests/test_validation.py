"""Every declared constraint of every config section, tested from its table (issue 12, item 4).

For each section's table (dsreplay.validation), every key gets generated invalid values (NaN,
inf, out of range, wrong type, bool for a number, unknown option) that must raise a ConfigError
naming ``section.key`` through the section's real constructor, and generated valid boundary
values that must pass. The truth of what is valid is written here by hand for the checker's own
tests; the per-section tests follow the tables, and a test checks the tables cover the fields.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from collections.abc import Callable
from numbers import Integral, Real
from pathlib import Path
from typing import Any

import pytest

from dsreplay.adaptation.hyper import CONSTRAINTS as ADAPTATION
from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.analysis.analyze import CONSTRAINTS as ANALYSIS
from dsreplay.analysis.analyze import AnalysisConfig
from dsreplay.errors import ConfigError
from dsreplay.fitting.config import STREAMS_CONSTRAINTS, StreamsSection, resolve
from dsreplay.sim.kinematic import CONSTRAINTS as KINEMATIC
from dsreplay.sim.kinematic import KinematicConfig
from dsreplay.sim.physics.config import CONSTRAINTS as SIM
from dsreplay.sim.physics.config import SimConfig
from dsreplay.sim.physics.controller import CONSTRAINTS as GAINS
from dsreplay.sim.physics.controller import ControllerGains
from dsreplay.sim.physics.human import CONSTRAINTS as HUMAN
from dsreplay.sim.physics.human import HumanConfig
from dsreplay.sim.physics.sensor import CONSTRAINTS as SENSOR
from dsreplay.sim.physics.sensor import SensorConfig
from dsreplay.streams.validate import LIMITS_CONSTRAINTS as LIMITS
from dsreplay.streams.validate import Limits
from dsreplay.streams.wrench import WRENCH_CONSTRAINTS
from dsreplay.validation import (
    Boolean,
    Interval,
    NoneValue,
    Options,
    Table,
    check,
    invalid_values,
    valid_values,
)
from dsreplay.velocity.config import CONSTRAINTS as VELOCITY
from dsreplay.velocity.config import VelocityConfig

ROOT = Path(__file__).resolve().parent.parent


# --- the checker itself, against hand-written truths -------------------------------------

def test_interval_bounds_by_hand() -> None:
    c = Interval(Real, 0, 1, closed="right")
    assert [c.accepts(v) for v in (0, 1e-300, 0.5, 1, 1.0000001)] == [False, True, True, True,
                                                                       False]
    for bad in (math.nan, math.inf, -math.inf, True, False, "0.5", None, [0.5]):
        assert not c.accepts(bad)
    assert Interval(Real, 0, None, closed="neither").accepts(1e308)
    assert not Interval(Real).accepts(math.inf)  # unbounded is still finite
    k = Interval(Integral, 1, None)
    assert k.accepts(1) and not k.accepts(0) and not k.accepts(2.0) and not k.accepts(True)
    assert Interval(Integral, 0, 64).accepts(64) and not Interval(Integral, 0, 64).accepts(65)


def test_options_boolean_none_by_hand() -> None:
    o = Options({"a", "b"})
    assert o.accepts("a") and not o.accepts("c") and not o.accepts(["a"]) and not o.accepts(1)
    assert Boolean().accepts(False) and not Boolean().accepts(0)
    assert NoneValue().accepts(None) and not NoneValue().accepts(0)


def test_one_message_format() -> None:
    table: Table = {"x": [NoneValue(), Interval(Real, 0, None, closed="neither")]}
    with pytest.raises(ConfigError) as e:
        check("sec", table, {"x": -1})
    assert e.value.field == "sec.x"
    assert str(e.value) == "sec.x: must be omitted or a finite number > 0, got -1"
    check("sec", table, {})  # missing keys keep their defaults
    check("sec", table, {"x": None})


def test_generated_values_cover_every_kind_of_mistake() -> None:
    bad = invalid_values([Interval(Real, 0, 1, closed="neither")])
    assert any(isinstance(v, float) and math.isnan(v) for v in bad)
    assert math.inf in bad and -math.inf in bad and True in bad and 0 in bad and 1 in bad
    assert "1" in bad and None in bad
    assert 1.5 in invalid_values([Interval(Integral, 1, None)])
    assert "not-an-option" in invalid_values([Options({"x"})])
    assert None not in invalid_values([NoneValue(), Interval(Real)])
    assert valid_values([Interval(Real, 0, 1, closed="left")])[0] == 0


# --- every section, from its table ---------------------------------------------------------

def _hyper(key: str, value: Any) -> Any:
    base: dict[str, Any] = {"samples": 1} if key == "window" else {}
    return Hyperparameters(**{**base, key: value})


def _streams(key: str, value: Any) -> Any:
    return resolve([{"streams": {key: value}}])


def _sim_invalid(key: str, value: Any) -> Any:
    return SimConfig.from_dict({key: value}).resolved()


def _sim_valid(key: str, value: Any) -> Any:
    # log_rate must also divide rate (a cross-key rule outside the table)
    return SimConfig.from_dict({key: value})


#: section, its table, the class whose fields it covers (None: no coverage rule), how a
#: value of a key is built (invalid), how a valid value is built.
Build = Callable[[str, Any], Any]
SECTIONS: list[tuple[str, Table, type | None, Build, Build]] = [
    ("adaptation", ADAPTATION, Hyperparameters, _hyper, _hyper),
    ("analysis", ANALYSIS, AnalysisConfig,
     lambda k, v: AnalysisConfig(**{k: v}), lambda k, v: AnalysisConfig(**{k: v})),
    ("velocity", VELOCITY, VelocityConfig,
     lambda k, v: VelocityConfig(**{k: v}), lambda k, v: VelocityConfig(**{k: v})),
    ("streams.limits", LIMITS, Limits,
     lambda k, v: Limits.from_mapping({k: v}), lambda k, v: Limits.from_mapping({k: v})),
    ("sim", SIM, None, _sim_invalid, _sim_valid),
    ("sim.human", HUMAN, None, lambda k, v: _sim_invalid("human", {k: v}),
     lambda k, v: _sim_invalid("human", {k: v})),
    ("sim.sensor", SENSOR, SensorConfig, lambda k, v: _sim_invalid("sensor", {k: v}),
     lambda k, v: _sim_invalid("sensor", {k: v})),
    ("sim.gains", GAINS, ControllerGains, lambda k, v: _sim_invalid("gains", {k: v}),
     lambda k, v: _sim_invalid("gains", {k: v})),
    ("sim", KINEMATIC, None, lambda k, v: KinematicConfig(**{k: v}),
     lambda k, v: KinematicConfig(**{k: v})),
    ("streams", STREAMS_CONSTRAINTS, None, _streams, _streams),
    ("streams", WRENCH_CONSTRAINTS, None, _streams, _streams),
]

CASES_BAD = [(s, k, v, build) for s, table, _c, build, _ok in SECTIONS
             for k, cons in table.items() for v in invalid_values(cons)]
CASES_OK = [(s, k, v, ok) for s, table, _c, _b, ok in SECTIONS
            for k, cons in table.items() for v in valid_values(cons)]


@pytest.mark.parametrize(("section", "key", "value", "build"), CASES_BAD,
                         ids=[f"{s}.{k}={v!r}" for s, k, v, _b in CASES_BAD])
def test_every_invalid_value_is_refused_naming_its_key(section: str, key: str, value: Any,
                                                       build: Build) -> None:
    with pytest.raises(ConfigError) as e:
        build(key, value)
    assert e.value.field == f"{section}.{key}"
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(("section", "key", "value", "build"), CASES_OK,
                         ids=[f"{s}.{k}={v!r}" for s, k, v, _b in CASES_OK])
def test_every_valid_boundary_value_passes(section: str, key: str, value: Any,
                                           build: Build) -> None:
    build(key, value)


def test_tables_cover_every_field() -> None:
    for section, table, cls, _b, _ok in SECTIONS:
        if cls is not None:
            assert set(table) == {f.name for f in dataclasses.fields(cls)}, section
    numbers = {f.name for f in dataclasses.fields(SimConfig)
               if f.type in ("float", "int", "bool")}
    assert numbers <= set(SIM)
    kin = {f.name for f in dataclasses.fields(KinematicConfig)}
    assert set(KINEMATIC) == kin - {"interactions", "hyper", "params", "x0"}
    assert set(HUMAN) == {f.name for f in dataclasses.fields(HumanConfig)} - {"interactions"}
    streams = {f.name for f in dataclasses.fields(StreamsSection)}
    assert streams == set(STREAMS_CONSTRAINTS) | set(WRENCH_CONSTRAINTS) | {"axes", "limits"}


def test_nan_is_never_a_tolerance() -> None:
    """The issue's cases: NaN tolerances used to pass and give silently wrong verdicts."""
    for key in ("settle_tolerance", "pe_delta", "min_duration"):
        with pytest.raises(ConfigError, match=rf"analysis\.{key}"):
            AnalysisConfig(**{key: math.nan})


def test_cross_key_rules_stay() -> None:
    with pytest.raises(ConfigError, match=r"adaptation\.window"):
        Hyperparameters(window=0.0, samples=10)
    with pytest.raises(ConfigError, match=r"sim\.log_rate"):
        SimConfig.from_dict({"log_rate": 300.0}).resolved()
    assert Hyperparameters(window=0.0, samples=1).spacing == 0.0


# --- through the command line: one per section, exit 2, one line --------------------------

def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "dsreplay", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, check=False)


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("val") / "s.mcap"
    r = _run("simulate", "--engine", "kinematic", "--duration", "4", "--log-rate", "50",
             "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.parametrize(("setting", "field"), [
    ("adaptation.epsilon=nan", "adaptation.epsilon"),
    ("analysis.settle_tolerance=nan", "analysis.settle_tolerance"),
    ("velocity.regular_tol=0.5", "velocity.regular_tol"),
    ("streams.limits.force=-inf", "streams.limits.force"),
])
def test_cli_set_refuses_an_invalid_value(small_log: Path, tmp_path: Path, setting: str,
                                          field: str) -> None:
    r = _run("fit", str(small_log), "--out", str(tmp_path / "o"), "--no-report",
             "--set", setting)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in r.stderr, r.stderr


def test_cli_simulate_refuses_an_invalid_sim_value(tmp_path: Path) -> None:
    r = _run("simulate", "--engine", "kinematic", "--duration", "2", "--seed", "-1",
             "--out", str(tmp_path / "x.mcap"))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "sim.seed" in lines[0], r.stderr


@pytest.mark.parametrize(("build", "field", "bad", "good"), [
    (lambda v: Hyperparameters(samples=v), "adaptation.samples", 0, 1),
    (lambda v: Hyperparameters(force_threshold=v), "adaptation.force_threshold", -1e-9, 0.0),
    (lambda v: AnalysisConfig(alpha=v), "analysis.alpha", 0.0, 1.0),
    (lambda v: AnalysisConfig(workers=v), "analysis.workers", 65, 64),
    (lambda v: VelocityConfig(regular_tol=v), "velocity.regular_tol", 0.10001, 0.1),
    (lambda v: Limits.from_mapping({"fill": v}), "streams.limits.fill", 1.01, 1.0),
    (lambda v: SimConfig.from_dict({"rate": v}).resolved(), "sim.rate", 199.0, 1000.0),
])
def test_ranges_by_hand(build: Callable[[Any], Any], field: str, bad: Any, good: Any) -> None:
    """The documented ranges, written out here independently of the tables."""
    build(good)
    with pytest.raises(ConfigError) as e:
        build(bad)
    assert e.value.field == field


@pytest.mark.parametrize(("build", "field"), [
    (lambda: Hyperparameters.from_dict({"epsilonn": 1.0}), "adaptation.epsilonn"),
    (lambda: VelocityConfig.from_mapping({"modell": "cv"}), "velocity.modell"),
    (lambda: Limits.from_mapping({"forse": 1.0}), "streams.limits.forse"),
    (lambda: SimConfig.from_dict({"durration": 1.0}), "sim.durration"),
    (lambda: resolve([{"analysis": {"settle": 1.0}}]), "analysis.settle"),
])
def test_unknown_keys_one_message(build: Callable[[], Any], field: str) -> None:
    with pytest.raises(ConfigError) as e:
        build()
    assert e.value.field == field
    assert str(e.value).startswith(f"{field}: unknown key; expected one of ")
