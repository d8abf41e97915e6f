"""Values validated where they enter: damage that parses (1e300 m, a stray stamp, a cut
Theta(t), an impossible mode, malformed truth) is dropped, filled or refused, counted, and
never reaches the batch estimate as NaN. Resources are refused before work."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dsreplay.errors import ConfigError, DataError
from dsreplay.fitting.config import resolve
from dsreplay.fitting.pipeline import fit_streams
from dsreplay.sim.kinematic import KinematicLog
from dsreplay.streams.series import Streams
from dsreplay.streams.validate import Limits, validate_streams

ROOT = Path(__file__).resolve().parent.parent


def _damaged(s: Streams) -> tuple[Streams, dict[str, list[int]]]:
    """Known damage at known samples (the truth the counts are checked against)."""
    pos, wrench = s.position.copy(), s.wrench.copy()
    spikes = [100, 400, 401]
    pos[spikes[0], 0] = 1e300  # a flipped exponent bit
    pos[spikes[1], 1] += 0.8  # two neighbouring samples jump 0.8 m and back
    pos[spikes[2], 1] += 0.8
    big_force = [250, 700]
    wrench[big_force, 2] = 3e6
    t = s.t.copy()
    t[-2:] = t[-3] + np.array([5e4, 5e4 + 0.01])  # a stray stamp half a day later
    out = Streams(t=t, position=pos, wrench=wrench, velocity=s.velocity, axes=s.axes,
                  t0=s.t0, extras=dict(s.extras), info=dict(s.info))
    return out, {"magnitude": [spikes[0]], "jump": spikes[1:], "force": big_force,
                 "time": [s.n - 2, s.n - 1]}


def test_damage_is_dropped_filled_and_counted(polishing_log: KinematicLog) -> None:
    s, truth = _damaged(polishing_log.streams)
    clean, warnings = validate_streams(s)
    rej = clean.info["rejected"]
    pose = {k: len(truth[k]) for k in ("time", "magnitude", "jump")}
    assert rej["pose"] == {"samples": sum(pose.values()), **pose}
    assert rej["wrench"] == {"samples": len(truth["force"]), "force": len(truth["force"])}
    assert clean.n == s.n - 5 and clean.t[0] == 0.0
    assert np.isfinite(clean.position).all() and np.isfinite(clean.wrench[:, :3]).all()
    assert np.linalg.norm(clean.wrench[:, :3], axis=1).max() < 1e3
    assert len(warnings) == 1 and "streams.rejected" in warnings[0]
    again, w2 = validate_streams(clean)  # idempotent: nothing left to reject
    assert again.info["rejected"] == {} and w2 == [] and again.n == clean.n


def test_a_short_theta_is_held_a_half_theta_dropped(polishing_log: KinematicLog) -> None:
    s = polishing_log.streams
    theta = np.asarray(s.extras["theta"], dtype=np.float64).copy()
    short = theta.copy()
    short[-1] = np.nan  # one message shorter than the pose (a cut log)
    half = theta.copy()
    half[s.n // 2:] = np.nan
    out, _w = validate_streams(replace(s, extras={**s.extras, "theta": short}))
    np.testing.assert_array_equal(out.extras["theta"][-1], theta[-2])
    out, w = validate_streams(replace(s, extras={**s.extras, "theta": half}))
    assert "theta" not in out.extras and any("extra theta" in x for x in w)


def _cfg() -> object:
    return resolve([{"task": {"kind": "polishing"}, "adaptation": {"epsilon": 1.0}}])


def test_fit_after_damage_has_no_nan_and_guards_mode_and_truth(
        polishing_log: KinematicLog) -> None:
    s, _t = _damaged(polishing_log.streams)
    theta = np.asarray(s.extras["theta"], dtype=np.float64).copy()
    theta[-1] = np.nan
    mode = np.zeros(s.n)
    mode[10] = 7  # no such mode
    s = replace(s, extras={**s.extras, "theta": theta, "mode": mode})
    truth = {"segments": [{"t_start": "0", "t_end": None, "theta_star": [1, 2]}]}
    info: dict[str, object] = {"warnings": []}
    fr = fit_streams(s, _cfg(), load_info=info, truth=truth)  # type: ignore[arg-type]
    assert fr.results["streams"]["rejected"]["pose"]["samples"] == 5
    w = " ".join(info["warnings"])  # type: ignore[arg-type]
    assert "logged mode" in w and "ground truth" in w
    for seg in fr.results["segments"]:
        assert seg["theta_star"] is not None and np.isfinite(seg["theta_star"]).all()


def test_too_little_left_is_a_data_error(polishing_log: KinematicLog) -> None:
    s = polishing_log.streams
    with pytest.raises(DataError, match=r"streams\.limits"):
        validate_streams(s, {"position": 1e-3})


@pytest.mark.parametrize("bad", [{"position": float("nan")}, {"force": -1}, {"nope": 1},
                                 {"fill": 2.0}, {"jump": "far"}])
def test_limits_are_validated(bad: dict[str, object]) -> None:
    with pytest.raises(ConfigError, match=r"streams\.limits"):
        Limits.from_mapping(bad)
    with pytest.raises(ConfigError, match=r"streams\.limits"):
        resolve([{"streams": {"limits": bad}}])


@pytest.mark.parametrize("args", [
    ["fit", "{log}", "--set", "adaptation.samples=9223372036854775807"],
    ["fit", "{log}", "--set", "adaptation.dt=1e-6"],
    ["simulate", "--duration", "1e6", "--engine", "kinematic"],
])
def test_impossible_work_is_refused_before_it_starts(tmp_path: Path, args: list[str]) -> None:
    log = tmp_path / "k.mcap"
    r = subprocess.run([sys.executable, "-m", "dsreplay", "simulate", "--engine", "kinematic",
                        "--duration", "6", "--log-rate", "50", "--out", str(log), "-q"],
                       check=False, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    argv = [a.format(log=log) for a in args] + ["--out", str(tmp_path / "o"), "-q"]
    r = subprocess.run([sys.executable, "-m", "dsreplay", *argv], check=False,
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and ("limit" in lines[0] or "more than" in lines[0]), lines
    assert not (tmp_path / "o").exists()


def test_non_utf8_config_is_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_bytes(b'x = "\xff\xfe"\n')
    r = subprocess.run([sys.executable, "-m", "dsreplay", "fit", str(cfg), "--config",
                        str(cfg)], check=False, capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "UTF-8" in r.stderr


def test_results_json_has_streams_rejected(polishing_log: KinematicLog) -> None:
    fr = fit_streams(polishing_log.streams, _cfg())  # type: ignore[arg-type]
    assert json.loads(json.dumps(fr.results["streams"])) == {"rejected": {}}
