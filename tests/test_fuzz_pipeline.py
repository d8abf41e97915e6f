"""The whole command on damaged logs: open, inspect and fit end in exit 0 or one line and
exit 2, within a time and memory bound; seeded, and every saved failing case re-run.

The long run (>= 10,000 cases) is ``benchmarks/fuzz_long.py``; this is its short form.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from fuzz_cases.harness import FORMATS, Runner, draw_case, failed, prepare, saved_cases, tally

ROOT = Path(__file__).resolve().parent.parent
SEED = int(os.environ.get("DSREPLAY_FUZZ_SEED", "7"))
CASES = int(os.environ.get("DSREPLAY_FUZZ_CASES", "18"))
BASE = {"duration": 8.0, "log_rate": 50.0, "seed": 0, "interactions": "1.2-4.8"}


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "dsreplay", *args], check=False,
                          capture_output=True, text=True, cwd=ROOT, timeout=300)


def _finite(x: Any) -> bool:
    if isinstance(x, dict):
        return all(_finite(v) for v in x.values())
    if isinstance(x, list):
        return all(_finite(v) for v in x)
    return not isinstance(x, float) or math.isfinite(x)


@pytest.mark.parametrize("cut", [0.3, 0.7])
def test_cut_ros1_kinematic_bag_fits_with_a_warning(tmp_path: Path, cut: float) -> None:
    """The issue's reproduction: a 20 s ROS 1 bag from simulate, cut (a crashed recorder)."""
    bag = tmp_path / "k.bag"
    r = _cli("simulate", "--engine", "kinematic", "--duration", "20", "--format", "ros1",
             "--out", str(bag), "-q")
    assert r.returncode == 0, r.stderr
    data = bag.read_bytes()
    cut_bag = tmp_path / "cut.bag"
    cut_bag.write_bytes(data[: int(cut * len(data))])
    out = tmp_path / "out"
    r = _cli("fit", str(cut_bag), "--out", str(out), "--no-report", "-q")
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    warnings = res["input"]["warnings"]
    assert any("cut" in w for w in warnings), warnings
    assert res["segments"] and all(s["theta_star"] is not None for s in res["segments"])
    assert _finite(res["theta_final"]) and _finite([s["theta_star"] for s in res["segments"]])


@pytest.fixture(scope="module")
def fuzz_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fuzz")
    prepare(root, FORMATS, BASE)
    return root


@pytest.mark.timeout(240)
def test_seeded_mutants_end_in_exit_0_or_one_line(fuzz_root: Path) -> None:
    """Every format, every mutation kind; DSREPLAY_FUZZ_SEED / _CASES choose another run."""
    cases = [draw_case(SEED, i, [FORMATS[i % len(FORMATS)]], BASE) for i in range(CASES)]
    assert {c["format"] for c in cases} == set(FORMATS)
    with Runner(fuzz_root, timeout=60.0, mem_mb=3072, cpu_s=60) as run:
        bad = [r for r in map(run.run, cases) if failed(r)]
        counts = tally(run.results)
    assert not bad, "\n".join(
        f"{r['name']} ({r['case']['format']}, replay with draw_case({SEED}, "
        f"{r['name'].split('-')[1]}, [{r['case']['format']!r}])): {r['stages']}" for r in bad)
    assert sum(counts["fit"].values()) == CASES


SAVED = list(saved_cases())


@pytest.mark.skipif(not SAVED, reason="no saved fuzz cases")
@pytest.mark.parametrize("case", SAVED, ids=[c["name"] for c in SAVED])
def test_saved_case_replays_clean(fuzz_root: Path, case: dict[str, Any]) -> None:
    """A case the long run once failed on (tests/fuzz_cases/*.json) passes now."""
    prepare(fuzz_root, {case["format"], *[m["donor"] for m in case["mutations"]
                                          if m["op"] == "splice"]}, case.get("base"))
    with Runner(fuzz_root, timeout=60.0, mem_mb=3072, cpu_s=60) as run:
        res = run.run({k: v for k, v in case.items() if k != "found"})
    assert not failed(res), res["stages"]
