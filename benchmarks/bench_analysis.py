"""The analysis of 1 hour of 500 Hz pose + wrench (a push every minute: 60 segments), serial
and in the forked workers, against issue 10's budget of <= 0.8 s for the hour's analysis and
its diagnostics, and the cost of importing dsreplay.analysis (budget 0.1 s; 1.56 s before
issue 10).

The log is bench_fit's (cached in /tmp/dsreplay-bench); it is loaded, filtered and replayed
once, then :func:`dsreplay.analysis.analyze` followed by
:func:`dsreplay.analysis.diagnostics.diagnose` is timed with ``workers=1`` and ``workers=2``
(this process and one forked worker, each taking the next segment when free; the default
``workers=0`` picks 2 where the work pays and a core is idle), alternating, wall and CPU
(this process and its reaped children). The batch estimates of both runs are compared: the
workers must not change a single number. Then the
analysis once with scipy's ``least_squares`` (the estimate's reference solver) and once with
its Levenberg-Marquardt solver: CPU of both and the largest difference of Theta*. Then the
serial analysis with alpha's pretest off (``ALPHA_PRETEST["factor"] = None``: alpha always
fitted jointly first, the reference path) and on, alternating: CPU of both, the joint fits
skipped, and the largest difference of Theta* (in its half-widths) and of the verdicts.

    .venv/bin/python benchmarks/bench_analysis.py [--cache /tmp/dsreplay-bench] [--repeat 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

TARGET_S = 0.8  # analyze + diagnose, the hour's 60 segments
IMPORT_TARGET_S = 0.1


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/dsreplay-bench"))
    ap.add_argument("--format", default="mcap")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    import importlib

    from bench_fit import ensure_log

    pipeline = importlib.import_module("dsreplay.fitting.pipeline")
    from dsreplay.analysis.analyze import analyze

    args.cache.mkdir(parents=True, exist_ok=True)
    path = ensure_log(args.cache, args.format)
    captured: dict[str, Any] = {}
    real = pipeline.analyze

    def grab(task: Any, streams: Any, result: Any, cfg: Any = None, **kw: Any) -> Any:
        captured.update(task=task, streams=streams, result=result, cfg=cfg)
        return real(task, streams, result, cfg, **kw)

    import subprocess

    code = ("import time; t0 = time.perf_counter(); import dsreplay.analysis; "
            "print(time.perf_counter() - t0)")
    imports = [float(subprocess.run([sys.executable, "-c", code], capture_output=True,
                                    text=True, check=True, cwd=ROOT).stdout)
               for _ in range(3)]
    # numpy and the earlier layers are imported by any command; the analysis' own share:
    base = ("import time, numpy, dsreplay.adaptation.replay; t0 = time.perf_counter(); "
            "import dsreplay.analysis; print(time.perf_counter() - t0)")
    own = [float(subprocess.run([sys.executable, "-c", base], capture_output=True,
                                text=True, check=True, cwd=ROOT).stdout) for _ in range(3)]
    print(f"import dsreplay.analysis: {min(imports):.3f} s from nothing, {min(own):.3f} s "
          f"after numpy and the replay (target <= {IMPORT_TARGET_S:.1f} s: "
          f"{'OK' if min(own) <= IMPORT_TARGET_S else 'MISSED'}; 1.56 s before issue 10)")
    from dsreplay.analysis.diagnostics import diagnose

    pipeline.analyze = grab  # type: ignore[assignment]
    load0 = os.getloadavg()[0]
    fr = pipeline.fit(path, sets={"adaptation": {"epsilon": 0.1}})
    pipeline.analyze = real  # type: ignore[assignment]
    n_seg = len(fr.analysis.segments)
    print(f"1 h log ({args.format}, {captured['streams'].n} samples): {n_seg} segments; "
          f"in the fit: analysis {fr.timings['analysis']:.2f} s")
    runs: dict[int, list[tuple[float, float, float]]] = {1: [], 2: []}
    estimates: dict[int, list[Any]] = {}
    for _ in range(args.repeat):
        for workers in (1, 2):
            cfg = replace(captured["cfg"], workers=workers)
            c0, t0 = _cpu(), time.perf_counter()
            an = analyze(captured["task"], captured["streams"], captured["result"], cfg)
            t1 = time.perf_counter()
            diagnose(captured["task"], captured["streams"], an, fr.config.hyper)
            runs[workers].append((time.perf_counter() - t0, _cpu() - c0,
                                  time.perf_counter() - t1))
            estimates[workers] = [s.estimate for s in an.segments]
    same = all((a is None) == (b is None) and (a is None or (
        np.array_equal(a.theta_star, b.theta_star, equal_nan=True)
        and np.array_equal(a.theta_star_ci, b.theta_star_ci, equal_nan=True)))
        for a, b in zip(estimates[1], estimates[2], strict=True))
    for workers, label in ((1, "serial (analysis.workers = 1)"),
                           (2, "two processes (analysis.workers = 2)")):
        wall = min(w for w, _, _ in runs[workers])
        cpu = min(c for _, c, _ in runs[workers])
        diag = min(d for _, _, d in runs[workers])
        print(f"  {label}: analyze + diagnose {wall:.2f} s wall (best of {args.repeat}; "
              f"diagnose {diag:.2f} s), {cpu:.2f} s CPU, {1e3 * wall / max(n_seg, 1):.0f} ms "
              f"per segment (target <= {TARGET_S:.1f} s: "
              f"{'OK' if wall <= TARGET_S else 'MISSED'}; ratio {wall / TARGET_S:.2f})")
    print(f"  the workers change no estimate: {'OK' if same else 'MISSED'}")
    # the estimate's Levenberg-Marquardt solver against its reference, scipy's least_squares
    from dsreplay.analysis import estimate as est

    cfg = replace(captured["cfg"], workers=1)
    solved: dict[str, tuple[float, float, list[Any]]] = {}
    for name in ("scipy", "lm"):
        est.SOLVER["name"] = name
        c0, t0 = _cpu(), time.perf_counter()
        an = analyze(captured["task"], captured["streams"], captured["result"], cfg)
        solved[name] = (time.perf_counter() - t0, _cpu() - c0, [s.estimate for s in an.segments])
    est.SOLVER["name"] = "lm"
    worst = max((float(np.nanmax(np.abs(a.theta_star - b.theta_star) / a.theta_star_ci))
                 for a, b in zip(solved["scipy"][2], solved["lm"][2], strict=True)
                 if a is not None and b is not None), default=0.0)
    print(f"  analyze with scipy's least_squares (the reference) {solved['scipy'][0]:.2f} s wall, "
          f"{solved['scipy'][1]:.2f} s CPU; with the Levenberg-Marquardt solver "
          f"{solved['lm'][0]:.2f} s wall, {solved['lm'][1]:.2f} s CPU (ratio "
          f"{solved['scipy'][1] / max(solved['lm'][1], 1e-9):.2f}); Theta* within "
          f"{worst:.4f} of its half-width (<= 0.05: {'OK' if worst <= 0.05 else 'MISSED'})")
    # alpha's pretest against the reference path (alpha always fitted jointly first)
    factor = est.ALPHA_PRETEST["factor"]
    cpus: dict[object, list[float]] = {None: [], factor: []}
    reports: dict[object, list[Any]] = {}
    for _ in range(max(args.repeat, 2)):
        for f in (None, factor):
            est.ALPHA_PRETEST["factor"] = f
            c0 = _cpu()
            an = analyze(captured["task"], captured["streams"], captured["result"], cfg)
            cpus[f].append(_cpu() - c0)
            reports[f] = an.segments
    est.ALPHA_PRETEST["factor"] = factor
    moved = max((float(np.nanmax(np.abs(a.estimate.theta_star - b.estimate.theta_star)
                                 / a.estimate.theta_star_ci))
                 for a, b in zip(reports[None], reports[factor], strict=True)
                 if a.estimate is not None and b.estimate is not None), default=0.0)
    same_verdicts = all(
        (a.convergence.status, [p["status"] for p in a.convergence.parameters],
         a.pe.satisfied, a.estimate is not None and a.estimate.alpha_fitted)
        == (b.convergence.status, [p["status"] for p in b.convergence.parameters],
            b.pe.satisfied, b.estimate is not None and b.estimate.alpha_fitted)
        for a, b in zip(reports[None], reports[factor], strict=True))
    kept = sum(bool(r.estimate is not None and r.estimate.alpha_fitted)
               for r in reports[factor])
    print(f"  alpha's pretest (factor {factor}): serial analyze {min(cpus[factor]):.2f} s CPU "
          f"against {min(cpus[None]):.2f} s with alpha always fitted jointly first (ratio "
          f"{min(cpus[None]) / max(min(cpus[factor]), 1e-9):.2f}); alpha kept in {kept} of "
          f"{n_seg} segments; Theta* within {moved:.1e} of its half-width, verdicts "
          f"{'the same' if same_verdicts else 'DIFFERENT'}")
    print(f"(load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, on "
          f"{os.cpu_count()} CPUs; the target is for a quiet machine)")


if __name__ == "__main__":
    main()
