"""The fleet on a real Dask cluster (a ``LocalCluster`` of two worker processes, the path
``--executor dask --scheduler ADDR`` takes on any cluster): the worker plugin warms every
worker once, pauses its profiler and sets its malloc thresholds only for the run; the
command line writes one folder per log and the dataset table, and a bad log is reported
without stopping the others."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from dsreplay.adaptation import Hyperparameters
from dsreplay.ds import make_task
from dsreplay.fitting import fleet
from dsreplay.fitting.fleet import FleetOptions, expand_logs, run_fleet, warm_log, warm_worker
from dsreplay.outputs.results import fleet_job
from dsreplay.sim.kinematic import KinematicConfig, interactions, simulate_kinematic
from dsreplay.sim.logfile import write_streams_log

distributed = pytest.importorskip("dask.distributed")

ROOT = Path(__file__).resolve().parent.parent
STAR = (-0.45, 0.08, 0.10, 0.14, 0.5)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 12 s kinematic logs (MCAP, ROS 1) and a damaged file."""
    root = tmp_path_factory.mktemp("fleet_dask")
    task = make_task("polishing")
    hyper = Hyperparameters(epsilon=1.0)
    for i, (fmt, name) in enumerate([("mcap", "a.mcap"), ("ros1", "b.bag")]):
        cfg = KinematicConfig(duration=12.0, rate=200.0, hyper=hyper, seed=i,
                              interactions=interactions([(2.0, 10.0)], STAR))
        log = simulate_kinematic(task, cfg)
        write_streams_log(root / name, task, hyper, log.streams, log.truth,
                          format=fmt)  # type: ignore[arg-type]
    (root / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    return root


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c:
        yield c


def _profiler(dask_worker: Any) -> list[bool]:
    return [pc.is_running() for name, pc in dask_worker.periodic_callbacks.items()
            if name in ("profile", "profile-cycle")]


def _warm_state(prefix: str, dask_worker: Any) -> dict[str, Any]:
    plugins = [p for name, p in dask_worker.plugins.items() if name.startswith(prefix)]
    tuning = fleet._TUNED.get(id(dask_worker))
    return {"warmed": dict(fleet._WARMED), "profiler": _profiler(dask_worker),
            "numba": "numba" in sys.modules, "pyarrow": "pyarrow.parquet" in sys.modules,
            "plugins": len(plugins),
            "plugin_seconds": getattr(plugins[0], "seconds", None) if plugins else None,
            "trim": getattr(tuning, "trim", None),
            "env_trim": os.environ.get("MALLOC_TRIM_THRESHOLD_")}


def test_warm_log_fits_and_warm_up_runs_once(tmp_path: Path) -> None:
    """The synthetic log is a real log with one interaction segment; the warm-up of a
    process runs once per (job, report)."""
    summary = fleet_job(str(warm_log(tmp_path / "w.mcap")), str(tmp_path / "out"),
                        FleetOptions(report=False))
    assert summary["status"] == "ok", summary["error"]
    assert len(summary["results"]["segments"]) == 1
    first = warm_worker(fleet_job, FleetOptions(report=False))
    assert warm_worker(fleet_job, FleetOptions(report=False)) == 0.0
    assert fleet._WARMED[("dsreplay.outputs.results", "fleet_job", False)] >= first


def test_plugin_warms_each_worker_and_resumes_its_profiler(cluster: Any, logs: Path,
                                                           tmp_path: Path) -> None:
    """While the fleet runs every worker is warm and its profiler paused; after it, the
    profiler runs again (a shared cluster is left as found). One bad log is one failed
    summary; the others are fitted."""
    with distributed.Client(cluster) as client:
        before = client.run(_profiler)
        assert all(all(v) and v for v in before.values())
        seen: list[dict[str, Any]] = []

        def progress(_msg: str, _frac: float) -> None:  # called as each log comes back
            if not seen:
                seen.extend(client.run(_warm_state, fleet.PLUGIN_NAME).values())

        res = run_fleet(expand_logs([logs]), tmp_path, fleet_job, FleetOptions(report=False),
                        executor="dask", scheduler=client, progress=progress, warm=True)
        after = client.run(_profiler)
    assert len(seen) == 2
    for state in seen:
        assert ("dsreplay.outputs.results", "fleet_job", False) in state["warmed"]
        assert state["numba"] and state["pyarrow"]
        assert state["profiler"] == [False, False]
        assert state["plugins"] == 1 and state["plugin_seconds"] is not None
        if sys.platform.startswith("linux") and (state["env_trim"] or "").isdigit():
            # the nanny's MALLOC_TRIM_THRESHOLD_ (Dask's default): glibc's thresholds replaced
            assert state["trim"] == int(state["env_trim"])
    assert all(v == [True, True] for v in after.values())
    by_name = {Path(s["log"]).name: s for s in res.summaries}
    assert by_name["broken.mcap"]["status"] == "failed"
    assert by_name["a.mcap"]["status"] == by_name["b.bag"]["status"] == "ok"
    for name in ("a", "b"):
        got = json.loads((tmp_path / name / "results.json").read_text())
        assert got["segments"] and abs(got["segments"][0]["theta_star"][0] - STAR[0]) < 0.03


def test_two_runs_on_one_cluster_keep_the_profiler_paused_until_both_end(
        cluster: Any) -> None:
    """Two fleet runs' plugins (two names) on the same workers: the first to end leaves the
    profiler paused for the other; the last one restores it."""
    with distributed.Client(cluster) as client:
        assert all(v == [True, True] for v in client.run(_profiler).values())
        names = [f"{fleet.PLUGIN_NAME}-test-{i}" for i in range(2)]
        for name in names:
            client.register_plugin(fleet.worker_plugin(fleet_job, FleetOptions(report=False)),
                                   name=name)
        assert all(v == [False, False] for v in client.run(_profiler).values())
        client.unregister_worker_plugin(names[0])
        assert all(v == [False, False] for v in client.run(_profiler).values())
        client.unregister_worker_plugin(names[1])
        assert all(v == [True, True] for v in client.run(_profiler).values())


def test_cli_on_a_scheduler_address(cluster: Any, logs: Path, tmp_path: Path) -> None:
    """``dsreplay fit LOG LOG LOG --executor dask --scheduler ADDR`` as a user runs it: one
    folder per log, the dataset table with a row per segment and the bad log's row, exit
    code 1 with the failure in one line and no traceback."""
    out = tmp_path / "fleet"
    cmd = [sys.executable, "-m", "dsreplay", "fit", str(logs / "a.mcap"), str(logs / "b.bag"),
           str(logs / "broken.mcap"), "--executor", "dask", "--scheduler",
           cluster.scheduler_address, "--no-report", "-q", "--out", str(out)]
    proc = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "broken.mcap: failed" in proc.stderr and "Traceback" not in proc.stderr
    assert (out / "a" / "results.json").exists() and (out / "b" / "streams.parquet").exists()
    assert not (out / "broken").exists()
    table = pd.read_parquet(out / "dataset.parquet")
    assert sorted(Path(p).name for p in table["log"]) == ["a.mcap", "b.bag", "broken.mcap"]
    bad = table[table["status"] == "failed"]
    assert len(bad) == 1 and bad["segment"].iloc[0] == -1 and bad["error"].iloc[0]
    assert (table[table["status"] == "ok"]["segment"] >= 0).all()
