"""Memory of ``dsreplay fit`` on long logs: 1, 2, 4 (and with ``--long``, 8) hours of 500 Hz
pose + wrench, every output written, as a user runs it (issue 10 item 5).

Targets: peak RSS < 1.5 GB for 1 h, and growing no faster than the decoded arrays, so that
8 h of 500 Hz fits on this 24 GB machine with room to spare. "Room" here means under half
the machine (< 12 GB): a second such fit, the page cache of the log and the user's other
programs still fit beside it.

The logs are bench_replay.hour_log's signal family (an ellipse at ~0.15 m/s with noise, the
human pressing 30 s of every 60 s; the same as bench_fit's hour), continued in time, written
once per length and format under ``--cache``/memory/ (never into the repository). They are
written piecewise (:data:`PIECE_S` of signal at a time straight into one MCAP writer or one ROS
1 bag writer), so the writer's own memory does not grow with the log. Each fit is a subprocess
``python -m dsreplay fit LOG --out DIR -q`` timed from outside: wall, CPU (user + system of the
child) and peak RSS (the child's own VmHWM, ``_child.run_child``; ``wait4``'s ru_maxrss would
carry this process's high-water mark, the logs it wrote, into the child). "Decoded arrays" is
the size of the streams the fit works on (t, position, orientation, wrench, velocity: float64
on the pose clock), measured on a one-minute piece loaded by ``load_streams`` and scaled to the
length; the ratio peak / decoded must not grow with the length (linear growth), and the growth
from the shortest to the longest log is printed as MB per hour.

    .venv/bin/python benchmarks/bench_memory.py [--hours 1 --hours 2 ...] [--long]
        [--format mcap --format ros1] [--cache /tmp/dsreplay-bench] [--timeline]
        [--json out.json]

Disk: MCAP 0.21 GB per hour (1+2+4+8 h: 3.2 GB), ROS 1 0.48 GB per hour (7.2 GB).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _child import run_child  # noqa: E402

POSE, WRENCH = "/lwr/ee_pose", "/lwr/ft_sensor"
RATE = 500.0
PIECE_S = 600.0
"""Seconds of signal generated and serialised at a time."""
T0 = 1_700_000_000.0
FORMATS = ("mcap", "ros1")
SUFFIX = {"mcap": ".mcap", "ros1": ".bag"}
TARGET_1H_MB = 1536.0
ROOM_MB = 12 * 1024.0
"""8 h "fits with room": under half of the machine's 24 GB."""
SETS = ["--set", "adaptation.epsilon=0.1"]


def piece(k: int, seconds: float = PIECE_S, rate: float = RATE, seed: int = 0
          ) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """Piece ``k`` of the long log: times [s since the epoch], position (n, 3), wrench (n, 6).

    bench_replay.hour_log's formulas at absolute time (so pieces join without a jump), noise
    drawn per piece."""
    n = round(seconds * rate)
    rng = np.random.default_rng([seed, k])
    t = (k * n + np.arange(n)) / rate
    s = 1.5 * t
    pos = np.stack([-0.45 + 0.12 * np.cos(s), 0.05 + 0.09 * np.sin(s), np.full_like(t, 0.1)], 1)
    pos += rng.normal(0, 2e-4, pos.shape)
    wrench = rng.normal(0, 0.3, (t.size, 6))
    wrench[(t % 60.0) < 30.0, 2] -= 20.0
    return T0 + t, pos, wrench


def pieces(hours: float) -> Iterator[tuple[Any, Any]]:
    """The log's pieces as (pose, wrench) TopicData."""
    from dsreplay.writers import TopicData

    for k in range(round(hours * 3600.0 / PIECE_S)):
        t, pos, wrench = piece(k)
        yield (TopicData(POSE, "geometry_msgs/msg/PoseStamped", t, {"position": pos},
                         "lwr_base"),
               TopicData(WRENCH, "geometry_msgs/msg/WrenchStamped", t,
                         {"force": wrench[:, :3], "torque": wrench[:, 3:]}, "lwr_base"))


def _store(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)


def write_mcap(path: Path, hours: float) -> None:
    """One MCAP file as ``write_log`` writes it (ros2 profile, CDR, zstd chunks of 1 MiB),
    fed piece by piece."""
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import CompressionType, Writer

    from dsreplay.writers.topics import payloads, times_ns

    store = _store(False)
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="dsreplay bench_memory (mcap writer)")
        chans: list[int] = []
        for topic, msgtype in ((POSE, "geometry_msgs/msg/PoseStamped"),
                               (WRENCH, "geometry_msgs/msg/WrenchStamped")):
            text, _ = store.generate_msgdef(msgtype, ros_version=2)
            sid = w.register_schema(msgtype, SchemaEncoding.ROS2, text.encode())
            chans.append(w.register_channel(topic, MessageEncoding.CDR, sid))
        seq = 0
        add = w.add_message
        for pose, wrench in pieces(hours):
            ns = times_ns(pose).tolist()
            a, b = payloads(pose, "cdr", store), payloads(wrench, "cdr", store)
            for i, t in enumerate(ns):  # interleaved in time, as a recorder writes
                add(channel_id=chans[0], log_time=t, data=a[i], publish_time=t,
                    sequence=seq + i)
                add(channel_id=chans[1], log_time=t, data=b[i], publish_time=t,
                    sequence=seq + i)
            seq += len(ns)
        w.finish()  # type: ignore[no-untyped-call]


def write_ros1(path: Path, hours: float) -> None:
    """One uncompressed ROS 1 bag written with rosbags, fed piece by piece (each piece's
    header seq starts again at 0)."""
    from rosbags.rosbag1 import Writer

    from dsreplay.writers.topics import payloads, times_ns

    store = _store(True)
    with Writer(path) as w:
        conns = [w.add_connection(POSE, "geometry_msgs/msg/PoseStamped", typestore=store),
                 w.add_connection(WRENCH, "geometry_msgs/msg/WrenchStamped", typestore=store)]
        write = w.write
        for pose, wrench in pieces(hours):
            ns = times_ns(pose, ros1=True).tolist()
            a, b = payloads(pose, "ros1", store), payloads(wrench, "ros1", store)
            for i, t in enumerate(ns):
                write(conns[0], t, a[i])
                write(conns[1], t, b[i])


def ensure_log(cache: Path, fmt: str, hours: float) -> Path:
    """The log of ``hours`` in ``fmt``, written once (to a temporary name, then renamed)."""
    folder = cache / "memory"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"long_{hours:g}h_500Hz{SUFFIX[fmt]}"
    if not path.exists():
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        t0 = time.perf_counter()
        try:
            (write_mcap if fmt == "mcap" else write_ros1)(tmp, hours)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        print(f"  wrote {path} ({path.stat().st_size / 1e9:.2f} GB) in "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
    return path


def decoded_bytes_per_sample(cache: Path) -> float:
    """Bytes per pose sample of the streams a fit works on: a one-minute piece written and
    loaded by ``load_streams``; t, position, orientation, wrench and the extras as loaded,
    plus the (N, 3) float64 velocity the velocity stage adds."""
    from dsreplay.streams.load import load_streams
    from dsreplay.writers import write_log

    path = cache / "memory" / "piece_1min.mcap"
    if not path.exists():
        pose, wrench = next(pieces(PIECE_S / 3600.0))
        n = int(60 * RATE)
        cut = [type(td)(td.topic, td.msgtype, td.t[:n],
                        {k: v[:n] for k, v in td.fields.items()}, td.frame_id)
               for td in (pose, wrench)]
        write_log(path, cut)
    streams, _ = load_streams(path, {"pose": POSE, "wrench": WRENCH})
    arrays = [streams.t, streams.position, streams.wrench, streams.orientation,
              *streams.extras.values()]
    total = sum(int(a.nbytes) for a in arrays if a is not None) + streams.n * 3 * 8
    return total / streams.n


def run_fit(log: Path, out: Path, timeline: bool = False) -> dict[str, Any]:
    """``dsreplay fit`` in a subprocess: wall [s], CPU [s], peak RSS [MB], timing_s; with
    ``timeline``, also the peak RSS within each stage (the child's progress lines on stderr,
    its VmRSS sampled every 10 ms)."""
    cmd = [sys.executable, "-m", "dsreplay", "fit", str(log), "--out", str(out),
           *([] if timeline else ["-q"]), *SETS]
    stage = ["start-up"]
    by_stage: dict[str, float] = {}

    def on_line(line: str) -> None:
        if line.startswith("[") and "]" in line:
            stage[0] = line.split("]", 1)[1].strip() or stage[0]

    def sample(pid: int, done: threading.Event) -> None:
        status = Path(f"/proc/{pid}/status")
        while not done.is_set():
            try:
                text = status.read_text()
            except OSError:
                return
            rss = next((int(x.split()[1]) for x in text.splitlines()
                        if x.startswith("VmRSS:")), None)
            if rss is None:  # a zombie: the child has exited
                return
            by_stage[stage[0]] = max(by_stage.get(stage[0], 0.0), rss / 1024)
            done.wait(0.01)

    child = run_child(cmd, cwd=ROOT, on_stderr=on_line if timeline else None,
                      on_start=sample if timeline else None)
    if child.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed: {child.stderr[-600:]}")
    res = json.loads((out / "results.json").read_text())
    sizes = sum(p.stat().st_size for p in out.iterdir() if p.is_file()) / 1e6
    return {"wall": child.wall, "cpu": child.cpu, "peak_mb": child.peak_mb,
            "peak_source": child.peak_source, "timing": res["timing_s"],
            "segments": len(res["segments"]), "outputs_mb": sizes, "peak_by_stage": by_stage}


def growth_line(fmt: str, rows: list[dict[str, Any]], measured_8h: bool) -> str:
    """How the peak grows from the shortest log to the longest: MB per hour against the
    decoded arrays' MB per hour, the ratio peak / decoded at both ends, and (without the
    8 h run) the peak extrapolated to 8 h."""
    a, b = rows[0], rows[-1]
    slope = (b["peak_mb"] - a["peak_mb"]) / (b["hours"] - a["hours"])
    per_hour = a["decoded_mb"] / a["hours"]
    linear = b["ratio"] <= a["ratio"] * 1.05
    line = (f"{fmt:>5}: peak grows {slope:.0f} MB per hour, {slope / per_hour:.2f}x the "
            f"decoded arrays' {per_hour:.0f} MB per hour; peak / decoded {a['ratio']:.2f} -> "
            f"{b['ratio']:.2f} from {a['hours']:g} h to {b['hours']:g} h (no faster than "
            f"linear: {'OK' if linear else 'MISSED'})")
    if not measured_8h:
        at8 = a["peak_mb"] + slope * (8.0 - a["hours"])
        line += (f"; extrapolated to 8 h: {at8:.0f} MB (< {ROOM_MB:.0f}: "
                 f"{'OK' if at8 < ROOM_MB else 'MISSED'}; --long measures it)")
    return line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hours", type=float, action="append",
                    help="log lengths [h] (default 1, 2, 4; with --long also 8)")
    ap.add_argument("--long", action="store_true", help="add the 8 h log (1.7 GB of MCAP, "
                    "about 10 GB of peak memory, a few minutes)")
    ap.add_argument("--format", action="append", choices=FORMATS,
                    help="log formats (default mcap)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/dsreplay-bench"))
    ap.add_argument("--timeline", action="store_true", help="also the peak RSS within each "
                    "stage of the fit (its progress lines; VmRSS sampled every 10 ms)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    hours = sorted(set(args.hours or [1.0, 2.0, 4.0]) | ({8.0} if args.long else set()))
    formats = args.format or ["mcap"]
    per_sample = decoded_bytes_per_sample(args.cache)
    print(f"decoded arrays: {per_sample:.0f} bytes per pose sample "
          f"({per_sample * RATE * 3600 / 2**20:.0f} MB per hour of 500 Hz; MB = 2^20 bytes "
          "here)", flush=True)
    load0 = os.getloadavg()[0]
    report: dict[str, Any] = {"cpus": os.cpu_count(), "load_start": load0,
                              "bytes_per_sample": per_sample, "runs": []}
    for fmt in formats:
        rows = []
        for h in hours:
            log = ensure_log(args.cache, fmt, h)
            decoded_mb = per_sample * RATE * 3600 * h / 2**20
            out = Path(tempfile.mkdtemp(prefix="bench_memory_"))
            try:
                r = run_fit(log, out, args.timeline)
            finally:
                shutil.rmtree(out, ignore_errors=True)
            r.update(format=fmt, hours=h, decoded_mb=decoded_mb,
                     ratio=r["peak_mb"] / decoded_mb, load=os.getloadavg()[0])
            rows.append(r)
            report["runs"].append(r)
            verdict = ""
            if h == 1.0:
                verdict = f" (1 h < {TARGET_1H_MB:.0f} MB: " \
                          f"{'OK' if r['peak_mb'] < TARGET_1H_MB else 'MISSED'})"
            elif h == 8.0:
                verdict = f" (8 h fits with room, < {ROOM_MB:.0f} MB: " \
                          f"{'OK' if r['peak_mb'] < ROOM_MB else 'MISSED'})"
            tm = r["timing"]
            stages = ", ".join(f"{k} {tm[k]:.1f}" for k in ("read", "velocity", "replay",
                                                             "analysis", "outputs") if k in tm)
            print(f"{fmt:>5} {h:g} h: {r['wall']:6.1f} s wall, {r['cpu']:6.1f} s CPU, peak "
                  f"{r['peak_mb']:6.0f} MB = {r['ratio']:.2f}x the decoded arrays "
                  f"({decoded_mb:.0f} MB){verdict}; {r['segments']} segments, outputs "
                  f"{r['outputs_mb']:.0f} MB; {stages} (load {r['load']:.1f})", flush=True)
            if r["peak_by_stage"]:
                print("        peak RSS by stage: " + ", ".join(
                    f"{k} {v:.0f}" for k, v in r["peak_by_stage"].items()) + " MB", flush=True)
        if len(rows) > 1:
            print(growth_line(fmt, rows, 8.0 in hours), flush=True)
    report["load_end"] = os.getloadavg()[0]
    print(f"(load average {load0:.1f} at the start, {report['load_end']:.1f} at the end, on "
          f"{report['cpus']} CPUs)")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
