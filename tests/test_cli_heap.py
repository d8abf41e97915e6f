"""``dsreplay fit`` runs with glibc's heap reusing freed arrays (mallopt thresholds).

An array between glibc's own dynamic mmap threshold (at most 32 MiB) and
:data:`~dsreplay.fitting.fleet.FIT_MMAP_THRESHOLD` comes from the heap (the ``[heap]``
mapping of /proc/self/maps) in a fit process, and from a mapping of its own elsewhere.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="glibc's mallopt and /proc/self/maps")

# At exit (main() ends every command with the exit handlers run): is a fresh 40 MB array
# inside the [heap] mapping?
PROBE = """
import atexit, sys
def probe():
    import numpy as np
    a = np.ones(5_000_000)  # 40 MB: above glibc's dynamic threshold, below the fit's
    addr = a.ctypes.data
    for line in open("/proc/self/maps"):
        if line.rstrip().endswith("[heap]"):
            lo, hi = (int(x, 16) for x in line.split()[0].split("-"))
            if lo <= addr < hi:
                print("HEAP")
                return
    print("MAPPED")
atexit.register(probe)
sys.argv = ["dsreplay"] + sys.argv[1:]
from dsreplay.cli.main import main
main()
"""


def _where(*args: str) -> str:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True,
                         text=True, env=env, timeout=120, check=True).stdout
    return out.strip().splitlines()[-1]


def test_a_fit_takes_big_arrays_from_the_heap() -> None:
    assert _where("fit", "--help") == "HEAP"


def test_other_commands_keep_glibcs_rule() -> None:
    assert _where("schema") == "MAPPED"


def test_malloc_thresholds_reports_success() -> None:
    code = ("from dsreplay.fitting.fleet import FIT_MMAP_THRESHOLD as m, FIT_TRIM_THRESHOLD as t,"
            " malloc_thresholds; print(malloc_thresholds(m, t))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.strip()
    assert out == "True"
