"""Coverage of the 95 % intervals of Theta* on logs with a known intent (issue 8, item 2).

Many seeds x random polishing intents, each a 40 s log with one 35 s interaction, for three
generators: the kinematic engine (dsreplay.sim, exact Eq. 8), tests/truthgen.py (an
independent Eq. 8 human and law; half of its cases with a first-order lag) and the physics
engine (robosuite/MuJoCo: an impedance-controlled LWR 4+ pushed by a simulated human). Each
log goes through the whole ``dsreplay fit`` pipeline; the segment's Theta* +- CI is compared
with the truth per (case, parameter) pair, ellipses in the canonical form (a >= b, phi modulo
pi; the raw intervals follow the swap). Prints coverage per engine, the median centre
half-width (max of cx, cy), the median half-width per parameter, the model chosen, the cost
of the estimate per segment and the ratios to the targets (coverage >= 90 %, median centre
half-width <= 5 mm), as ``dsreplay fit`` runs the estimate (x, xdot and the log's wrench on
the DS axes: Eq. 8, its lag model or the force model by the stated rule); ``--model`` also
reports the estimate with that model forced.

    .venv/bin/python benchmarks/bench_coverage.py [--kinematic N] [--truthgen N] [--physics N]

Logs are cached in /tmp/dsreplay-bench/coverage (the physics ones take ~6-10 s each).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

CACHE = Path("/tmp/dsreplay-bench/coverage")
TARGET_COVERAGE = 0.90
TARGET_HALF_WIDTH = 0.005  # m
NAMES = ("cx", "cy", "a", "b", "phi")
DURATION, SPAN = 40.0, (2.0, 37.0)


def intent(seed: int) -> np.ndarray:
    """A random polishing intent inside the default bounds (a > b; phi in (-1.2, 1.2))."""
    rng = np.random.default_rng(1000 + seed)
    a = rng.uniform(0.09, 0.15)
    return np.array([-0.5 + rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), a,
                     rng.uniform(0.05, a - 0.01), rng.uniform(-1.2, 1.2)])


def canonical(theta: np.ndarray, ci: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(a, b, phi) -> (b, a, phi + pi/2) when b > a, the intervals swapped alike."""
    th, c = np.array(theta, dtype=float), np.array(ci, dtype=float)
    if th[3] > th[2]:
        th[[2, 3]], c[[2, 3]] = th[[3, 2]], c[[3, 2]]
        th[4] += np.pi / 2
    return th, c


def covered(theta: np.ndarray, ci: np.ndarray, star: np.ndarray) -> np.ndarray:
    """Per parameter: is the canonical truth inside the canonical estimate +- CI?"""
    th, c = canonical(theta, ci)
    s, _ = canonical(star, np.zeros(5))
    d = th - s
    d[4] = (d[4] + np.pi / 2) % np.pi - np.pi / 2
    return np.asarray(np.abs(d) <= c)


def make_sim(engine: str, seed: int) -> Path:
    from dsreplay.sim.run import run_simulation, sim_config

    out = CACHE / f"{engine}_{seed}.mcap"
    if not out.exists():
        star = intent(seed)
        text = ",".join(f"{n}={v:.5f}" for n, v in zip(NAMES, star, strict=True))
        cfg = sim_config("polishing", duration=DURATION, intent=text,
                         intervals=f"{SPAN[0]:g}-{SPAN[1]:g}", seed=seed)
        tmp = out.with_suffix(".part.mcap")
        run_simulation(cfg, tmp, engine=engine)  # type: ignore[arg-type]
        tmp.rename(out)
    return out


def make_truthgen(seed: int) -> Path:
    import truthgen

    out = CACHE / f"truthgen_{seed}.mcap"
    if not out.exists():
        case = truthgen.polishing_case(
            intent=intent(seed).tolist(), duration=DURATION, rate=200.0, interactions=[SPAN],
            epsilon=1.5, window=5.0, samples=10, dt=0.05, alpha=0.7, noise_std=0.003,
            lag_tau=0.02 if seed % 2 else 0.0, seed=seed)
        tmp = out.with_suffix(".part.mcap")
        truthgen.write_case(case, tmp)
        tmp.rename(out)
    return out


def evaluate(path: Path, model: str = "auto") -> dict[str, Any] | None:
    from dsreplay.fitting.pipeline import fit

    fr = fit(path)
    truth = fr.ground_truth or {}
    star = np.asarray(truth["segments"][0]["theta_star"], dtype=float)
    segs = [s for s in fr.analysis.segments if s.estimate is not None]
    if not segs:
        return None
    rep = max(segs, key=lambda s: s.segment.t_end - s.segment.t_start)
    est = rep.estimate
    assert est is not None
    # the cost of one estimate, timed alone (the pipeline's analysis also runs PE etc.)
    from dsreplay.analysis.analyze import robot_theta_samples
    from dsreplay.analysis.estimate import estimate_theta_star

    st = fr.streams
    ts = st.t - st.t[0]
    sel = rep.segment.contains(ts)
    theta_r, _ = robot_theta_samples(st, fr.replay, "auto")
    lm = st.extras.get("mode")
    modes = (np.asarray(lm, dtype=np.int64) if lm is not None else fr.replay.mode_at(ts))
    # the estimate alone (its cost; and another model with --model)
    force = np.nan_to_num(st.wrench[:, st.axis_index])[sel]
    t0 = time.perf_counter()
    wst = estimate_theta_star(fr.task, fr.task.parameters, st.x[sel], st.xdot[sel],
                              theta_r[sel], modes[sel], rep.theta_end, t=st.t[sel],
                              wrench=force, model=model)
    cost = time.perf_counter() - t0
    out: dict[str, Any] = {"cost": cost, "duration": rep.segment.t_end - rep.segment.t_start}
    for key, e in (("", est), ("w_", wst)):
        ci = np.where(np.isfinite(e.theta_star_ci), e.theta_star_ci, 0.0)
        out |= {key + "covered": covered(e.theta_star, ci, star),
                key + "centre_hw": float(max(ci[0], ci[1])), key + "model": e.model,
                key + "hw": canonical(e.theta_star, ci)[1],
                key + "err": np.abs(canonical(e.theta_star, ci)[0] - canonical(star, ci)[0])}
    return out


def summarise(engine: str, rows: list[dict[str, Any]], key: str = "") -> float:
    if not rows:
        print(f"{engine:10s} no cases")
        return float("nan")
    cov = np.array([r[key + "covered"] for r in rows])
    hw = float(np.median([r[key + "centre_hw"] for r in rows]))
    models = {m: sum(r[key + "model"] == m for r in rows) for m in ("eq8", "eq8-lag", "force")}
    total = float(cov.mean())
    per = " ".join(f"{n}={cov[:, i].mean():.0%}" for i, n in enumerate(NAMES))
    print(f"{engine:10s} cases={len(rows):3d} coverage={total:.1%} ({per})  "
          f"median centre half-width={hw * 1e3:.2f} mm  models={models}  "
          f"estimate {np.median([r['cost'] for r in rows]) * 1e3:.0f} ms/segment "
          f"(median segment {np.median([r['duration'] for r in rows]):.1f} s)")
    verdict = "OK" if total >= TARGET_COVERAGE and hw <= TARGET_HALF_WIDTH else "MISSED"
    hws = np.median([r[key + "hw"] for r in rows], axis=0)
    print(f"{'':10s} median half-widths: " + " ".join(
        f"{n}={v * (1 if n == 'phi' else 1e3):.3g}{'' if n == 'phi' else ' mm'}"
        for n, v in zip(NAMES, hws, strict=True)))
    print(f"{'':10s} ratio coverage/target={total / TARGET_COVERAGE:.3f}  "
          f"target half-width/median={TARGET_HALF_WIDTH / max(hw, 1e-12):.1f}  {verdict}")
    return total


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinematic", type=int, default=30)
    ap.add_argument("--truthgen", type=int, default=20)
    ap.add_argument("--physics", type=int, default=20)
    ap.add_argument("--model", default="auto", help="the model of the with-wrench estimate")
    args = ap.parse_args()
    CACHE.mkdir(parents=True, exist_ok=True)
    makers = {"kinematic": lambda s: make_sim("kinematic", s), "truthgen": make_truthgen,
              "physics": lambda s: make_sim("physics", s)}
    for engine, count in (("kinematic", args.kinematic), ("truthgen", args.truthgen),
                          ("physics", args.physics)):
        rows = []
        t0 = time.perf_counter()
        for seed in range(count):
            row = evaluate(makers[engine](seed), args.model)
            if row is not None:
                rows.append(row)
        print("as `dsreplay fit` runs it (x, xdot and the wrench on the DS axes):")
        summarise(engine, rows)
        if args.model != "auto":
            print(f"the estimate alone with model={args.model!r}:")
            summarise(engine, rows, "w_")
        print(f"{'':10s} ({time.perf_counter() - t0:.0f} s wall)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
