"""``dsreplay fit`` end to end, as a user runs it, on 1 hour of 500 Hz pose + wrench (3.6M
messages) in every format, against the hand-written pipeline measured in the same run.

Issue 10's targets (quiet machine): the command with all outputs (results.json, the Parquet
tables, recording.rrd, report.html) <= 3 s in MCAP / ROS 2 mcap and <= 4 s in ROS 1 /
sqlite3, >= 50x the hand-written pipeline, peak RSS < 1.5 GB, recording <= 100 MB.

Each fit is a subprocess (``python -m dsreplay fit LOG --out DIR``) timed from outside (wall
clock, CPU, and the peak RSS of the child's own memory, ``_child.run_child``: not ``wait4``'s
ru_maxrss, which carries this process's high-water mark into its children); the stage breakdown
comes from the ``timing_s`` of the results.json it writes (startup = the interpreter and the
command's imports until the fit begins, read = the log opened and its streams loaded, prepare =
the streams validated, velocity, replay, analysis with the diagnostics, outputs; total = the
process's age when results.json is written; "untimed" is total minus the stages). One warm-up
fit on the 1-minute sample fills numba's cache first; ``dsreplay --help`` is timed too (best of
three, issue 10's target 0.3 s). The hand-written pipeline (rosbags deserialising each message,
filterpy's per-sample Kalman filter + RTS smoother, the law stepped in numpy) is timed on
slices of the same log in this run and extrapolated to the hour; the ratio compares CPU seconds
(the child's user + system time against the baseline's), which a loaded machine disturbs far
less than wall time; the wall times are printed too.

    .venv/bin/python benchmarks/bench_fit.py [--format mcap --format ros1 ...]
        [--cache /tmp/dsreplay-bench] [--no-baseline] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _child import first_touch_ms_per_mb, run_child  # noqa: E402

POSE, WRENCH = "/lwr/ee_pose", "/lwr/ft_sensor"
FORMATS = ("mcap", "ros2-mcap", "ros2-sqlite3", "ros1")
TARGET_S = {"mcap": 3.0, "ros2-mcap": 3.0, "ros2-sqlite3": 4.0, "ros1": 4.0}
SETS = ["--set", "adaptation.epsilon=0.1"]


def log_path(cache: Path, fmt: str) -> Path:
    return cache / f"fit_hour_500Hz_{fmt}{ {'mcap': '.mcap', 'ros1': '.bag'}.get(fmt, '')}"


def ensure_log(cache: Path, fmt: str) -> Path:
    """The hour log of ``fmt``, written once (bench_replay's ellipse, a push every minute)."""
    path = log_path(cache, fmt)
    if not path.exists():
        write_hour(path, format=fmt)
    return path


def write_hour(path: Path, **write_options: Any) -> None:
    """bench_replay's hour (pose + wrench at 500 Hz) written to ``path`` (``write_log``'s
    options: ``format``, ``mcap_compression``, ...)."""
    from bench_replay import hour_log

    from dsreplay.writers import TopicData, write_log

    s = hour_log()
    t = 1_700_000_000.0 + s.t
    write_log(path, [
        TopicData(POSE, "geometry_msgs/msg/PoseStamped", t, {"position": s.position},
                  "lwr_base"),
        TopicData(WRENCH, "geometry_msgs/msg/WrenchStamped", t,
                  {"force": s.wrench[:, :3], "torque": s.wrench[:, 3:]}, "lwr_base"),
    ], **write_options)


def run_fit(log: Path, out: Path, extra: list[str] | None = None) -> dict[str, Any]:
    """``dsreplay fit`` in a subprocess: wall, peak RSS [MB], timing_s, output sizes [MB]."""
    cmd = [sys.executable, "-m", "dsreplay", "fit", str(log), "--out", str(out), "-q",
           *SETS, *(extra or [])]
    child = run_child(cmd, cwd=ROOT)
    if child.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed ({child.returncode}): {child.stderr[-600:]}")
    res = json.loads((out / "results.json").read_text())
    sizes = {p.name: p.stat().st_size / 1e6 for p in out.iterdir() if p.is_file()}
    return {"wall": child.wall, "cpu": child.cpu, "peak_mb": child.peak_mb,
            "peak_source": child.peak_source, "timing": res["timing_s"],
            "segments": len(res["segments"]), "sizes_mb": sizes}


def run_fits(log: Path, out: Path, repeat: int) -> dict[str, Any]:
    """``repeat`` runs of :func:`run_fit` (each into a fresh folder): the run of median wall
    time, with every run's wall and CPU (``walls``, ``cpus``). One run's wall time swings by
    up to a second on this VM; the median is what a user waits for."""
    runs = [run_fit(log, out.with_name(f"{out.name}-{i}")) for i in range(max(1, repeat))]
    runs.sort(key=lambda r: r["wall"])
    mid = dict(runs[(len(runs) - 1) // 2])
    mid["walls"] = [r["wall"] for r in runs]
    mid["cpus"] = sorted(r["cpu"] for r in runs)
    return mid


def _spread(r: dict[str, Any], key: str) -> str:
    values = r.get(key + "s") or [r[key]]
    return f" ({min(values):.2f}-{max(values):.2f} in {len(values)} runs)" if len(values) > 1 \
        else ""


def baseline(path: Path, fmt: str) -> dict[str, float]:
    """The hand-written pipeline on slices of the hour, extrapolated to it (CPU seconds of
    this process: on a shared machine more stable than wall time; it is single-threaded)."""
    from bench_replay import hour_log
    from filterpy.common import Q_discrete_white_noise
    from filterpy.kalman import KalmanFilter, rts_smoother
    from rosbags.highlevel import AnyReader

    from dsreplay.adaptation import Hyperparameters, replay
    from dsreplay.ds import make_task

    n_total = 3_600_000
    t0 = time.process_time()
    n = 0
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            _ = msg.header.stamp
            n += 1
            if n >= 100_000:
                break
    read = (time.process_time() - t0) * n_total / n
    m = 20_000
    z = np.cumsum(np.random.default_rng(0).normal(size=m)) * 1e-4
    t0 = time.process_time()
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.array([[1, 0.002], [0, 1]])
    kf.H = np.array([[1.0, 0]])
    kf.R *= 2.5e-7
    kf.Q = Q_discrete_white_noise(2, 0.002, 2.25)
    mu, cov, _, _ = kf.batch_filter(z)
    rts_smoother(mu, cov, [kf.F] * m, [kf.Q] * m)
    filt = (time.process_time() - t0) * 1_800_000 * 3 / m
    s = hour_log(seconds=120.0)
    t0 = time.process_time()
    r = replay(make_task("polishing"), s, Hyperparameters(epsilon=0.1), engine="reference")
    rep = (time.process_time() - t0) * 72_000 / r.t.size
    return {"read": read, "filter": filt, "replay": rep, "total": read + filt + rep}


STAGES = ("startup", "read", "prepare", "velocity", "replay", "analysis", "outputs")


def stage_line(tm: dict[str, float]) -> str:
    """The stages of ``timing_s``, their sum's gap to the total, and velocity + replay."""
    parts = [f"{k} {tm[k]:.2f}" for k in (*STAGES, "total") if k in tm]
    untimed = tm.get("total", 0.0) - sum(float(tm.get(k, 0.0)) for k in STAGES)
    vr = float(tm.get("velocity", 0.0)) + float(tm.get("replay", 0.0))
    return ", ".join(parts) + f" (untimed {untimed:.2f}; velocity + replay {vr:.2f}, <= 0.6: " \
        f"{_ok(vr <= 0.6)})"


def help_wall(repeat: int = 3) -> float:
    """Best wall time of ``python -m dsreplay --help`` [s]."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "dsreplay", "--help"], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        best = min(best, time.perf_counter() - t0)
    return best


def _ok(flag: bool) -> str:
    return "OK" if flag else "MISSED"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--format", action="append", choices=FORMATS)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/dsreplay-bench"))
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs per log; the run of median wall time is reported (default 3)")
    args = ap.parse_args()
    formats = args.format or list(FORMATS)
    args.cache.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()[0]
    touch0 = first_touch_ms_per_mb()
    report: dict[str, Any] = {"cpus": os.cpu_count(), "load_start": load0,
                              "first_touch_ms_per_mb_start": touch0}
    with tempfile.TemporaryDirectory(prefix="bench_fit_") as tmp:
        small = run_fit(ROOT / "datasets" / "polishing.mcap", Path(tmp) / "warm")  # numba cache
        small = run_fits(ROOT / "datasets" / "polishing.mcap", Path(tmp) / "small",
                         args.repeat)
        tm = small["timing"]
        hw = help_wall()
        print(f"dsreplay --help: {hw:.2f} s wall (target <= 0.3 s: {_ok(hw <= 0.3)})")
        print(f"1-minute sample (datasets/polishing.mcap): {small['wall']:.2f} s wall"
              f"{_spread(small, 'wall')}, {small['cpu']:.2f} s CPU (target <= 1.5 s: "
              f"{_ok(small['wall'] <= 1.5)}); "
              + stage_line(tm))
        report["sample"] = small
        report["help_s"] = hw
        for fmt in formats:
            path = ensure_log(args.cache, fmt)
            r = run_fits(path, Path(tmp) / fmt, args.repeat)
            base = None if args.no_baseline else baseline(path, fmt)
            r["baseline"] = base
            report[fmt] = r
            tm = r["timing"]
            rec = r["sizes_mb"].get("recording.rrd", float("nan"))
            print(f"{fmt:>12}: dsreplay fit {r['wall']:.2f} s wall{_spread(r, 'wall')}, "
                  f"{r['cpu']:.2f} s CPU{_spread(r, 'cpu')} "
                  f"(target <= {TARGET_S[fmt]:.0f} s: {_ok(r['wall'] <= TARGET_S[fmt])}), peak "
                  f"{r['peak_mb']:.0f} MB (< 1536: {_ok(r['peak_mb'] < 1536)}), "
                  f"{r['segments']} segments")
            print("              " + stage_line(tm)
                  + f"; recording {rec:.0f} MB (<= 100: {_ok(rec <= 100)}), streams.parquet "
                  f"{r['sizes_mb'].get('streams.parquet', 0):.0f} MB")
            if base is not None:
                ratio = base["total"] / r["cpu"]
                job = sum(float(tm.get(k, 0.0)) for k in ("read", "velocity", "replay"))
                print(f"              hand-written pipeline (same run, extrapolated, CPU): read "
                      f"{base['read']:.0f} s + filterpy {base['filter']:.0f} s + numpy law "
                      f"{base['replay']:.0f} s = {base['total']:.0f} s -> {ratio:.0f}x the CPU "
                      f"time of dsreplay fit (target >= 50x: {_ok(ratio >= 50)}); the same "
                      f"job (read + velocity + replay, wall) {job:.2f} s -> "
                      f"{base['total'] / job:.0f}x; wall against wall (the baseline is "
                      f"single-threaded: its CPU is its wall; the issue's own 6.4x was this) "
                      f"{base['total'] / r['wall']:.0f}x (target >= 50x: "
                      f"{_ok(base['total'] / r['wall'] >= 50)})")
            sys.stdout.flush()
    report["load_end"] = os.getloadavg()[0]
    report["first_touch_ms_per_mb_end"] = touch1 = first_touch_ms_per_mb()
    print(f"(load average {load0:.1f} at the start, {report['load_end']:.1f} at the end, on "
          f"{report['cpus']} CPUs; the targets are for a quiet machine; a fresh page's first "
          f"touch {touch0:.2f} ms/MB at the start, {touch1:.2f} at the end, 0.2-0.3 when the "
          "machine's memory is warm: _child.first_touch_ms_per_mb)")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
