"""The fit configuration (TOML, --set, --task) and the results of fit_streams."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import POLISH_STAR

from dsreplay.errors import ConfigError
from dsreplay.fitting import fit_streams, parse_set, resolve
from dsreplay.outputs.results import load_results, write_results
from dsreplay.sim.kinematic import KinematicLog

ISSUE_CONFIG = """
[streams]                  # omitted keys: detected by message type
pose = "/lwr/ee_pose"
twist = "/lwr/ee_twist"    # optional; without it the velocity is estimated
wrench = "/lwr/ft_sensor"
axes = ["x", "y"]          # the position axes the DS lives on
[task]
kind = "polishing"         # polishing | pickplace | a registered user DS
[task.ds]                  # constants: omega, convergence_rate, radius, velocity_limit (polishing);
omega = 1.5                # kp, velocity_limit, switch_radius (pickplace)
[task.params]              # polishing: each adapted parameter
cx = { init = -0.5, min = -0.7, max = -0.3 }
[adaptation]               # epsilon, h, window (s), samples (K), dt (s), force_threshold (N),
epsilon = 0.1              # normalize (bool), cost ("per-sample" | "mean-error")
"""

PICKPLACE_CONFIG = """
[task]
kind = "pickplace"
[task.targets]             # pickplace: the three attractors
pick = { init = [-0.60, -0.20, 0.35], min = [-0.8, -0.4, 0.3], max = [-0.3, 0.4, 0.7] }
via = { init = [-0.55, 0.00, 0.65], adapt = false }
[streams]
axes = ["x", "y", "z"]
"""


def test_issue_config_is_accepted_exactly() -> None:
    cfg = resolve([tomllib.loads(ISSUE_CONFIG)])
    assert cfg.streams.pose == "/lwr/ee_pose" and cfg.streams.axes == ("x", "y")
    assert cfg.hyper.epsilon == 0.1
    task = cfg.build_task()
    assert task.kind == "polishing"
    assert task.parameters.init[0] == -0.5 and task.parameters.lower[0] == -0.7


def test_pickplace_targets_and_defaults() -> None:
    cfg = resolve([tomllib.loads(PICKPLACE_CONFIG)])
    task = cfg.build_task()
    assert cfg.hyper.samples == 1  # the paper's pick-and-place K = 1
    assert list(task.parameters.init[:3]) == [-0.60, -0.20, 0.35]
    assert not task.parameters.adapt[3:6].any() and task.parameters.adapt[:3].all()


def test_set_overrides_and_types() -> None:
    sets = parse_set(["adaptation.epsilon=0.2", 'streams.axes=["x","z"]',
                      "adaptation.normalize=false", "streams.pose=/my/pose"])
    cfg = resolve([tomllib.loads(ISSUE_CONFIG)], sets=sets)
    assert cfg.hyper.epsilon == 0.2 and cfg.hyper.normalize is False
    assert cfg.streams.axes == ("x", "z") and cfg.streams.pose == "/my/pose"
    cfg2 = resolve([tomllib.loads(ISSUE_CONFIG)], task_override="pickplace",
                   sets=parse_set(['streams.axes=["x","y","z"]']))
    assert cfg2.build_task().kind == "pickplace"


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[adaptation]\nepsilonn = 1", "adaptation.epsilonn"),
        ("[adaptation]\nepsilon = -1", "adaptation.epsilon"),
        ("[adaptation]\nsamples = 0", "adaptation.samples"),
        ("[task]\nkind = 'nope'", "task.kind"),
        ("[task.params]\ncx = { init = 5.0 }", "task.params.cx.init"),
        ("[task.params]\nzz = { init = 5.0 }", "task.params.zz"),
        ("[streams]\naxes = ['q']", "streams.axes"),
        ("[streams]\ncolour = 'red'", "streams.colour"),
        ("[velocity]\nmodel = 'zz'", "velocity.model"),
        ("[analysis]\nalpha = 2.0", "analysis.alpha"),
        ("[bogus]\na = 1", "bogus"),
    ],
)
def test_bad_config_names_the_key(text: str, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        resolve([tomllib.loads(text)])
    assert key in str(err.value)


def test_bad_set_syntax() -> None:
    with pytest.raises(ConfigError, match="--set"):
        parse_set(["epsilon"])
    with pytest.raises(ConfigError, match="--set"):
        parse_set(["epsilon=1"])


def test_fit_streams_results_and_files(polishing_log: KinematicLog, tmp_path: Path) -> None:
    sets = parse_set(["adaptation.epsilon=1.0"])
    cfg = resolve([], sets=sets)
    truth = polishing_log.truth
    fr = fit_streams(polishing_log.streams, cfg, truth=truth, load_info={"path": "sim"})
    res = fr.results
    for key in ("dsreplay_version", "input", "task", "param_names", "theta0", "theta_final",
                "hyperparameters", "segments", "ground_truth"):
        assert key in res
    assert res["param_names"] == ["cx", "cy", "a", "b", "phi"]
    seg = res["segments"][0]
    for key in ("t_start", "t_end", "theta_end", "theta_star", "theta_star_ci", "converged",
                "convergence_time", "pe"):
        assert key in seg
    for key in ("satisfied", "rank", "min_eigenvalue", "condition", "unexcited"):
        assert key in seg["pe"]
    ev = seg["error_vs_truth"]
    assert ev["theta_star"]["centre"] < 0.01 and ev["theta_star"]["axes"] < 0.01
    paths = write_results(fr, tmp_path / "out")
    back = load_results(tmp_path / "out")
    assert back["segments"][0]["converged"] == seg["converged"]
    assert np.allclose(back["segments"][0]["theta_star"], seg["theta_star"])
    assert np.allclose(back["ground_truth"]["segments"][0]["theta_star"], POLISH_STAR)
    import pandas as pd

    th = pd.read_parquet(paths["theta"])
    assert len(th) == fr.replay.t.size and "cx_normalized" in th
    assert len(pd.read_parquet(paths["streams"])) == polishing_log.streams.n
    # same input, same results apart from timing
    fr2 = fit_streams(polishing_log.streams, cfg, truth=truth, load_info={"path": "sim"})
    write_results(fr2, tmp_path / "out2")
    a, b = load_results(tmp_path / "out"), load_results(tmp_path / "out2")
    a.pop("timing_s"), b.pop("timing_s")
    assert json.dumps(a) == json.dumps(b)
    assert not list((tmp_path / "out").glob(".*.tmp"))


def test_task_mode_is_a_task_key() -> None:
    from dsreplay.fitting.demonstration import task_mode

    cfg = resolve([{"task": {"kind": "attractor", "mode": "demonstration"}}])
    assert task_mode(cfg) == "demonstration"
    assert task_mode(resolve([{}])) == "online"
    with pytest.raises(ConfigError, match=r"task\.mode"):
        task_mode(resolve([{"task": {"mode": "offline"}}]))
