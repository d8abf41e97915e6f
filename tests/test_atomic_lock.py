"""The lock of a result folder (``.NAME.lock`` beside it): held while a run writes there,
refused to a second run, and gone once the run is over, committed or not (a fleet's root
is not left holding one hidden file per log)."""

from __future__ import annotations

import gc
import subprocess
import sys
from pathlib import Path

import pytest

from dsreplay.outputs.atomic import OutputError, OutputFolder

ROOT = Path(__file__).resolve().parent.parent


def test_the_lock_is_held_while_writing_and_gone_after(tmp_path: Path) -> None:
    lock = tmp_path / ".res.lock"
    a = OutputFolder(tmp_path / "res")
    assert lock.is_file()
    with pytest.raises(OutputError, match="another dsreplay is writing there"):
        OutputFolder(tmp_path / "res")
    assert lock.is_file()  # the refused run leaves the holder's lock alone
    (a.stage / "results.json").write_text("{}")
    a.commit()
    assert not lock.exists() and (tmp_path / "res" / "results.json").is_file()
    b = OutputFolder(tmp_path / "res")  # free again
    b.release()  # not committed: the old set stays, the lock goes
    assert not lock.exists() and (tmp_path / "res" / "results.json").is_file()


def test_an_abandoned_run_lets_go_of_its_lock(tmp_path: Path) -> None:
    a = OutputFolder(tmp_path / "res")
    stage = a.stage
    del a
    gc.collect()
    assert not stage.exists() and not (tmp_path / ".res.lock").exists()
    OutputFolder(tmp_path / "res").release()


def test_a_removed_lock_file_is_made_again_and_held(tmp_path: Path) -> None:
    """The holder removes its lock file on its way out; the next run makes a new one and
    holds it (a third is refused), and lets it go in turn. (A run whose open came just before
    such a removal holds a removed file: OutputFolder._lock sees that by the file's inode
    and opens the path again; that window is too short to hit from a test.)"""
    a = OutputFolder(tmp_path / "res")
    (tmp_path / ".res.lock").unlink()  # as a holder does on its way out
    b = OutputFolder(tmp_path / "res")  # a new file, locked
    assert (tmp_path / ".res.lock").is_file()
    with pytest.raises(OutputError, match="another dsreplay is writing there"):
        OutputFolder(tmp_path / "res")
    b.release()
    a.release()
    assert not (tmp_path / ".res.lock").exists()


def test_fit_and_fleet_leave_no_hidden_files(tmp_path: Path) -> None:
    logs = [str(ROOT / "datasets" / "polishing.mcap"), str(ROOT / "datasets" / "pickplace.mcap")]
    (tmp_path / "one").mkdir()
    one = subprocess.run([sys.executable, "-m", "dsreplay", "fit", logs[0], "--out",
                          str(tmp_path / "one" / "res"), "--no-report", "-q"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300, check=False)
    assert one.returncode == 0, one.stderr
    assert [p.name for p in (tmp_path / "one").iterdir()] == ["res"]
    fleet = subprocess.run([sys.executable, "-m", "dsreplay", "fit", *logs, "--out",
                            str(tmp_path / "fleet"), "--no-report", "-q"], cwd=ROOT,
                           capture_output=True, text=True, timeout=300, check=False)
    assert fleet.returncode == 0, fleet.stderr
    hidden = [p.name for p in (tmp_path / "fleet").iterdir() if p.name.startswith(".")]
    assert hidden == [], hidden


def test_two_runs_racing_for_one_folder_never_both_hold_it(tmp_path: Path) -> None:
    """Threads (each lock is its own open file, as between processes) take and let go of one
    folder's lock over and over, each holder removing the file on its way out: never two at
    once, and no file left."""
    import threading

    holders: list[int] = []
    overlaps: list[int] = []
    gate = threading.Lock()

    def worker() -> None:
        for _ in range(300):
            try:
                f = OutputFolder(tmp_path / "res")
            except OutputError:
                continue
            with gate:
                holders.append(1)
                if len(holders) > 1:
                    overlaps.append(len(holders))
            with gate:
                holders.pop()
            f.release()

    threads = [threading.Thread(target=worker) for _ in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert overlaps == []
    assert not (tmp_path / ".res.lock").exists()
