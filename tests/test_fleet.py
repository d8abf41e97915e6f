"""A fleet of logs: ``dsreplay fit LOG LOG ... | DIR | GLOB`` writes one result folder per log,
the dataset table (one row per segment) and compare.html; a bad log is reported, not fatal;
the same logs give the same table in one process, in a local pool and on a Dask cluster."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from dsreplay.adaptation import Hyperparameters
from dsreplay.ds import make_task
from dsreplay.errors import ConfigError
from dsreplay.fitting import fit
from dsreplay.fitting.fleet import (
    FleetOptions,
    dataset_rows,
    expand_logs,
    folder_names,
    is_fleet,
    run_fleet,
)
from dsreplay.outputs.results import fleet_job
from dsreplay.outputs.sweep import write_fleet_outputs
from dsreplay.sim.kinematic import KinematicConfig, interactions, simulate_kinematic
from dsreplay.sim.logfile import write_streams_log

ROOT = Path(__file__).resolve().parent.parent
STARS = [(-0.45, 0.08, 0.10, 0.14, 0.5), (-0.55, 0.02, 0.12, 0.10, 0.3)]


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three 25 s kinematic logs (two intents, three formats) and one damaged file."""
    root = tmp_path_factory.mktemp("fleet")
    logs = root / "logs"
    task = make_task("polishing")
    hyper = Hyperparameters(epsilon=1.0)
    for i, (fmt, name) in enumerate([("mcap", "a.mcap"), ("ros1", "b.bag"),
                                     ("ros2-sqlite3", "c")]):
        cfg = KinematicConfig(duration=25.0, rate=200.0, hyper=hyper, seed=i,
                              interactions=interactions([(3.0, 22.0)], STARS[i % 2]))
        log = simulate_kinematic(task, cfg)
        write_streams_log(logs / name, task, hyper, log.streams, log.truth,
                          format=fmt)  # type: ignore[arg-type]
    (logs / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    return logs


def test_expand_and_name(fleet_dir: Path) -> None:
    found = expand_logs([fleet_dir])
    assert [p.name for p in found] == ["a.mcap", "b.bag", "broken.mcap", "c"]
    assert expand_logs([str(fleet_dir / "*.bag"), fleet_dir / "b.bag"]) == [fleet_dir / "b.bag"]
    assert is_fleet([fleet_dir]) and is_fleet([fleet_dir / "a.mcap", fleet_dir / "c"])
    assert not is_fleet([fleet_dir / "c"]) and not is_fleet([fleet_dir / "a.mcap"])
    assert folder_names([Path("x/run.bag"), Path("y/run.bag"), Path("z/other.mcap")]) == [
        "x_run", "y_run", "other"]
    with pytest.raises(ConfigError, match="matches no file"):
        expand_logs([str(fleet_dir / "*.nothing")])


def test_fleet_in_process_matches_single_fits(fleet_dir: Path, tmp_path: Path) -> None:
    paths = expand_logs([fleet_dir])
    res = run_fleet(paths, tmp_path, fleet_job, FleetOptions(report=False), workers=1)
    by_name = {Path(s["log"]).name: s for s in res.summaries}
    assert by_name["broken.mcap"]["status"] == "failed"
    assert "broken.mcap" in by_name["broken.mcap"]["error"]
    assert [s["status"] for n, s in sorted(by_name.items()) if n != "broken.mcap"] == ["ok"] * 3
    for name in ("a.mcap", "b.bag", "c"):
        single = fit(fleet_dir / name).results
        got = json.loads((tmp_path / folder_names([Path(name)])[0] / "results.json").read_text())
        assert got["theta_final"] == pytest.approx(single["theta_final"], abs=1e-12)
        assert [s["t_start"] for s in got["segments"]] == [
            s["t_start"] for s in single["segments"]]
        tm = got["timing_s"]
        assert {"read", "velocity", "replay", "analysis", "outputs", "total"} <= set(tm)
        assert tm["total"] >= tm["read"] + tm["replay"] + tm["outputs"] > 0
    rows = pd.DataFrame(dataset_rows(res.summaries))
    assert set(rows["status"]) == {"ok", "failed"}
    ok = rows[rows["status"] == "ok"]
    assert (ok["segment"] >= 0).all() and len(ok) >= 3
    # the two intents are told apart in the table: the batch Theta* of each log's segment
    for name, star in (("a.mcap", STARS[0]), ("b.bag", STARS[1]), ("c", STARS[0])):
        seg = ok[ok["log"].str.endswith(name)].iloc[0]
        assert abs(seg["theta_star.cx"] - star[0]) < 0.03, (name, seg["theta_star.cx"])
    paths_out = write_fleet_outputs(res.summaries, tmp_path)
    table = pd.read_parquet(paths_out["parquet"])
    assert len(table) == len(rows) and "theta_star_ci.cx" in table
    assert "html" in paths_out and paths_out["html"].stat().st_size > 1000


@pytest.mark.slow
def test_fleet_cli_pool_and_dask_agree(fleet_dir: Path, tmp_path: Path) -> None:
    """The command line, a local pool of two processes, then a Dask LocalCluster: the same
    dataset table; the broken log is one failed row and the exit code is 1."""
    cmd = [sys.executable, "-m", "dsreplay", "fit", str(fleet_dir), "--no-report", "-q",
           "--workers", "2", "--out", str(tmp_path / "pool")]
    proc = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 1, proc.stderr
    assert "broken.mcap: failed" in proc.stderr and "Traceback" not in proc.stderr
    pool = pd.read_parquet(tmp_path / "pool" / "dataset.parquet")
    single = subprocess.run([sys.executable, "-m", "dsreplay", "fit", str(fleet_dir / "a.mcap"),
                             "--out", str(tmp_path / "one"), "-q"], check=True, cwd=ROOT,
                            capture_output=True, text=True, timeout=600)
    assert not single.stderr
    tm = json.loads((tmp_path / "one" / "results.json").read_text())["timing_s"]
    stages = ("read", "velocity", "replay", "analysis", "outputs")
    assert 0 < tm["startup"] < tm["total"] and sum(tm[k] for k in stages) <= tm["total"]
    assert {p.name for p in (tmp_path / "one").iterdir()} >= {"recording.rrd", "report.html",
                                                              "streams.parquet"}
    assert (tmp_path / "pool" / "a" / "results.json").exists()
    assert (tmp_path / "pool" / "c" / "streams.parquet").exists()
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        res = run_fleet(expand_logs([fleet_dir]), tmp_path / "dask", fleet_job,
                        FleetOptions(report=False), executor="dask",
                        scheduler=cluster.scheduler_address)
    dask_rows = pd.DataFrame(dataset_rows(res.summaries))
    cols = [c for c in pool.columns if c.startswith(("theta", "t_", "segment", "status"))]
    pd.testing.assert_frame_equal(dask_rows[cols].reset_index(drop=True),
                                  pool[cols].reset_index(drop=True), check_dtype=False)
