"""A fleet of 50 small logs (``dsreplay fit DIR``): in one process, in a local process pool,
and on a Dask ``LocalCluster`` (the path a real cluster takes: ``--executor dask
--scheduler ADDR``).

The logs are 30 s kinematic polishing sessions at 500 Hz (one push each, intents drawn per
log), written once to ``--cache``/fleet50 (MCAP, ROS 1 and ROS 2 sqlite3 in turn). Each run
writes 50 result folders (results.json + Parquet; ``--report`` adds the recordings and HTML)
and the dataset table; the figures are wall seconds, logs per second, and the speed-up of the
pool and the cluster over one process (2 workers; the ideal on 2 free cores is 2x), with the
CPU seconds of every process involved. The cluster runs with the fleet's worker plugin
(``dsreplay.fitting.fleet.worker_plugin``: each worker's profiler paused and its malloc
thresholds set for the run) and, for comparison, with the plugin's opt-in warm-up (each
worker fits a synthetic log first), and without the plugin; one warm worker with the plugin
off and on in turn (CPU and page faults per log). Then the command as a user runs
it: ``dsreplay fit FOLDER --workers 2`` and ``--executor dask --scheduler ADDR`` twice on one
running cluster (cold workers, then the same workers again, as on a long-lived cluster).

    .venv/bin/python benchmarks/bench_fleet.py [--logs 50] [--workers 2] [--report]
        [--no-compare] [--no-cli]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

FORMATS = ("mcap", "ros1", "ros2-sqlite3")


def ensure_logs(folder: Path, n: int) -> list[Path]:
    from dsreplay.adaptation import Hyperparameters
    from dsreplay.ds import make_task
    from dsreplay.sim.kinematic import KinematicConfig, interactions, simulate_kinematic
    from dsreplay.sim.logfile import write_streams_log

    folder.mkdir(parents=True, exist_ok=True)
    task = make_task("polishing")
    hyper = Hyperparameters(epsilon=1.0)
    rng = np.random.default_rng(7)
    out = []
    for i in range(n):
        fmt = FORMATS[i % len(FORMATS)]
        name = {"mcap": f"log{i:03d}.mcap", "ros1": f"log{i:03d}.bag"}.get(fmt, f"log{i:03d}")
        path = folder / name
        star = (-0.45 + rng.uniform(-0.05, 0.05), 0.08 + rng.uniform(-0.03, 0.03),
                0.10 + rng.uniform(-0.02, 0.02), 0.14 + rng.uniform(-0.02, 0.02), 0.5)
        if not path.exists():
            cfg = KinematicConfig(duration=30.0, hyper=hyper, seed=i,
                                  interactions=interactions([(3.0, 27.0)], star))
            log = simulate_kinematic(task, cfg)
            write_streams_log(path, task, hyper, log.streams, log.truth,
                              format=fmt)  # type: ignore[arg-type]
        out.append(path)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--logs", type=int, default=50)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--report", action="store_true", help="also recordings and HTML reports")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/dsreplay-bench"))
    ap.add_argument("--no-compare", action="store_true",
                    help="skip the Dask runs with the plugin's warm-up and without the plugin")
    ap.add_argument("--no-cli", action="store_true",
                    help="skip the command-line runs (a local pool; a cluster twice)")
    args = ap.parse_args()
    from dask.distributed import Client, LocalCluster

    from dsreplay.fitting.fleet import FleetOptions, run_fleet
    from dsreplay.outputs.results import fleet_job
    from dsreplay.outputs.sweep import write_fleet_outputs

    t0 = time.perf_counter()
    logs = ensure_logs(args.cache / f"fleet{args.logs}", args.logs)
    print(f"{len(logs)} logs of 30 s at 500 Hz ({', '.join(FORMATS)}) ready in "
          f"{time.perf_counter() - t0:.1f} s")
    opts = FleetOptions(report=args.report)
    load0 = os.getloadavg()[0]
    times: dict[str, float] = {}
    cluster_name = f"Dask LocalCluster ({args.workers} workers)"
    runs = [("one process", {"workers": 1}),
            (f"local pool ({args.workers})", {"workers": args.workers}),
            (cluster_name, {"dask": True, "tune": True, "warm": False})]
    if not args.no_compare:
        runs += [("  the plugin with its warm-up", {"dask": True, "tune": True,
                                                    "warm": True}),
                 ("  no worker plugin", {"dask": True, "tune": False, "warm": False})]
    with tempfile.TemporaryDirectory(prefix="bench_fleet_") as tmp:
        for k, (name, kw) in enumerate(runs):
            out = Path(tmp) / f"run{k}"
            t0, c0 = time.perf_counter(), _cpu()
            if kw.get("dask"):
                with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
                    t_up = time.perf_counter() - t0
                    res = run_fleet(logs, out, fleet_job, opts, executor="dask",
                                    scheduler=cluster.scheduler_address,
                                    tune=bool(kw["tune"]), warm=bool(kw["warm"]))
            else:
                t_up = 0.0
                res = run_fleet(logs, out, fleet_job, opts, workers=int(kw["workers"]))
            write_fleet_outputs(res.summaries, out)
            wall, cpu = time.perf_counter() - t0, _cpu() - c0
            times[name] = wall
            print(_line(name, wall, cpu, res.summaries, times.get("one process"), t_up),
                  flush=True)
        if not args.no_compare:
            _plugin_ab(logs[:30], Path(tmp), run_fleet, fleet_job, FleetOptions(report=False))
            _sweep_ab(args.workers)
        if not args.no_cli:
            print("as a user runs it (dsreplay fit FOLDER --no-report -q ...):")
            base = [sys.executable, "-m", "dsreplay", "fit", str(logs[0].parent),
                    "--no-report", "-q"]
            wall, cpu = _command([*base, "--workers", str(args.workers), "--out",
                                  str(Path(tmp) / "cli-pool")])
            print(f"{'--workers ' + str(args.workers):>40}: {wall:6.1f} s wall, {cpu:5.1f} s "
                  "CPU", flush=True)
            with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                              dashboard_address=None) as cluster, Client(cluster) as client:
                for k, what in enumerate(("cold workers", "the same workers again")):
                    w0 = sum(client.run(_own_cpu).values())
                    wall, cpu = _command([*base, "--executor", "dask", "--scheduler",
                                          cluster.scheduler_address, "--out",
                                          str(Path(tmp) / f"cli-dask{k}")])
                    w1 = sum(client.run(_own_cpu).values())
                    print(f"{'--executor dask --scheduler ADDR, ' + what:>40}: {wall:6.1f} s "
                          f"wall, {cpu + w1 - w0:5.1f} s CPU (the command {cpu:.1f} + the "
                          f"workers {w1 - w0:.1f})", flush=True)
    print(f"(load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, on "
          f"{os.cpu_count()} CPUs; CPU = this process and every child it waited for: the "
          "pool's workers, the cluster's nannies, workers and scheduler; the pool forks from "
          "this process, warm from the one-process run, a Dask worker starts cold)")


def _line(name: str, wall: float, cpu: float, summaries: list[dict[str, object]],
          one: float | None, t_up: float) -> str:
    bad = sum(1 for s in summaries if s.get("status") != "ok")
    rows = sum(len((s.get("results") or {}).get("segments") or [])  # type: ignore[attr-defined]
               for s in summaries)
    return (f"{name:>40}: {wall:6.1f} s wall, {cpu:5.1f} s CPU ({len(summaries) / wall:.2f} "
            "logs/s" + (f", cluster start {t_up:.1f} s" if t_up else "")
            + f"), {rows} segment rows, {bad} failed"
            + (f" | speed-up {one / wall:.2f}x over one process" if one else ""))


def _command(cmd: list[str]) -> tuple[float, float]:
    """Wall and CPU (the process and its children) of a command that may exit 0 or 1."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _pid, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) not in (0, 1):
        err = proc.stderr.read().decode() if proc.stderr else ""
        raise SystemExit(f"{' '.join(cmd)} failed: {err[-600:]}")
    return wall, usage.ru_utime + usage.ru_stime


def _plugin_ab(logs: list[Path], tmp: Path, run_fleet: Any, job: Any, opts: Any,
               repeat: int = 3) -> None:
    """One warm Dask worker fits the same logs with the plugin off and on, alternately: its
    CPU (user + system) and page faults per run, free of the cluster's start and imports."""
    from dask.distributed import Client, LocalCluster

    def usage() -> tuple[float, float, int]:
        me = resource.getrusage(resource.RUSAGE_SELF)
        return me.ru_utime, me.ru_stime, me.ru_minflt

    print(f"one warm Dask worker, {len(logs)} logs, the worker plugin off / on in turn:")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        run_fleet(logs[:3], tmp / "ab-warm", job, opts, executor="dask", scheduler=client,
                  tune=False)
        for k in range(repeat):
            for tune in (False, True):
                (u0, s0, f0), = client.run(usage).values()
                t0 = time.perf_counter()
                run_fleet(logs, tmp / f"ab{k}{tune}", job, opts, executor="dask",
                          scheduler=client, tune=tune)
                wall = time.perf_counter() - t0
                (u1, s1, f1), = client.run(usage).values()
                print(f"{'plugin ' + ('on' if tune else 'off'):>40}: {wall:6.1f} s wall, "
                      f"{u1 - u0 + s1 - s0:5.2f} s CPU (user {u1 - u0:.2f}, system "
                      f"{s1 - s0:.2f}; {(u1 - u0 + s1 - s0) / len(logs) * 1e3:.0f} ms a log), "
                      f"{f1 - f0:,} page faults", flush=True)


def _sweep_ab(workers: int, repeat: int = 3) -> None:
    """A sweep on a ``LocalCluster`` of ``workers``, the worker plugin off and on in turn
    (``run_sweep(tune=...)``): wall and the workers' CPU (user + system) and page faults."""
    from bench_outputs import synthetic_log
    from dask.distributed import Client, LocalCluster

    from dsreplay.adaptation import Hyperparameters
    from dsreplay.ds import make_task
    from dsreplay.outputs.sweep import run_sweep

    def usage() -> tuple[float, int]:
        me = resource.getrusage(resource.RUSAGE_SELF)
        return me.ru_utime + me.ru_stime, me.ru_minflt

    task, log = make_task("polishing"), synthetic_log(600.0)
    grid = {"adaptation.epsilon": [0.1, 0.5, 1.0, 2.0], "adaptation.samples": [10, 40],
            "adaptation.window": [2.5, 5.0]}
    print(f"a sweep of a 10-minute log, 16 configurations, on a LocalCluster of {workers} "
          "workers, the worker plugin off / on in turn:")
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        run_sweep(task, log, Hyperparameters(), {"adaptation.epsilon": [1.0]},
                  executor="dask", scheduler=client)  # the workers' imports, untimed
        for _ in range(repeat):
            for tune in (False, True):
                before = client.run(usage)
                t0 = time.perf_counter()
                df = run_sweep(task, log, Hyperparameters(), grid, executor="dask",
                               scheduler=client, tune=tune)
                wall = time.perf_counter() - t0
                after = client.run(usage)
                cpu = sum(after[w][0] - before[w][0] for w in after)
                faults = sum(after[w][1] - before[w][1] for w in after)
                ok = int((df["status"] == "ok").sum())
                print(f"{'plugin ' + ('on' if tune else 'off'):>40}: {wall:6.1f} s wall, "
                      f"{cpu:5.2f} s CPU of the workers, {faults:,} page faults "
                      f"({ok} of {len(df)} ok)", flush=True)


def _own_cpu() -> float:
    """User + system seconds of the calling process (run on each Dask worker)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    return me.ru_utime + me.ru_stime


def _cpu() -> float:
    """User + system seconds of this process and of its waited-for children."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


if __name__ == "__main__":
    main()
