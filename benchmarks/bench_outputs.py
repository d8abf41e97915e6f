"""Outputs speed: every output of ``dsreplay fit`` on the cached 1-hour 500 Hz log; the rerun
recording and the HTML report of a synthetic hour alone; a sweep.

Targets: all outputs of the 1 h fit (results.json, streams.parquet, theta.parquet,
recording.rrd, report.html: what ``write_results``, ``write_views`` and ``finish_results``
do for ``dsreplay fit``) <= 0.6 s wall (issue 10 item 3, its fifth round; 0.8 in its third,
5.1 s before the issue, quiet machine), the recording <= 100 MB per hour; recording.rrd of
a synthetic hour <= 3 s and report.html a few MB (issue 5); a 100-configuration sweep of a
10-minute log <= 60 s.

``outputs`` fits the cached log of ``bench_fit.py`` (/tmp/dsreplay-bench/fit_hour_500Hz_mcap
.mcap, written there if missing; ``--set adaptation.epsilon=0.1`` as bench_fit runs it) once,
untimed, then writes its outputs three times, each into a fresh folder, as the CLI does; it
prints the best and median wall time, the CPU time of the process (``time.process_time``: all
threads) and the load average beside them (the outputs use threads: on a loaded 2-core machine
the wall time is the CPU time the others leave), then each step alone, one after another.

    .venv/bin/python benchmarks/bench_outputs.py [outputs] [recording] [html] [sweep]
        [--cache /tmp/dsreplay-bench] [--sink pipe|stream] [--paths fast|reference]

``--sink stream``: the recording through rerun's in-memory binary stream, as before the
pipe sink (``dsreplay.outputs.rerun_rec.SINK``), to time both in the same minute.
``--paths reference``: the outputs' reference paths, which their fast paths are tested equal
to: rerun's own column constructors (``rerun_rec.COLUMNS = "rerun"``), the desired
velocity by ``Task.velocity`` at every sample (``html_report.DESIRED = "task"``) and the
page's numbers by Python's ``%g`` (``html_report.NUMBERS = "python"``).
"""

from __future__ import annotations

import os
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

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: Issue 10 item 3 (its fifth round: the fit's ``outputs`` stage <= 0.6 s): all outputs of
#: the 1 h fit, wall [s]; and what they took before the issue.
OUTPUTS_TARGET_S = 0.6
OUTPUTS_BEFORE_S = 5.12
#: Recording size per hour of log [MB].
RECORDING_MB_PER_HOUR = 100.0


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


def _timed(fn: Any) -> tuple[float, float, Any]:
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w, time.process_time() - c, out


def bench_fit_outputs(cache: Path) -> None:
    from bench_fit import ensure_log

    from dsreplay.fitting import fit
    from dsreplay.outputs import results as res
    from dsreplay.outputs.html_report import desired_velocity, write_html_report
    from dsreplay.outputs.rerun_rec import start_recording

    log = ensure_log(cache, "mcap")
    t0 = time.perf_counter()
    fr = fit(log, sets={"adaptation": {"epsilon": 0.1}})
    print(f"fitted {log} ({fr.streams.n:,} samples, {fr.replay.t.size:,} updates, "
          f"{len(fr.analysis.segments)} segments) in {time.perf_counter() - t0:.1f} s, "
          "untimed")
    import pyarrow.parquet  # noqa: F401  (imported while the log is read in the CLI)
    import rerun  # noqa: F401

    hours = fr.streams.duration / 3600.0
    walls, cpus, loads = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(3):
            out = Path(tmp) / f"run{i}"
            out.mkdir()
            loads.append(os.getloadavg()[0])

            def all_outputs(out: Path = out) -> None:
                start = time.perf_counter()
                res.write_results(fr, out, json_file=False)
                res.write_views(fr, out)
                res.finish_results(fr, out, start)

            wall, cpu, _ = _timed(all_outputs)
            walls.append(wall)
            cpus.append(cpu)
        sizes = {p.name: p.stat().st_size / 1e6 for p in out.iterdir()}
        # each step alone, in one thread after another (what the threads overlap)
        step = Path(tmp) / "steps"
        step.mkdir()
        steps: list[tuple[str, float, float]] = []

        def add(name: str, fn: Any) -> Any:
            wall, cpu, res = _timed(fn)
            steps.append((name, wall, cpu))
            return res

        tables = add("float32 check (stored tables)", lambda: res.stored_tables(fr))
        for name, (cols, meta) in tables.items():
            add(f"{name}.parquet write", lambda c=cols, m=meta, n=name:
                res.write_stored(c, step / f"{n}.parquet", m))
        from dsreplay.outputs.folder import views_from_tables

        src = add("views' source (rounded as stored)", lambda: views_from_tables(
            fr, {k: c for k, (c, _) in tables.items()}, tables["streams"][1]))
        args = (src.task, src.streams, src.replay, src.analysis, src.results)
        xd = add("desired velocity", lambda: desired_velocity(src.task, src.streams,
                                                              src.replay))
        pending = add("recording: rows sent", lambda: start_recording(
            *args, step / "recording.rrd", xdot_d=xd))
        add("recording: rerun encodes, file written", pending.result)
        add("report.html", lambda: write_html_report(*args, step / "report.html", xdot_d=xd))
        add("results.json", lambda: res.write_text_atomic(step / "results.json",
                                                        res.results_json(fr.results)))
    best, med = min(walls), float(np.median(walls))
    ok = "OK" if best <= OUTPUTS_TARGET_S else "MISSED"
    rec_mb = sizes.get("recording.rrd", 0.0)
    print(f"all outputs of the 1 h fit: best {best:.2f} s wall, median {med:.2f} s "
          f"(runs {', '.join(f'{w:.2f}' for w in walls)}; CPU {', '.join(f'{c:.2f}' for c in cpus)}"
          f" s; load average {', '.join(f'{x:.1f}' for x in loads)} on {os.cpu_count()} cores)")
    print(f"  target <= {OUTPUTS_TARGET_S:.1f} s: {ok} (ratio {best / OUTPUTS_TARGET_S:.2f}); "
          f"{OUTPUTS_BEFORE_S / best:.1f}x faster than before issue 10 ({OUTPUTS_BEFORE_S} s)")
    size_ok = "OK" if rec_mb / hours <= RECORDING_MB_PER_HOUR else "MISSED"
    print("  files: " + ", ".join(f"{k} {v:.1f} MB" for k, v in sorted(sizes.items()))
          + f"; recording {rec_mb / hours:.0f} MB per hour (target <= "
          f"{RECORDING_MB_PER_HOUR:.0f}: {size_ok})")
    print("  each step alone (wall / CPU [s]):")
    for name, wall, cpu in steps:
        print(f"    {name:<40} {wall:5.2f} / {cpu:5.2f}")
    print(f"    {'sum':<40} {sum(s[1] for s in steps):5.2f} / {sum(s[2] for s in steps):5.2f}")


def main(argv: list[str]) -> None:
    cache = Path("/tmp/dsreplay-bench")
    if "--cache" in argv:
        i = argv.index("--cache")
        cache = Path(argv[i + 1])
        argv = argv[:i] + argv[i + 2:]
    if "--sink" in argv:  # the recording's sink (rerun_rec.SINK): pipe, or stream (before)
        i = argv.index("--sink")
        from dsreplay.outputs import rerun_rec

        rerun_rec.SINK = argv[i + 1]
        argv = argv[:i] + argv[i + 2:]
    if "--paths" in argv:  # fast (default) or reference: the paths the fast ones equal
        i = argv.index("--paths")
        if argv[i + 1] == "reference":
            from dsreplay.outputs import html_report, rerun_rec

            rerun_rec.COLUMNS = "rerun"
            html_report.DESIRED = "task"
            html_report.NUMBERS = "python"
        argv = argv[:i] + argv[i + 2:]
    which = argv or ["outputs", "recording", "html", "sweep"]
    if "outputs" in which:
        bench_fit_outputs(cache)
    if "recording" in which:
        bench_recording()
    if "html" in which:
        bench_html()
    if "sweep" in which:
        bench_sweep()


if __name__ == "__main__":
    main(sys.argv[1:])
