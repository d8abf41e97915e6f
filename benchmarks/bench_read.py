"""Read speed: an hour of 500 Hz pose + wrench (3.6M messages) through dsreplay's readers.

    .venv/bin/python benchmarks/bench_read.py                 # mcap (zstd) and ros2-mcap
    .venv/bin/python benchmarks/bench_read.py --format mcap-lz4 --format ros1
    .venv/bin/python benchmarks/bench_read.py --format mcap --hours 0.25 --repeat 5

Writes the logs once with :func:`dsreplay.writers.write_log` into ``--cache`` (reused on
later runs), then times ``open_log`` + ``Log.read_many`` of both topics (bulk numpy decoding).
The reference is the per-message path, timed on a 60 s log of the same layout: dsreplay's
``decoder="reference"`` (rosbags deserialization + field extraction) and a bare rosbags
``AnyReader`` loop (deserialize + read 7/6 floats). Prints wall and CPU seconds, messages
per second and the speed-up; the target is well under 2 s for the hour.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from dsreplay.readers import ReadRequest, open_log  # noqa: E402
from dsreplay.writers import TopicData, write_log  # noqa: E402

POSE, WRENCH = "/lwr/ee_pose", "/lwr/ft_sensor"


def topics(seconds: float, rate: float) -> list[TopicData]:
    """Pose and wrench at ``rate`` for ``seconds`` (a slow random walk, noisy forces)."""
    n = round(seconds * rate)
    rng = np.random.default_rng(0)
    t = 1_700_000_000.0 + np.arange(n) / rate
    pos = np.cumsum(rng.normal(scale=1e-4, size=(n, 3)), axis=0)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return [
        TopicData(POSE, "geometry_msgs/msg/PoseStamped", t,
                  {"position": pos, "orientation": quat}, "lwr_base"),
        TopicData(WRENCH, "geometry_msgs/msg/WrenchStamped", t + 1e-4,
                  {"force": rng.normal(size=(n, 3)), "torque": rng.normal(size=(n, 3))},
                  "ft_sensor"),
    ]


def ensure(path: Path, fmt: str, seconds: float, rate: float) -> float | None:
    """Write the log unless cached; returns the write time (None if cached)."""
    if path.exists():
        return None
    t0 = time.perf_counter()
    comp = "lz4" if fmt == "mcap-lz4" else "zstd"
    write_log(path, topics(seconds, rate), format="mcap" if fmt == "mcap-lz4" else fmt,  # type: ignore[arg-type]
              mcap_compression=comp)
    return time.perf_counter() - t0


def size_of(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*")) if path.is_dir() else path.stat().st_size


def time_read(path: Path, decoder: str = "auto") -> tuple[float, float, int]:
    """(wall, cpu, messages) of open_log + read_many(pose, wrench)."""
    w0, c0 = time.perf_counter(), time.process_time()
    with open_log(path) as log:
        out = log.read_many([ReadRequest(POSE, decoder=decoder),  # type: ignore[arg-type]
                             ReadRequest(WRENCH, decoder=decoder)])  # type: ignore[arg-type]
    return time.perf_counter() - w0, time.process_time() - c0, sum(s.n for s in out)


def time_rosbags(path: Path) -> tuple[float, int]:
    """Bare rosbags: AnyReader, deserialize each message, take its floats."""
    from rosbags.highlevel import AnyReader

    w0 = time.perf_counter()
    n = 0
    acc = 0.0
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic in (POSE, WRENCH)]
        for conn, _t, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == POSE:
                p = msg.pose.position
                acc += p.x + p.y + p.z + msg.pose.orientation.w
            else:
                acc += msg.wrench.force.x + msg.wrench.torque.z
            n += 1
    return time.perf_counter() - w0, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--format", action="append", choices=["mcap", "mcap-lz4", "ros2-mcap",
                                                          "ros1", "ros2-sqlite3"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp"))
                    / "dsreplay-bench")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args()
    formats = args.format or ["mcap", "ros2-mcap"]
    args.cache.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"hours": args.hours, "rate": args.rate,
                               "cpus": os.cpu_count(), "load": os.getloadavg()[0]}
    for fmt in formats:
        suffix = {"mcap": ".mcap", "mcap-lz4": ".mcap", "ros1": ".bag"}.get(fmt, "")
        big = args.cache / f"hour_{args.hours:g}h_{args.rate:g}Hz_{fmt}{suffix}"
        small = args.cache / f"ref_60s_{args.rate:g}Hz_{fmt}{suffix}"
        wrote = ensure(big, fmt, args.hours * 3600, args.rate)
        ensure(small, fmt, 60.0, args.rate)
        runs = [time_read(big) for _ in range(args.repeat)]
        wall = min(r[0] for r in runs)
        cpu = min(r[1] for r in runs)
        n = runs[0][2]
        ref_wall, _ref_cpu, ref_n = min(time_read(small, "reference") for _ in range(2))
        rb_wall, rb_n = time_rosbags(small) if fmt != "ros2-sqlite3" else (float("nan"), 0)
        bulk_rate = n / wall
        ref_rate = ref_n / ref_wall
        rb_rate = rb_n / rb_wall if rb_n else float("nan")
        r = {
            "file_mb": size_of(big) / 1e6, "messages": n,
            "write_s": wrote, "write_msgs_per_s": n / wrote if wrote else None,
            "read_wall_s": wall, "read_cpu_s": cpu, "read_msgs_per_s": bulk_rate,
            "reference_msgs_per_s": ref_rate, "rosbags_loop_msgs_per_s": rb_rate,
            "speedup_vs_reference": bulk_rate / ref_rate,
            "speedup_vs_rosbags_loop": bulk_rate / rb_rate if rb_n else None,
        }
        results[fmt] = r
        print(f"{fmt:>12}: {n:,} msgs, {r['file_mb']:.0f} MB -- read {wall:.2f} s wall "
              f"({cpu:.2f} s CPU), {bulk_rate / 1e6:.2f} M msg/s | reference "
              f"{ref_rate / 1e3:.0f} k msg/s, rosbags loop {rb_rate / 1e3:.0f} k msg/s | "
              f"x{bulk_rate / ref_rate:.0f} vs reference"
              + (f" | written in {wrote:.1f} s" if wrote else ""))
    print(f"(load average {results['load']:.1f} on {results['cpus']} CPUs)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
