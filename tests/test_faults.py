"""Outputs under faults, with real processes and signals: kill -9 at any moment leaves the old
complete result set or the new one; two fits into one --out are refused; a full disk or an
unwritable path is one line and exit 2."""

from __future__ import annotations

import hashlib
import json
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FILES = {"results.json", "streams.parquet", "theta.parquet", "recording.rrd", "report.html"}


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "dsreplay", *args]


def _run(*args: str, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(_cmd(*args), check=False, capture_output=True, text=True, cwd=ROOT,
                          timeout=300, **kw)  # type: ignore[call-overload, no-any-return]


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("faults") / "k.mcap"
    r = _run("simulate", "--engine", "kinematic", "--duration", "12", "--log-rate", "100",
             "--interactions", "2-8", "--out", str(path), "-q")
    assert r.returncode == 0, r.stderr
    return path


@pytest.fixture(scope="module")
def long_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Long enough that a fit holds its --out for several seconds."""
    path = tmp_path_factory.mktemp("faults") / "long.mcap"
    r = _run("simulate", "--engine", "kinematic", "--duration", "150", "--log-rate", "250",
             "--interactions", "5-60,80-140", "--out", str(path), "-q")
    assert r.returncode == 0, r.stderr
    return path


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.iterdir()) if p.is_file()}


def _epsilon(folder: Path) -> float:
    return float(json.loads((folder / "results.json").read_text())["hyperparameters"]["epsilon"])


@pytest.mark.slow
def test_kill_9_leaves_the_old_or_the_new_set(small_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "res"
    old = _run("fit", str(small_log), "--out", str(out), "-q", "--set",
               "adaptation.epsilon=0.1")
    assert old.returncode == 0, old.stderr
    old_files = _digest(out)
    assert set(old_files) == FILES
    ref = tmp_path / "ref"
    t0 = time.perf_counter()
    new = _run("fit", str(small_log), "--out", str(ref), "-q", "--set", "adaptation.epsilon=0.2")
    span = time.perf_counter() - t0
    assert new.returncode == 0, new.stderr
    new_theta = _digest(ref)["theta.parquet"]
    assert new_theta != old_files["theta.parquet"]
    seen = set()
    for k in range(7):  # kill moments spread over the whole run, the write phase included
        p = subprocess.Popen(_cmd("fit", str(small_log), "--out", str(out), "-q", "--set",
                                  "adaptation.epsilon=0.2"), cwd=ROOT,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(span * (0.35 + 0.65 * k / 6))
        p.send_signal(signal.SIGKILL)
        p.wait()
        files = _digest(out)
        assert set(files) == FILES, f"kill {k}: {sorted(files)}"  # no .tmp, nothing missing
        if files == old_files:
            seen.add("old")
            continue
        # the new set, whole: every file of the same run
        assert _epsilon(out) == 0.2 and files["theta.parquet"] == new_theta, f"kill {k}: a mix"
        seen.add("new")
        old_files = files
    assert seen  # the loop ran
    again = _run("fit", str(small_log), "--out", str(out), "-q", "--no-report")
    assert again.returncode == 0, again.stderr
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".res.")]
    assert leftovers == []  # a killed run's staging folder and lock are gone after the next


def test_two_fits_into_one_out_the_second_is_refused(small_log: Path, long_log: Path,
                                                     tmp_path: Path) -> None:
    out = tmp_path / "res"
    first = subprocess.Popen(_cmd("fit", str(long_log), "--out", str(out), "-q"), cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not list(tmp_path.glob(".res.new-*")) and time.time() < deadline:
        time.sleep(0.05)  # the first holds the lock once its staging folder exists
    assert first.poll() is None, "the first fit ended before the second started"
    second = _run("fit", str(small_log), "--out", str(out), "-q")
    _out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert second.returncode == 2
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and "another dsreplay is writing there" in lines[0], second.stderr
    assert set(_digest(out)) == FILES


@pytest.mark.parametrize("case", ["file", "proc", "empty", "cwd", "foreign", "no-parent"])
def test_unusable_out_is_one_line_before_any_work(small_log: Path, tmp_path: Path,
                                                  case: str) -> None:
    target = {"file": str(small_log), "proc": "/proc/dsreplay-x", "empty": "", "cwd": ".",
              "foreign": str(tmp_path), "no-parent": str(tmp_path / "typo" / "run1")}[case]
    if case == "foreign":
        (tmp_path / "thesis.tex").write_text("mine")
    r = _run("fit", str(small_log), "--out", target, "-q")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dsreplay: error: --out"), r.stderr
    assert "Traceback" not in r.stderr
    if case == "foreign":
        assert (tmp_path / "thesis.tex").read_text() == "mine"
    if case == "no-parent":
        assert "does not exist" in lines[0] and not (tmp_path / "typo").exists()


def _small_files() -> None:  # in the child: writes past 64 KiB fail with EFBIG (a full disk)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def test_full_disk_is_one_line_and_keeps_the_old_set(small_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "res"
    assert _run("fit", str(small_log), "--out", str(out), "-q", "--no-report").returncode == 0
    before = _digest(out)
    r = subprocess.run(_cmd("fit", str(small_log), "--out", str(out), "-q"), check=False,
                       cwd=ROOT, capture_output=True, text=True, timeout=300,
                       preexec_fn=_small_files)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dsreplay: error: cannot write"), r.stderr
    assert _digest(out) == before
    assert not [p for p in tmp_path.iterdir() if ".new-" in p.name]  # the stage is removed
