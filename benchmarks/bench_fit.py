"""``dsreplay fit`` on a 1-hour 500 Hz ROS 2 log (pose + wrench, 3.6M messages).

Issue 3's target: the hand-written pipeline (rosbags deserialising each message, filterpy's
per-sample loop, the law stepped in numpy) takes about 150 s here (40 s reading, 90 s
filtering, 20 s replaying); dsreplay must do the same job in at most 5 s (30x), aiming at 2 s,
with peak memory under 2 GB. The baseline is measured on slices and extrapolated.

    .venv/bin/python benchmarks/bench_fit.py [--cache /tmp/dsreplay-bench]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_replay import hour_log  # noqa: E402

from dsreplay.writers import TopicData, write_log  # noqa: E402

POSE, WRENCH = "/lwr/ee_pose", "/lwr/ft_sensor"


def ensure_log(cache: Path) -> Path:
    path = cache / "fit_hour_500Hz_ros2-mcap"
    if path.exists():
        return path
    s = hour_log()
    t = 1_700_000_000.0 + s.t
    write_log(path, [
        TopicData(POSE, "geometry_msgs/msg/PoseStamped", t, {"position": s.position},
                  "lwr_base"),
        TopicData(WRENCH, "geometry_msgs/msg/WrenchStamped", t,
                  {"force": s.wrench[:, :3], "torque": s.wrench[:, 3:]}, "lwr_base"),
    ], format="ros2-mcap")
    return path


def child(path: str) -> None:
    """Run in a fresh process: time the stages of fit and report the peak RSS."""
    from dsreplay.fitting import fit

    fit(path, sets={"adaptation": {"epsilon": 0.1}})  # warm the numba caches
    t0 = time.perf_counter()
    fr = fit(path, sets={"adaptation": {"epsilon": 0.1}})
    total = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"total": total, "timings": fr.timings, "peak_mb": peak,
                      "segments": len(fr.analysis.segments), "samples": fr.streams.n}))


def baseline(path: Path) -> dict[str, float]:
    """The hand-written pipeline on slices, extrapolated to the hour."""
    from filterpy.common import Q_discrete_white_noise
    from filterpy.kalman import KalmanFilter, rts_smoother
    from rosbags.highlevel import AnyReader

    from dsreplay.adaptation import Hyperparameters, replay
    from dsreplay.ds import make_task

    n_total = 3_600_000
    t0 = time.perf_counter()
    n = 0
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            _ = msg.header.stamp
            n += 1
            if n >= 100_000:
                break
    read = (time.perf_counter() - t0) * n_total / n
    m = 20_000
    z = np.cumsum(np.random.default_rng(0).normal(size=m)) * 1e-4
    t0 = time.perf_counter()
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.array([[1, 0.002], [0, 1]])
    kf.H = np.array([[1.0, 0]])
    kf.R *= 2.5e-7
    kf.Q = Q_discrete_white_noise(2, 0.002, 2.25)
    mu, cov, _, _ = kf.batch_filter(z)
    rts_smoother(mu, cov, [kf.F] * m, [kf.Q] * m)
    filt = (time.perf_counter() - t0) * 1_800_000 * 3 / m
    s = hour_log(seconds=120.0)
    t0 = time.perf_counter()
    r = replay(make_task("polishing"), s, Hyperparameters(), engine="reference")
    rep = (time.perf_counter() - t0) * 72_000 / r.t.size
    return {"read": read, "filter": filt, "replay": rep, "total": read + filt + rep}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache", type=Path, default=Path("/tmp/dsreplay-bench"))
    ap.add_argument("--child")
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return
    args.cache.mkdir(parents=True, exist_ok=True)
    path = ensure_log(args.cache)
    out = subprocess.run([sys.executable, __file__, "--child", str(path)], check=True,
                         capture_output=True, text=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    tm = res["timings"]
    job = tm["read"] + tm["velocity"] + tm["replay"]
    base = baseline(path)
    print(f"log: {path.name}, {res['samples']:,} pose samples (+ as many wrench), "
          f"{res['segments']} interaction segments")
    print(f"dsreplay fit: read {tm['read']:.2f} s, velocity {tm['velocity']:.2f} s, replay "
          f"{tm['replay']:.2f} s -> the same job in {job:.2f} s (target <= 5 s: "
          f"{'OK' if job <= 5 else 'MISSED'}; aim 2 s); with the analysis "
          f"({tm['analysis']:.2f} s) {res['total']:.2f} s")
    print(f"peak memory: {res['peak_mb']:.0f} MB (target < 2048 MB: "
          f"{'OK' if res['peak_mb'] < 2048 else 'MISSED'})")
    print(f"hand-written pipeline (extrapolated): read {base['read']:.0f} s, filterpy "
          f"{base['filter']:.0f} s, numpy law {base['replay']:.0f} s = {base['total']:.0f} s "
          f"(stated baseline ~150 s) -> speed-up {base['total'] / job:.0f}x "
          f"({150 / job:.0f}x against the stated 150 s)")


if __name__ == "__main__":
    main()
