"""Read speed: ``open_log`` + ``Log.read_many`` of pose and wrench of the 1 h, 500 Hz logs
(3.6M messages) that ``bench_fit`` fits, in every format, against issue 10's 0.8 s target.

    .venv/bin/python benchmarks/bench_read.py                        # all four formats
    .venv/bin/python benchmarks/bench_read.py --format mcap --format ros2-sqlite3 --repeat 5
    .venv/bin/python benchmarks/bench_read.py --format mcap-lz4      # an lz4 MCAP (own cache)
    .venv/bin/python benchmarks/bench_read.py --fit --format mcap --repeat 5   # inside the fit

``--fit`` times the read stage as ``dsreplay fit`` runs it instead (``timing_s["read"]``:
the open, the configuration, the streams read and prepared, with the background start-up
loading numba meanwhile): :func:`dsreplay.fitting.fit` with ``warm=True`` in a fresh process
set up as the command line sets up a fit (OpenBLAS on one thread, no cyclic garbage
collector, glibc's heap thresholds: :func:`cli_environment`), stopped by its progress
callback where the velocity stage begins; wall, CPU of every thread and CPU of the main
thread (the median of ``--repeat`` runs: a fit is not best-of), against ``FIT_TARGET_S``.
``--prewarm`` loads the stream stage's compiled kernels (and numba) before the timed part:
the read's own share, apart from numba's start-up.

    .venv/bin/python benchmarks/bench_read.py --fit --prewarm --format ros1 --repeat 5

The logs are ``--cache``/fit_hour_500Hz_<format> (bench_fit's; written once if absent, never
rewritten). Each run is a fresh subprocess (so its peak RSS is the read's own); the figures
are the best of ``--repeat`` runs: wall and CPU seconds (the process's user + system time,
which a loaded machine disturbs far less than wall time; the readers use up to two threads,
so CPU may exceed wall), peak RSS, and the ratio to the baseline below (CPU seconds, measured
before the bulk sqlite3 and preallocated decoders). The per-message reference (dsreplay's
``decoder="reference"`` on rosbags' containers, 60 s of the same layout) gives the speed-up.
Prints the load average: on 2 shared cores compare runs made in the same minute.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _child import run_child  # noqa: E402

POSE, WRENCH = "/lwr/ee_pose", "/lwr/ft_sensor"
FORMATS = ("mcap", "ros2-mcap", "ros1", "ros2-sqlite3")
TARGET_S = 0.8
FIT_TARGET_S = 0.7
"""The hour fit's read stage in every format (issue 10 round 5; 0.97-1.36 s in the MCAP fit
before it, 1.0 s was round 4's target, 1.1 s round 3's)."""
BASELINE_CPU_S = {"mcap": 1.95, "ros2-mcap": 0.86, "ros1": 0.91, "ros2-sqlite3": 7.26}
"""CPU seconds of the same read before this benchmark's targets (2026-12-15, this machine)."""


def log_path(cache: Path, fmt: str) -> Path:
    if fmt == "mcap-lz4":
        return cache / "read_hour_500Hz_mcap-lz4.mcap"
    from bench_fit import log_path as fit_path

    return Path(fit_path(cache, fmt))


def ensure(cache: Path, fmt: str) -> Path:
    """The hour log of ``fmt`` (bench_fit's; an lz4 MCAP of the same streams for mcap-lz4)."""
    path = log_path(cache, fmt)
    if path.exists():
        return path
    from bench_fit import ensure_log, write_hour

    if fmt != "mcap-lz4":
        return Path(ensure_log(cache, fmt))
    write_hour(path, format="mcap", mcap_compression="lz4")
    return path


def reference_log(cache: Path, fmt: str) -> Path:
    """60 s of the same layout for the per-message reference (written once)."""
    base = "mcap" if fmt == "mcap-lz4" else fmt
    path = cache / f"ref_60s_500Hz_{base}{ {'mcap': '.mcap', 'ros1': '.bag'}.get(base, '')}"
    if path.exists():
        return path
    import numpy as np

    from dsreplay.writers import TopicData, write_log

    n = 30_000
    rng = np.random.default_rng(0)
    t = 1_700_000_000.0 + np.arange(n) / 500.0
    write_log(path, [
        TopicData(POSE, "geometry_msgs/msg/PoseStamped", t,
                  {"position": np.cumsum(rng.normal(scale=1e-4, size=(n, 3)), axis=0)},
                  "lwr_base"),
        TopicData(WRENCH, "geometry_msgs/msg/WrenchStamped", t,
                  {"force": rng.normal(size=(n, 3)), "torque": rng.normal(size=(n, 3))},
                  "lwr_base"),
    ], format=base)  # type: ignore[arg-type]
    return path


def one(path: Path, decoder: str, container: str) -> dict[str, Any]:
    """Read both topics in this process: wall, CPU, messages, decoder used."""
    from dsreplay.readers import ReadRequest, open_log

    w0, c0 = time.perf_counter(), time.process_time()
    with open_log(path, container=container) as log:  # type: ignore[arg-type]
        w1 = time.perf_counter()
        out = log.read_many([ReadRequest(POSE, decoder=decoder),  # type: ignore[arg-type]
                             ReadRequest(WRENCH, decoder=decoder)])  # type: ignore[arg-type]
        source = type(log._source).__name__
    return {"wall_s": time.perf_counter() - w0, "open_s": w1 - w0,
            "cpu_s": time.process_time() - c0, "messages": sum(s.n for s in out),
            "decoders": sorted({s.stats.decoder for s in out}), "source": source}


def cli_environment() -> None:
    """This process as ``dsreplay fit`` runs (:func:`dsreplay.cli.main.main`): no cyclic
    garbage collector, glibc's heap thresholds and single arena of a fit (OpenBLAS' single
    thread and numpy without transparent huge pages are set by :func:`run` in the
    environment, before numpy is imported, as :mod:`dsreplay.cli` sets them)."""
    import gc

    from dsreplay.fitting.fleet import FIT_MMAP_THRESHOLD, FIT_TRIM_THRESHOLD, malloc_thresholds

    gc.disable()
    malloc_thresholds(FIT_MMAP_THRESHOLD, FIT_TRIM_THRESHOLD, arenas=1)


def prewarm() -> None:
    """The stream stage's compiled kernels loaded (numba started), as the fit's first
    warm-up step does (:data:`dsreplay.fitting.warmup.STAGE_WARMERS`)."""
    from dsreplay.fitting.warmup import _stage_warmers

    _stage_warmers("read")


class _StopError(Exception):
    """Raised by the progress callback where the fit's read stage is over."""


def one_fit(path: Path) -> dict[str, Any]:
    """The read stage of ``dsreplay fit`` (the options bench_fit uses) in this process: wall,
    CPU of the process and of the main thread, from the call to the velocity stage."""
    from dsreplay.fitting import fit

    got: dict[str, Any] = {}

    def progress(stage: str, _frac: float) -> None:
        if stage == "velocity":
            got.update(wall_s=time.perf_counter() - w0, cpu_s=time.process_time() - c0,
                       main_cpu_s=time.thread_time() - m0)
            raise _StopError

    w0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
    with contextlib.suppress(_StopError):
        fit(path, sets={"adaptation": {"epsilon": 0.1}}, progress=progress, warm=True)
    return {**got, "messages": 0, "open_s": 0.0, "decoders": [], "source": "fit"}


def run(path: Path, decoder: str = "auto", container: str = "bulk",
        fit_stage: bool = False, warm: bool = False) -> dict[str, Any]:
    """:func:`one` (or :func:`one_fit`, after :func:`prewarm` with ``warm``) in a
    subprocess, with its peak RSS [MB]."""
    cmd = [sys.executable, __file__, "--one", str(path), "--decoder", decoder,
           "--container", container, *(["--fit"] if fit_stage else []),
           *(["--prewarm"] if warm else [])]
    env = dict(os.environ)
    if fit_stage:  # as the command line sets them (dsreplay/cli/__init__.py)
        env.setdefault("OPENBLAS_NUM_THREADS", "1")
        env.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
    child = run_child(cmd, capture_stdout=True, env=env)  # the child's own peak (_child.py)
    if child.returncode:
        raise SystemExit(f"{path}: the read failed:\n{child.stderr[-2000:]}")
    r: dict[str, Any] = json.loads(child.stdout.strip().splitlines()[-1])
    r["peak_mb"] = child.peak_mb
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--format", action="append",
                    choices=[*FORMATS, "mcap-lz4"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp"))
                    / "dsreplay-bench")
    ap.add_argument("--no-reference", action="store_true",
                    help="skip the per-message reference on 60 s")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument("--fit", action="store_true",
                    help="time the read stage inside dsreplay fit (see the module's text)")
    ap.add_argument("--prewarm", action="store_true",
                    help="with --fit: the stream kernels (numba) loaded before the timing")
    ap.add_argument("--one", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--decoder", default="auto", help=argparse.SUPPRESS)
    ap.add_argument("--container", default="bulk", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        if args.fit:
            cli_environment()
            if args.prewarm:
                prewarm()
        print(json.dumps(one_fit(args.one) if args.fit
                         else one(args.one, args.decoder, args.container)))
        return
    formats = args.format or list(FORMATS)
    args.cache.mkdir(parents=True, exist_ok=True)
    if args.fit:
        fit_stage(args, formats)
        return
    results: dict[str, Any] = {"cpus": os.cpu_count(), "target_s": TARGET_S}
    print(f"read pose + wrench of 1 h at 500 Hz (3.6M messages); target {TARGET_S} s wall")
    for fmt in formats:
        path = ensure(args.cache, fmt)
        load0 = os.getloadavg()[0]
        runs = [run(path) for _ in range(max(1, args.repeat))]
        best = min(runs, key=lambda r: r["wall_s"])
        cpu = min(r["cpu_s"] for r in runs)
        r: dict[str, Any] = {
            "path": str(path), "messages": best["messages"], "wall_s": best["wall_s"],
            "open_s": best["open_s"], "cpu_s": cpu, "peak_mb": max(x["peak_mb"] for x in runs),
            "source": best["source"], "decoders": best["decoders"], "load": load0,
        }
        base = BASELINE_CPU_S.get(fmt)
        verdict = "OK" if best["wall_s"] <= TARGET_S else "over"
        line = (f"{fmt:>12}: {best['wall_s']:.2f} s wall ({verdict} vs {TARGET_S}), "
                f"{cpu:.2f} s CPU, open {best['open_s']:.2f} s, peak "
                f"{r['peak_mb']:.0f} MB, {best['messages'] / best['wall_s'] / 1e6:.1f} M msg/s"
                f" [{best['source']}]")
        if base:
            r["cpu_ratio_vs_baseline"] = base / cpu
            line += f" | x{base / cpu:.1f} CPU vs baseline {base:.2f} s"
        if not args.no_reference:
            small = reference_log(args.cache, fmt)
            ref = run(small, "reference", "reference")
            r["reference_msgs_per_s"] = ref["messages"] / ref["wall_s"]
            r["speedup_vs_reference"] = (best["messages"] / best["wall_s"]) / (
                ref["messages"] / ref["wall_s"])
            line += (f" | reference {r['reference_msgs_per_s'] / 1e3:.0f} k msg/s, "
                     f"x{r['speedup_vs_reference']:.0f}")
        results[fmt] = r
        print(line + f" (load {load0:.1f})", flush=True)
    print(f"(load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; "
          f"this process peak {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} "
          "MB)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


def fit_stage(args: argparse.Namespace, formats: list[str]) -> None:
    """``--fit``: the read stage inside the fit, per format (medians of ``--repeat``)."""
    results: dict[str, Any] = {"cpus": os.cpu_count(), "target_s": FIT_TARGET_S}
    print(f"the read stage of dsreplay fit on 1 h at 500 Hz; target {FIT_TARGET_S} s wall"
          + (" (numba and the stream kernels loaded before)" if args.prewarm else ""))
    for fmt in formats:
        path = ensure(args.cache, fmt)
        load0 = os.getloadavg()[0]
        runs = [run(path, fit_stage=True, warm=args.prewarm)
                for _ in range(max(1, args.repeat))]
        med = {k: sorted(r[k] for r in runs)[len(runs) // 2]
               for k in ("wall_s", "cpu_s", "main_cpu_s")}
        r = {**med, "min_wall_s": min(x["wall_s"] for x in runs), "load": load0,
             "peak_mb": max(x["peak_mb"] for x in runs)}
        verdict = "OK" if med["wall_s"] <= FIT_TARGET_S else "over"
        print(f"{fmt:>12}: {med['wall_s']:.2f} s wall ({verdict} vs {FIT_TARGET_S}; best "
              f"{r['min_wall_s']:.2f}), {med['cpu_s']:.2f} s CPU, main thread "
              f"{med['main_cpu_s']:.2f} s CPU, peak {r['peak_mb']:.0f} MB (medians of "
              f"{len(runs)}, load {load0:.1f})", flush=True)
        results[fmt] = r
    print(f"(load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
