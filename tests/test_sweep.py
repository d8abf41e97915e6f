"""Sweeps: grid/random configurations, local process pool == in-process == Dask LocalCluster,
failed runs recorded, Parquet/CSV/compare.html outputs (rendered in headless Chromium), and the
comparison report over several results.json."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from test_html import browser_context

from dsreplay.adaptation import Hyperparameters
from dsreplay.analysis import AnalysisConfig
from dsreplay.ds import make_task
from dsreplay.fitting.config import resolve
from dsreplay.fitting.pipeline import fit_streams
from dsreplay.outputs.compare_report import write_comparison_report
from dsreplay.outputs.sweep import configurations, pareto_front, run_sweep, write_sweep_outputs
from dsreplay.sim.kinematic import KinematicLog

GRID: dict[str, list[Any]] = {"adaptation.epsilon": [0.3, 1.0, 3.0],
                              "adaptation.window": [2.5, 5.0]}
METRIC_COLS = ["convergence_time", "converged_fraction", "final_error", "final_error_max",
               "fluctuation", "pe_margin"]


@pytest.fixture(scope="module")
def local_sweep(polishing_log: KinematicLog) -> pd.DataFrame:
    task = make_task("polishing")
    calls: list[tuple[int, int]] = []
    grid = {**GRID, "adaptation.samples": [10]}
    df = run_sweep(task, polishing_log.streams, Hyperparameters(), grid, random=2,
                   ranges={"adaptation.epsilon": (0.5, 2.0), "adaptation.samples": (5, 12)},
                   analysis_config=AnalysisConfig(), workers=2, progress=lambda d, n:
                   calls.append((d, n)), ground_truth=polishing_log.truth)
    df.attrs["progress_calls"] = calls
    return df


def test_configurations_grid_and_random() -> None:
    cfgs = configurations(GRID, random=3, ranges={"adaptation.samples": (2, 9)}, seed=1)
    assert cfgs[:6] == [{"adaptation.epsilon": e, "adaptation.window": w}
                        for e in (0.3, 1.0, 3.0) for w in (2.5, 5.0)]
    assert len(cfgs) == 9 and all(isinstance(c["adaptation.samples"], int) for c in cfgs[6:])
    assert configurations(GRID, random=3, ranges={"adaptation.samples": (2, 9)}, seed=1) == cfgs
    with pytest.raises(ValueError, match="cannot sweep"):
        configurations({"adaptation.nonsense": [1]})


def test_pareto_front() -> None:
    s = np.array([1.0, 2.0, 3.0, 2.5, np.nan])
    f = np.array([3.0, 1.0, 0.5, 2.0, 0.1])
    assert pareto_front(s, f).tolist() == [True, True, True, False, False]


def test_local_sweep_metrics(local_sweep: pd.DataFrame) -> None:
    df = local_sweep
    assert len(df) == 8 and (df["status"] == "ok").all()
    assert df.attrs["reference"] == "ground_truth"
    assert list(df["config_id"]) == list(range(8))
    calls = df.attrs["progress_calls"]
    assert calls[-1] == (8, 8) and [d for d, _ in calls] == sorted(d for d, _ in calls)
    for c in METRIC_COLS:
        assert c in df
    fast = df[df["adaptation.epsilon"] >= 1.0]
    assert (fast["converged_fraction"] == 1.0).all()
    assert (fast["final_error"] < 0.03).all()  # Theta ends near the truth (centre/axes, m)
    # the PE verdict's margin (Eq. 13's worst window): positive, and > 1 exactly when the
    # verdict holds (the segment average excites all 5 here, a 5 s window need not)
    assert (df["pe_margin"] > 0.0).all()
    assert df["pareto"].any() and not df.loc[df["convergence_time"].isna(), "pareto"].any()
    # faster adaptation converges sooner (the paper's trade-off, Sec. IV)
    w5 = df[(df["adaptation.window"] == 5.0) & df["config_id"].lt(6)].set_index(
        "adaptation.epsilon")
    assert w5.loc[3.0, "convergence_time"] < w5.loc[1.0, "convergence_time"]
    slow = df[df["adaptation.epsilon"] == 0.3]
    assert (slow["final_error"] > fast["final_error"].max()).all()


def test_local_pool_matches_in_process(polishing_log: KinematicLog,
                                       local_sweep: pd.DataFrame) -> None:
    task = make_task("polishing")
    grid = {**GRID, "adaptation.samples": [10]}
    df1 = run_sweep(task, polishing_log.streams, Hyperparameters(), grid, random=2,
                    ranges={"adaptation.epsilon": (0.5, 2.0), "adaptation.samples": (5, 12)},
                    workers=1, ground_truth=polishing_log.truth)
    pd.testing.assert_frame_equal(df1[METRIC_COLS], local_sweep[METRIC_COLS])
    assert df1["theta_final"].tolist() == local_sweep["theta_final"].tolist()


def test_failed_run_is_recorded(polishing_log: KinematicLog) -> None:
    task = make_task("polishing")
    df = run_sweep(task, polishing_log.streams, Hyperparameters(),
                   {"adaptation.epsilon": [1.0], "adaptation.samples": [10, 0]}, workers=1,
                   ground_truth=polishing_log.truth)
    assert df["status"].tolist() == ["ok", "failed"]
    assert "ConfigError" in df.loc[1, "error"] and "samples" in df.loc[1, "error"]
    assert np.isnan(df.loc[1, "final_error"]) and not bool(df.loc[1, "pareto"])


def test_dask_cluster_matches_local(polishing_log: KinematicLog,
                                    local_sweep: pd.DataFrame) -> None:
    distributed = pytest.importorskip("dask.distributed")
    task = make_task("polishing")
    grid = {**GRID, "adaptation.samples": [10]}
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        calls: list[tuple[int, int]] = []
        df = run_sweep(task, polishing_log.streams, Hyperparameters(), grid, random=2,
                       ranges={"adaptation.epsilon": (0.5, 2.0),
                               "adaptation.samples": (5, 12)},
                       executor="dask", scheduler=cluster.scheduler_address,
                       progress=lambda d, n: calls.append((d, n)),
                       ground_truth=polishing_log.truth)
    assert calls[-1] == (8, 8)
    pd.testing.assert_frame_equal(df[METRIC_COLS], local_sweep[METRIC_COLS])
    assert df["theta_final"].tolist() == local_sweep["theta_final"].tolist()
    assert df["pareto"].tolist() == local_sweep["pareto"].tolist()


def _profiler(dask_worker: Any) -> list[bool]:
    return [pc.is_running() for name, pc in dask_worker.periodic_callbacks.items()
            if name in ("profile", "profile-cycle")]


def test_dask_sweep_tunes_the_workers_while_it_runs(polishing_log: KinematicLog) -> None:
    """A sweep on a cluster has the fleet's worker plugin for its runs (each worker's
    profiler paused, as for a fleet), and leaves the cluster as it found it; ``tune=False``
    leaves the workers alone."""
    distributed = pytest.importorskip("dask.distributed")
    task = make_task("polishing")
    grid = {"adaptation.epsilon": [1.0, 3.0], "adaptation.samples": [10]}
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as watcher:
        assert all(v == [True, True] for v in watcher.run(_profiler).values())
        for tune, running in ((True, False), (False, True)):
            seen: list[list[bool]] = []

            def progress(_d: int, _n: int, seen: list[list[bool]] = seen) -> None:
                if not seen:  # the first chunk back: the sweep still holds the workers
                    seen.extend(watcher.run(_profiler).values())

            df = run_sweep(task, polishing_log.streams, Hyperparameters(), grid,
                           executor="dask", scheduler=cluster.scheduler_address,
                           progress=progress, ground_truth=polishing_log.truth, tune=tune)
            assert (df["status"] == "ok").all()
            assert len(seen) == 2 and all(v == [running, running] for v in seen), (tune, seen)
            assert all(v == [True, True] for v in watcher.run(_profiler).values())


browser = pytest.fixture(scope="module")(browser_context)  # shared with test_html


def _render(browser: Any, path: Path, shot: str) -> tuple[Any, list[str]]:
    from test_html import SHOTS

    page = browser.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(f"{m.type}: {m.text}")
            if m.type in ("error", "warning") else None)
    page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
    page.goto(path.as_uri())
    page.wait_for_function("window.DSREPLAY_READY === true", timeout=30000)
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / shot), full_page=True)
    return page, errors


def test_sweep_outputs(local_sweep: pd.DataFrame, tmp_path: Path, browser: Any) -> None:
    paths = write_sweep_outputs(local_sweep, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["compare.html", "sweep.csv",
                                                          "sweep.parquet"]
    back = pd.read_parquet(paths["parquet"])
    csv = pd.read_csv(paths["csv"])
    assert len(back) == len(csv) == len(local_sweep)
    np.testing.assert_allclose(back["final_error"], local_sweep["final_error"])
    np.testing.assert_allclose(csv["convergence_time"], local_sweep["convergence_time"],
                               rtol=1e-12)
    text = paths["html"].read_text(encoding="utf-8")
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)
    page, errors = _render(browser, paths["html"], "sweep_compare.png")
    assert page.evaluate("window.DSREPLAY_PLOTS") == 1
    n_pts = page.evaluate("document.querySelectorAll('#f_pareto .marker').length")
    assert n_pts == int(local_sweep["convergence_time"].notna().sum())
    assert page.evaluate("document.querySelectorAll('table.heat').length") == 4
    cells = page.evaluate("document.querySelectorAll('table.heat td').length")
    assert cells == 4 * 3 * 2  # 3 epsilons x 2 windows per heatmap
    assert errors == []
    page.close()


def test_comparison_report(polishing_log: KinematicLog, tmp_path: Path, browser: Any) -> None:
    results = []
    for eps in (0.5, 1.0):
        cfg = resolve([{"task": {"kind": "polishing"}, "adaptation": {"epsilon": eps}}])
        fr = fit_streams(polishing_log.streams, cfg,
                         load_info={"path": f"run_{eps}.mcap", "sha256": "ef" * 32},
                         truth=polishing_log.truth)
        results.append(fr.results)
    path = write_comparison_report(results, tmp_path)
    assert path == tmp_path / "compare.html"
    text = path.read_text(encoding="utf-8")
    assert "run_0.5.mcap" in text and "run_1.0.mcap" in text
    assert "Theta* per segment" in text and "&plusmn;" in text  # Theta* with intervals
    page, errors = _render(browser, path, "compare_results.png")
    # every run's Theta* and Theta_final on the categorical parameter strips (5 parameters)
    dots = page.evaluate("document.querySelectorAll('td span[style*=\"border-radius\"]')"
                         ".length")
    assert dots == 2 * 2 * 5
    assert errors == []
    page.close()
