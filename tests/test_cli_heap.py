"""``dsreplay fit`` runs with glibc's heap reusing freed arrays (mallopt thresholds).

An array between glibc's own dynamic mmap threshold (at most 32 MiB) and
:data:`~dsreplay.fitting.fleet.FIT_MMAP_THRESHOLD` comes from the heap (the ``[heap]``
mapping of /proc/self/maps) in a fit process, and from a mapping of its own elsewhere.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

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


# At exit: is a small block a new thread allocates inside the [heap] mapping (the main
# arena), and is pandas imported?
THREAD_PROBE = """
import atexit, ctypes, sys, threading
def probe():
    libc = ctypes.CDLL(None)
    libc.malloc.restype = ctypes.c_void_p
    got = []
    t = threading.Thread(target=lambda: got.append(libc.malloc(4096)))
    t.start(); t.join()
    for line in open("/proc/self/maps"):
        if line.rstrip().endswith("[heap]"):
            lo, hi = (int(x, 16) for x in line.split()[0].split("-"))
            print("MAIN-ARENA" if lo <= got[0] < hi else "THREAD-ARENA")
    print("pandas" if "pandas" in sys.modules else "no-pandas")
atexit.register(probe)
sys.argv = ["dsreplay"] + sys.argv[1:]
from dsreplay.cli.main import main
main()
"""

ROOT = Path(__file__).resolve().parent.parent


def _run(probe: str, *args: str) -> list[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", probe, *args], capture_output=True,
                         text=True, env=env, timeout=300, check=True).stdout
    return out.strip().splitlines()


def _where(*args: str) -> str:
    return _run(PROBE, *args)[-1]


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


def test_a_fit_runs_its_threads_in_one_arena_and_never_imports_pandas(tmp_path: Path) -> None:
    """One arena (the thresholds' heap for every thread); pyarrow told pandas is not there
    before its first conversion (:func:`dsreplay.outputs.results.arrow_without_pandas`): the
    sample's fit with all outputs imports no pandas, and writes what a library fit writes."""
    out = tmp_path / "cli"
    arena, pandas = _run(THREAD_PROBE, "fit", str(ROOT / "datasets" / "polishing.mcap"),
                         "--out", str(out), "-q")[-2:]
    assert arena == "MAIN-ARENA"
    assert pandas == "no-pandas"
    assert (out / "report.html").stat().st_size > 0 and (out / "recording.rrd").exists()
    from dsreplay.fitting import fit
    from dsreplay.outputs.results import write_results

    ref = tmp_path / "lib"
    ref.mkdir()
    write_results(fit(ROOT / "datasets" / "polishing.mcap"), ref)
    for name in ("streams.parquet", "theta.parquet"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name


def test_other_commands_keep_glibcs_arenas() -> None:
    assert _run(THREAD_PROBE, "schema")[-2] == "THREAD-ARENA"


HUGEPAGE_PROBE = """
import atexit, sys
def probe():
    import numpy._core.multiarray as m
    print("huge" if m._get_madvise_hugepage() else "small")
atexit.register(probe)
sys.argv = ["dsreplay"] + sys.argv[1:]
from dsreplay.cli.main import main
main()
"""


def test_the_command_line_keeps_numpy_off_huge_pages_unless_told() -> None:
    """numpy's arrays on 4 KiB pages (zeroing 2 MiB huge pages on first touch cost the
    hour's fit a fifth of its CPU); a user's own ``NUMPY_MADVISE_HUGEPAGE`` wins."""
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    run = [sys.executable, "-c", HUGEPAGE_PROBE, "fit", "--help"]
    got = subprocess.run(run, capture_output=True, text=True, env=env, timeout=120,
                         check=True).stdout.strip().splitlines()[-1]
    assert got == "small"
    got = subprocess.run(run, capture_output=True, text=True, timeout=120, check=True,
                         env={**env, "NUMPY_MADVISE_HUGEPAGE": "1"}).stdout.strip().splitlines()
    assert got[-1] == "huge"
