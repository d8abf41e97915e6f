"""The stream stage of ``dsreplay fit`` on its own: everything ``load_log`` does after the
readers hand over the decoded arrays (tf, wrench bias / frame, alignment on the pose clock,
validation, the load report) and the series caches the later stages read (``x``,
``force_norm``), on the cached 1 h, 500 Hz log (1.8M pose + 1.8M wrench samples).

Issue 10's budget for this stage: <= 0.4 s. The log is read once (``read_streams``, not
timed here: that is ``bench_read.py``); then ``prepare_streams`` runs ``--repeat`` times on
the same decoded series, best wall and best CPU time (of every thread: the quiet-period
check of the wrench runs beside the alignment) printed with the ratio to the budget, then the
stage's peak allocation (tracemalloc), and with ``--profile`` a cProfile breakdown.

    .venv/bin/python benchmarks/bench_streams.py [--cache /tmp/dsreplay-bench]
        [--format mcap] [--set streams.wrench_bias=auto] [--repeat 5] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_fit import FORMATS, ensure_log  # noqa: E402

from dsreplay.fitting.config import resolve  # noqa: E402
from dsreplay.fitting.pipeline import CONFIG_RECORD, _record_json  # noqa: E402
from dsreplay.fitting.pipeline import stream_config as fit_stream_config  # noqa: E402
from dsreplay.readers import Log, open_log  # noqa: E402
from dsreplay.streams.load import (  # noqa: E402
    ReadStage,
    StreamConfig,
    prepare_streams,
    read_streams,
)

BUDGET_S = 0.4


def _sets(items: list[str]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, value = item.split("=", 1)
        section, name = key.split(".", 1)
        out.setdefault(section, {})[name] = value
    return out


def stream_config(log: Log, sets: dict[str, dict[str, Any]]) -> tuple[StreamConfig, Any]:
    """The StreamConfig and limits ``dsreplay fit`` builds for this log."""
    embedded = _record_json(log.metadata, CONFIG_RECORD) or {}
    cfg = resolve([embedded], None, sets)
    return fit_stream_config(cfg, embedded), cfg.streams.limits


def _stage(log: Log, sc: StreamConfig, read: ReadStage, limits: Any) -> None:
    streams, _report = prepare_streams(log, sc, read, sha256="", limits=limits)
    _ = streams.x, streams.force_norm  # the caches the replay and the analysis read


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/dsreplay-bench"))
    ap.add_argument("--format", choices=FORMATS, default="mcap")
    ap.add_argument("--log", type=Path, help="another log instead of the cached hour")
    ap.add_argument("--set", dest="sets", action="append", default=[],
                    help="section.key=value, as dsreplay fit --set")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--profile", action="store_true", help="cProfile one more run")
    args = ap.parse_args()

    path = args.log or ensure_log(args.cache, args.format)
    with open_log(path) as log:
        sc, limits = stream_config(log, _sets(args.sets))
        t0 = time.perf_counter()
        read = read_streams(log, sc)
        read_s = time.perf_counter() - t0
        n = {name: s.n for (name, _c), s in zip(read.todo, read.series, strict=True)}
        print(f"stream stage benchmark: {path.name}, "
              + ", ".join(f"{k} {v:,}" for k, v in n.items())
              + f" samples (read once in {read_s:.2f} s, not counted)")
        print(f"  (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; best of "
              f"{args.repeat})")
        w0, c0 = time.perf_counter(), time.process_time()
        _stage(log, sc, read, limits)
        first = (time.perf_counter() - w0, time.process_time() - c0)
        wall, cpu = float("inf"), float("inf")
        for _ in range(args.repeat):
            w0, c0 = time.perf_counter(), time.process_time()
            _stage(log, sc, read, limits)
            wall = min(wall, time.perf_counter() - w0)
            cpu = min(cpu, time.process_time() - c0)
        verdict = "within" if wall <= BUDGET_S else "OVER"
        print(f"  prepare_streams + x + force_norm: {wall:.3f} s wall, {cpu:.3f} s CPU; "
              f"budget {BUDGET_S} s: {wall / BUDGET_S:.2f}x of it ({verdict})")
        print(f"  the first run, which loads the compiled kernels from numba's cache (and "
              f"starts numba) unless dsreplay.streams._kernels.warm() ran before: "
              f"{first[0]:.3f} s wall, {first[1]:.3f} s CPU")
        tracemalloc.start()  # numpy reports its buffers: the stage's own peak allocation
        _stage(log, sc, read, limits)
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        decoded = sum(s.values.nbytes + s.t_ns.nbytes + s.t.nbytes for s in read.series)
        print(f"  peak allocated during the stage: {peak:.0f} MB beside the decoded series "
              f"({decoded / 2**20:.0f} MB)")
        if args.profile:
            prof = cProfile.Profile()
            prof.runcall(_stage, log, sc, read, limits)
            pstats.Stats(prof).sort_stats("cumulative").print_stats(25)
    return 0


if __name__ == "__main__":
    sys.exit(main())
