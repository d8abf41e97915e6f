"""The long fuzz run: >= 10,000 seeded mutants of every format through open, inspect and fit.

    .venv/bin/python benchmarks/fuzz_long.py --cases 10000 --seed 12
    .venv/bin/python benchmarks/fuzz_long.py --cases 200 --duration 20 --rate 100

Each case is replayable from (seed, index) (``tests/fuzz_cases/harness.py``); failing cases
are saved under ``tests/fuzz_cases/`` with ``--save`` and re-run by
``tests/test_fuzz_pipeline.py``. Prints the outcome table per stage (the figure the README
quotes), cases per second, the slowest case and the worker's peak memory; the running tally
goes to ``--json`` every 25 cases, so a run stopped early still leaves its figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parent.parent),
                str(Path(__file__).resolve().parent.parent / "tests")]

from fuzz_cases.harness import (  # noqa: E402
    FORMATS,
    OUTCOMES,
    Runner,
    draw_case,
    failed,
    prepare,
    save_case,
    tally,
)


def table(counts: dict[str, dict[str, int]]) -> str:
    head = "| stage | " + " | ".join(OUTCOMES) + " |"
    rows = [head, "|" + "---|" * (len(OUTCOMES) + 1)]
    rows += [f"| {s} | " + " | ".join(f"{c[o]:,}" for o in OUTCOMES) + " |"
             for s, c in counts.items()]
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--start", type=int, default=0, help="first case index")
    ap.add_argument("--duration", type=float, default=8.0, help="base logs [s]")
    ap.add_argument("--rate", type=float, default=50.0, help="base logs [Hz]")
    ap.add_argument("--timeout", type=float, default=60.0, help="per case [s]")
    ap.add_argument("--mem", type=int, default=3072, help="worker address space [MiB]")
    ap.add_argument("--save", action="store_true", help="save failing cases for the tests")
    ap.add_argument("--json", type=Path, default=None, help="running tally as JSON")
    args = ap.parse_args()
    base = {"duration": args.duration, "log_rate": args.rate, "seed": 0,
            "interactions": f"{args.duration * 0.15:g}-{args.duration * 0.6:g}"}
    root = Path(tempfile.mkdtemp(prefix="dsreplay-fuzz-"))
    prepare(root, FORMATS, base)
    t0 = time.perf_counter()
    failures = []
    slowest = (0.0, "")
    peak = 0.0
    with Runner(root, timeout=args.timeout, mem_mb=args.mem, cpu_s=int(args.timeout)) as run:
        for i in range(args.start, args.start + args.cases):
            res = run.run(draw_case(args.seed, i, FORMATS, base))
            slowest = max(slowest, (float(res["seconds"]), res["name"]))
            peak = max(peak, float(res.get("max_rss_mb") or 0.0))
            if failed(res):
                failures.append(res)
                print(f"FAIL {res['name']} {res['case']['format']}: {res['stages']}",
                      flush=True)
                if args.save:
                    save_case(res)
            done = i - args.start + 1
            if args.json and (done % 25 == 0 or done == args.cases):
                args.json.write_text(json.dumps({
                    "cases": done, "seconds": time.perf_counter() - t0,
                    "tally": tally(run.results), "failures": [f["name"] for f in failures],
                    "slowest": slowest, "peak_rss_mb": peak, "base": base,
                    "seed": args.seed}, indent=1))
            if done % 100 == 0:
                print(f"{done} cases, {len(failures)} failing, "
                      f"{time.perf_counter() - t0:.0f} s", flush=True)
        counts = tally(run.results)
    wall = time.perf_counter() - t0
    n = len(run.results)
    print(table(counts))
    print(f"{n:,} cases (seed {args.seed}, formats {', '.join(FORMATS)}; base logs "
          f"{args.duration:g} s at {args.rate:g} Hz) in {wall:.0f} s ({n / wall:.2f} cases/s); "
          f"{len(failures)} failing; slowest {slowest[1]} {slowest[0]:.1f} s "
          f"(limit {args.timeout:g} s); worker peak RSS {peak:.0f} MiB (limit {args.mem} MiB)")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
