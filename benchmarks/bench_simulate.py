"""Benchmark of the physics simulator (``dsreplay simulate``).

Target: 60 s of polishing (KUKA LWR 4+, 500 Hz control and logging, human + online adaptation)
simulated in at most 30 s of wall time on a 2-core machine, i.e. >= 2x real time.

    .venv/bin/python benchmarks/bench_simulate.py                 # polishing, 60 s
    .venv/bin/python benchmarks/bench_simulate.py --task pickplace --robot iiwa
    .venv/bin/python benchmarks/bench_simulate.py --check         # exit 1 if over budget

Prints the build time (robosuite composing the world), the loop time, the total, the ratio of
simulated to wall time, the writing time of the MCAP log, and how close the online Theta got
to the human's Theta*.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="polishing")
    ap.add_argument("--robot", default="LWR4")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    ap.add_argument("--budget", type=float, default=30.0, help="wall seconds allowed")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-adapt", action="store_true")
    ap.add_argument("--no-write", action="store_true", help="skip writing the MCAP log")
    ap.add_argument("--check", action="store_true", help="exit 1 when over budget")
    args = ap.parse_args(argv)

    t_import = time.perf_counter()
    from dsreplay.ds.polishing import ellipse_errors
    from dsreplay.sim.physics import SimConfig, simulate, write_sim_log

    t0 = time.perf_counter()
    cfg = SimConfig(task=args.task, robot=args.robot, duration=args.duration, seed=args.seed,
                    adapt=not args.no_adapt)
    result = simulate(cfg)
    total = time.perf_counter() - t0
    write_s = float("nan")
    if not args.no_write:
        with tempfile.TemporaryDirectory() as tmp:
            tw = time.perf_counter()
            write_sim_log(result, Path(tmp) / "bench.mcap")
            write_s = time.perf_counter() - tw

    ratio = args.duration / total
    print(f"task={args.task} robot={result.robot} duration={args.duration:.0f} s "
          f"samples={result.n} rate={result.config.rate:.0f} Hz")
    print(f"import {t0 - t_import:6.2f} s | build {result.build_time:6.2f} s | "
          f"loop {result.wall_time:6.2f} s ({result.realtime_factor:.1f}x real time; "
          f"CPU {result.cpu_time:.2f} s = {args.duration / max(result.cpu_time, 1e-9):.1f}x) | "
          f"simulate total {total:6.2f} s | write mcap {write_s:5.2f} s")
    print(f"simulated {args.duration:.0f} s in {total:.2f} s wall: ratio {ratio:.2f}x "
          f"(target >= {args.duration / args.budget:.1f}x, budget {args.budget:.0f} s)")
    segs = result.truth["segments"]
    if segs:
        star = np.asarray(segs[-1]["theta_star"])
        if args.task == "polishing":
            e = ellipse_errors(result.theta[-1], star)
            print(f"online Theta vs Theta*: centre {1000 * e['centre']:.1f} mm, axes "
                  f"{1000 * e['axes']:.1f} mm, phi {np.degrees(e['phi']):.1f} deg")
        else:
            diff = np.abs(result.theta[-1] - star)
            print(f"online Theta vs Theta*: max |error| {1000 * diff.max():.1f} mm")
    over = total > args.budget
    if over:
        print(f"OVER BUDGET: {total:.2f} s > {args.budget:.0f} s", file=sys.stderr)
    return 1 if (over and args.check) else 0


if __name__ == "__main__":
    raise SystemExit(main())
