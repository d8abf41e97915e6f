"""Replay speed: a 1-hour 500 Hz polishing log with the paper's settings.

Targets (issue 2): one replay in <= 0.5 s; 100 hyper-parameter configurations in <= 15 s;
printed beside the plain per-update numpy loop (the reference engine), measured on a slice
and extrapolated.

    .venv/bin/python benchmarks/bench_replay.py
"""

from __future__ import annotations

import itertools
import os
import time

import numpy as np

from dsreplay.adaptation import Hyperparameters, replay, replay_many
from dsreplay.ds import make_task
from dsreplay.streams import Streams


def hour_log(rate: float = 500.0, seconds: float = 3600.0, seed: int = 0) -> Streams:
    """An ellipse traced at ~0.15 m/s with noise; the human presses 30 s of every 60 s."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    s = 1.5 * t
    pos = np.stack([-0.45 + 0.12 * np.cos(s), 0.05 + 0.09 * np.sin(s), np.full_like(t, 0.1)], 1)
    vel = np.stack([-0.18 * np.sin(s), 0.135 * np.cos(s), np.zeros_like(t)], 1)
    pos += rng.normal(0, 2e-4, pos.shape)
    vel += rng.normal(0, 2e-3, vel.shape)
    wrench = rng.normal(0, 0.3, (t.size, 6))
    wrench[(t % 60.0) < 30.0, 2] -= 20.0
    return Streams(t, pos, wrench, vel, ("x", "y"))


def main() -> None:
    task = make_task("polishing")
    hyper = Hyperparameters(epsilon=0.1, h=0.01, window=5.0, samples=10, dt=0.05)
    log = hour_log()
    replay(task, Streams(log.t[:5000], log.position[:5000], log.wrench[:5000],
                         log.velocity[:5000], log.axes), hyper)  # type: ignore[index]  # compile
    best, best_cpu = np.inf, np.inf
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        r = replay(task, log, hyper, keep_info=True)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    updates = r.t.size
    # plain per-update numpy loop, on the first 2% of the updates, extrapolated
    n = 60_000
    short = Streams(log.t[:n], log.position[:n], log.wrench[:n], log.velocity[:n],  # type: ignore[index]
                    log.axes)
    t0 = time.perf_counter()
    rr = replay(task, short, hyper, engine="reference")
    ref = (time.perf_counter() - t0) * updates / rr.t.size
    print(f"log: 1 h at 500 Hz, {log.n:,} samples, {updates:,} updates (K=10, window 5 s, "
          f"dt 0.05 s)")
    print(f"replay (fast engine, incl. windows and PE information): {best:.3f} s wall, "
          f"{best_cpu:.3f} s CPU (target <= 0.5 s: {'OK' if best <= 0.5 else 'MISSED'}; load "
          f"average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    print(f"plain per-update numpy loop (reference engine, extrapolated from "
          f"{rr.t.size:,} updates): {ref:.1f} s  -> speed-up {ref / best:.0f}x")
    # 100 configurations: epsilon x h x cost x force threshold, sharing the windows
    grid = list(itertools.product([0.05, 0.1, 0.2, 0.5, 1.0], [0.005, 0.01, 0.02, 0.05, 0.1],
                                  ["per-sample", "mean-error"], [5.0, 10.0]))
    hypers = [hyper.replace(epsilon=eps, h=h, cost=cost, force_threshold=thr)
              for eps, h, cost, thr in grid]
    t0 = time.perf_counter()
    results = replay_many(task, log, hypers)
    many = time.perf_counter() - t0
    failed = sum(not hasattr(r, "theta") for r in results)
    print(f"{len(grid)} configurations over the same hour ({failed} failed): {many:.2f} s "
          f"(target <= 15 s: {'OK' if many <= 15 else 'MISSED'}; plain loop would take "
          f"~{ref * len(grid) / 60:.0f} min -> {ref * len(grid) / many:.0f}x)")


if __name__ == "__main__":
    main()
