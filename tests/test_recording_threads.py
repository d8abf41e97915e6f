"""write_recording in a long-lived process (a sweep, a fleet, a notebook): the recording's
own native threads are freed after each call. rerun 0.41 keeps the two threads of the
blueprint's stream (created inside rerun's send_blueprint) until the process ends; the test
holds the growth to that."""

from __future__ import annotations

import os
from pathlib import Path

from dsreplay.fitting import fit
from dsreplay.outputs.rerun_rec import write_recording

ROOT = Path(__file__).resolve().parent.parent


def threads() -> int:
    return len(os.listdir("/proc/self/task"))


def test_recording_threads_do_not_pile_up(tmp_path: Path) -> None:
    fr = fit(ROOT / "datasets" / "polishing.mcap")
    args = (fr.task, fr.streams, fr.replay, fr.analysis, fr.results)
    write_recording(*args, tmp_path / "warm.rrd")
    before = threads()
    for i in range(3):
        write_recording(*args, tmp_path / f"r{i}.rrd")
    assert threads() - before <= 2 * 3, (before, threads())  # was 4 a call
