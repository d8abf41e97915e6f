"""A benchmark's child process: its wall time, CPU time and peak RSS, measured from outside.

The peak is the child's own. ``wait4``'s ``ru_maxrss`` is not: Linux carries the high-water
mark of the memory a process replaces at ``exec`` into it, and a child started by
``subprocess`` (vfork or fork, then exec) replaces its parent's. A benchmark that has written a
1 h log or run the hand-written pipeline before (a high-water mark of 1.2-1.6 GB) got that
figure back as the peak of every ``dsreplay fit`` it started after, whatever the fit used
(``tests/test_bench_child.py`` shows it). Here the child's ``VmHWM`` (the high-water mark of
its own memory since its ``exec``) and those of its child processes (a fit's forked analysis
worker) are read from ``/proc`` every few milliseconds until it exits; the peak is the largest,
as ``ru_maxrss`` takes the largest of a process and its children. Where ``/proc`` is not there
``ru_maxrss`` stays, and :attr:`Child.peak_source` says which.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: How often the high-water marks are read [s].
INTERVAL = 0.01


@dataclass
class Child:
    returncode: int
    wall: float  #: [s], from the start to the exit
    cpu: float  #: [s], user + system of the child and the children it waited for
    peak_mb: float  #: the largest VmHWM of the child and its children [MiB]
    peak_source: str  #: "VmHWM" or "ru_maxrss" (no /proc)
    stdout: str
    stderr: str
    minflt: int  #: minor page faults of the child and its waited-for children


def _hwm_kb(pid: int) -> int | None:
    """``VmHWM`` of ``pid`` [KiB] (None: gone, a zombie, or no /proc)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return None


def _children(pid: int) -> list[int]:
    """The live child processes of ``pid`` (every thread's children)."""
    out: list[int] = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            out += [int(c) for c in Path(f"/proc/{pid}/task/{tid}/children").read_text().split()]
        except OSError:
            continue
    return out


def run_child(cmd: list[str], *, capture_stdout: bool = False, on_stderr: Any = None,
              on_start: Any = None, **popen: Any) -> Child:
    """Run ``cmd`` (``popen``: ``cwd``, ``env``) to its end and measure it. ``stdout`` is
    kept when ``capture_stdout``, else dropped; ``stderr`` is kept, and each line is also given
    to ``on_stderr(line)`` as it comes when that is set. ``on_start(pid, done)``, when set,
    runs in a thread of its own from the start (``done``: a ``threading.Event`` set when the
    child has exited), for a sampler of one's own."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE if capture_stdout else subprocess.DEVNULL,
                            stderr=subprocess.PIPE, **popen)
    # Popen returns once the child has exec'd: from here its VmHWM is its own
    peak = [0]
    proc_ok = [Path(f"/proc/{proc.pid}/status").exists()]
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            own = _hwm_kb(proc.pid)
            if own is None:
                return
            peak[0] = max(peak[0], own, *(h for c in _children(proc.pid)
                                          for h in [_hwm_kb(c)] if h is not None))
            done.wait(INTERVAL)

    out_chunks: list[bytes] = []
    err_lines: list[str] = []

    def read_out() -> None:
        assert proc.stdout is not None
        out_chunks.append(proc.stdout.read())

    def read_err() -> None:
        assert proc.stderr is not None
        for raw in proc.stderr:
            line = raw.decode(errors="replace")
            err_lines.append(line)
            if on_stderr is not None:
                on_stderr(line.strip())

    threads = [threading.Thread(target=f, daemon=True)
               for f in (sample, read_err, *([read_out] if capture_stdout else []))]
    if on_start is not None:
        threads.append(threading.Thread(target=on_start, args=(proc.pid, done), daemon=True))
    for th in threads:
        th.start()
    _pid, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    done.set()
    for th in threads:
        th.join(5.0)
    source = "VmHWM" if proc_ok[0] and peak[0] > 0 else "ru_maxrss"
    peak_kb = peak[0] if source == "VmHWM" else usage.ru_maxrss
    proc.returncode = os.waitstatus_to_exitcode(status)
    return Child(proc.returncode, wall, usage.ru_utime + usage.ru_stime, peak_kb / 1024, source,
                 b"".join(out_chunks).decode(errors="replace"), "".join(err_lines),
                 usage.ru_minflt)


#: The fresh memory :func:`first_touch_ms_per_mb` touches [MiB].
PROBE_MB = 256


def first_touch_ms_per_mb() -> float:
    """Milliseconds per MiB a new process takes to write memory it has just allocated (numpy's
    ``np.ones`` of :data:`PROBE_MB`), the cost of a page's first touch on this machine now.

    On a virtual machine whose balloon reports free pages to the host (virtio_balloon's free
    page reporting, as on this project's VM), a page the guest freed is given back to the host
    and costs a host fault when touched again: here 1-3 ms per MiB against 0.2 when the memory
    is warm, so a fit that touches 0.9 GB spends from 0.2 to over 2 s on it alone, run to run.
    Printed beside the timings so that a slow run can be told from slow code."""
    code = ("import time, numpy as np; t = time.perf_counter(); "
            f"a = np.ones({PROBE_MB} * 2**20 // 8); print(time.perf_counter() - t)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    return float(proc.stdout.strip()) * 1000.0 / PROBE_MB
