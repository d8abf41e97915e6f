"""Outputs speed: the rerun recording and the HTML report of a 1-hour 500 Hz log, a sweep.

Targets (issue 5): recording.rrd of a 1-hour 500 Hz log in <= 3 s; report.html of a few MB;
a 100-configuration sweep of a 10-minute log in <= 60 s.

    .venv/bin/python benchmarks/bench_outputs.py [recording] [html] [sweep]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from dsreplay.adaptation import Hyperparameters, replay
from dsreplay.analysis import analyze
from dsreplay.ds import make_task
from dsreplay.streams import Streams


def synthetic_log(seconds: float, rate: float = 500.0, seed: int = 0) -> Streams:
    """An ellipse traced at ~0.15 m/s with noise; the human presses 30 s of every 60 s and
    pulls the robot onto a shifted, larger ellipse (so the law has something to adapt to)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    s = 1.5 * t
    pressing = (t % 60.0) < 30.0
    cx = np.where(pressing, -0.45, -0.5)
    pos = np.stack([cx + 0.12 * np.cos(s), 0.05 * pressing + 0.1 * np.sin(s),
                    np.full_like(t, 0.1)], 1)
    vel = np.stack([-0.18 * np.sin(s), 0.15 * np.cos(s), np.zeros_like(t)], 1)
    raw = vel + rng.normal(0, 4e-3, vel.shape)
    pos += rng.normal(0, 2e-4, pos.shape)
    vel += rng.normal(0, 1e-3, vel.shape)
    wrench = rng.normal(0, 0.3, (t.size, 6))
    wrench[pressing, 2] -= 20.0
    return Streams(t, pos, wrench, vel, ("x", "y"), extras={"velocity_raw": raw})


def fitted(seconds: float) -> tuple[Any, Streams, Any, Any, dict[str, Any]]:
    task = make_task("polishing")
    hyper = Hyperparameters(epsilon=0.5)
    log = synthetic_log(seconds)
    result = replay(task, log, hyper)
    analysis = analyze(task, log, result)
    results: dict[str, Any] = {
        "dsreplay_version": "bench", "input": {"path": "synthetic", "format": "memory",
                                               "sha256": "0" * 64},
        "task": task.describe(), "param_names": list(task.param_names),
        "theta0": result.theta0.tolist(), "theta_final": result.theta_final.tolist(),
        "hyperparameters": hyper.as_dict(),
        "segments": [s.as_dict() for s in analysis.segments],
        "provenance": {"command": ["bench_outputs.py"], "versions": {}},
    }
    return task, log, result, analysis, results


def bench_recording() -> None:
    import rerun  # noqa: F401  (import cost is not part of the figure)

    from dsreplay.outputs.rerun_rec import write_recording

    task, log, result, analysis, results = fitted(3600.0)
    with tempfile.TemporaryDirectory() as tmp:
        write_recording(task, log, result, analysis, results, Path(tmp) / "warm.rrd")
        best = np.inf
        for _ in range(2):
            t0 = time.perf_counter()
            p = write_recording(task, log, result, analysis, results, tmp)
            best = min(best, time.perf_counter() - t0)
        size = p.stat().st_size / 1e6
    print(f"recording.rrd, 1 h at 500 Hz ({log.n:,} samples, {result.t.size:,} updates, "
          f"{len(analysis.segments)} segments): {best:.2f} s, {size:.0f} MB "
          f"(target <= 3 s: {'OK' if best <= 3.0 else 'MISSED'})")


def bench_html() -> None:
    from dsreplay.outputs.html_report import write_html_report

    task, log, result, analysis, results = fitted(3600.0)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        p = write_html_report(task, log, result, analysis, results, tmp)
        dt = time.perf_counter() - t0
        size = p.stat().st_size / 1e6
    print(f"report.html, 1 h at 500 Hz ({len(analysis.segments)} segments): {dt:.2f} s, "
          f"{size:.1f} MB (target: a few MB)")


def bench_sweep() -> None:
    from dsreplay.outputs.sweep import run_sweep

    task = make_task("polishing")
    log = synthetic_log(600.0)
    grid: dict[str, list[Any]] = {
        "adaptation.epsilon": [0.05, 0.1, 0.2, 0.5, 1.0],
        "adaptation.window": [1.0, 2.5, 5.0, 7.5],
        "adaptation.samples": [5, 10, 20, 40, 80],
    }
    t0 = time.perf_counter()
    df = run_sweep(task, log, Hyperparameters(), grid)
    dt = time.perf_counter() - t0
    ok = int((df["status"] == "ok").sum())
    print(f"sweep, 10-minute log, {len(df)} configurations ({ok} ok): {dt:.1f} s "
          f"(target <= 60 s: {'OK' if dt <= 60.0 else 'MISSED'})")


def main(argv: list[str]) -> None:
    which = argv or ["recording", "html", "sweep"]
    if "recording" in which:
        bench_recording()
    if "html" in which:
        bench_html()
    if "sweep" in which:
        bench_sweep()


if __name__ == "__main__":
    main(sys.argv[1:])
