"""benchmarks/_child.py: the peak RSS of a benchmark's child is the child's own, not the
high-water mark of the benchmark that started it (which ``wait4``'s ru_maxrss carries over)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")


def _in_big_parent(body: str) -> str:
    """``body`` run by a process whose own high-water mark is about 600 MB (touched, freed)."""
    script = textwrap.dedent("""
        import sys, os
        sys.path.insert(0, {bench!r})
        import numpy as np
        from _child import run_child
        a = np.ones(600 * 2**20 // 8); del a  # this process's high-water mark: ~600 MB
        py = sys.executable
    """).format(bench=str(ROOT / "benchmarks")) + textwrap.dedent(body)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_a_small_child_of_a_big_parent_is_measured_small() -> None:
    out = _in_big_parent("""
        c = run_child([py, "-c", "pass"])
        print(c.returncode, c.peak_mb, c.peak_source)
    """)
    rc, peak, source = out.split()
    assert rc == "0" and source == "VmHWM"
    assert float(peak) < 100, out  # an interpreter, not the parent's 600 MB


def test_a_childs_own_peak_and_its_childrens_are_seen() -> None:
    out = _in_big_parent("""
        grow = "import numpy as np, time; a = np.ones(300 * 2**20 // 8); time.sleep(0.2)"
        c = run_child([py, "-c", grow])
        fork = ("import os, sys, time, subprocess; "
                f"subprocess.run([sys.executable, '-c', {grow!r}], check=True)")
        d = run_child([py, "-c", fork])
        print(c.peak_mb, d.peak_mb, c.wall > 0.2, c.cpu > 0, len(c.stderr))
    """)
    own, child, slept, cpu, err = out.split()
    assert 300 <= float(own) < 450, out
    assert 300 <= float(child) < 450, out  # the grandchild's, while the child stays small
    assert slept == "True" and cpu == "True" and err == "0"


def test_output_and_exit_code_come_back() -> None:
    out = _in_big_parent("""
        lines = []
        c = run_child([py, "-c", "import sys; print('out'); print('e1', file=sys.stderr); "
                       "print('e2', file=sys.stderr); sys.exit(3)"],
                      capture_stdout=True, on_stderr=lines.append)
        print(c.returncode, c.stdout.strip(), "|".join(lines), c.stderr.split())
    """)
    assert out.split(None, 3)[:3] == ["3", "out", "e1|e2"], out


def test_the_first_touch_probe_gives_a_cost_per_megabyte() -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from _child import first_touch_ms_per_mb
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    cost = first_touch_ms_per_mb()
    assert 0.0 < cost < 100.0  # 256 MiB touched in 0-25 s: a number, in ms per MiB
