"""A CLI like its peers: --version, completion, -v/-q everywhere, progress in stage order
without carriage returns in a redirected stderr, units in --help, --format vs --out."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = ("fit", "inspect", "simulate", "sweep", "report", "view")


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "dsreplay", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=600, check=False)


def _percentages(stderr: str) -> list[int]:
    return [int(m) for m in re.findall(r"^\[\s*(\d+)%\]", stderr, flags=re.M)]


def test_version() -> None:
    r = run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"dsreplay {version('dsreplay')}"


def test_shell_completion_options() -> None:
    r = run("--help")
    assert "--install-completion" in r.stdout and "--show-completion" in r.stdout
    exe = Path(sys.executable).with_name("dsreplay")  # the installed entry point
    # the script `--show-completion` prints for bash, asked for by name: `--show-completion`
    # itself detects the calling shell, which under make/CI is sh ("Shell sh not supported")
    env = {**os.environ, "_DSREPLAY_COMPLETE": "source_bash"}
    s = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60, check=False,
                       env=env)
    assert s.returncode == 0 and "complete -o default -F _dsreplay_completion dsreplay" in s.stdout


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_verbose_and_quiet(command: str) -> None:
    r = run(command, "--help")
    assert r.returncode == 0, r.stderr
    assert "-v, --verbose" in r.stdout and "-q, --quiet" in r.stdout


def test_units_visible_in_help() -> None:
    r = run("simulate", "--help")
    assert "Logged time (s)" in r.stdout and "(Hz)" in r.stdout
    assert "Intervals (s)" in r.stdout


def test_simulate_progress_is_plain_lines_when_redirected(tmp_path: Path) -> None:
    r = run("simulate", "--engine", "kinematic", "--duration", "12", "--interactions", "2-10",
            "--out", str(tmp_path / "s.mcap"))
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr and "\x1b[" not in r.stderr
    pct = [int(m) for m in re.findall(r"^simulating: .* s \((\d+)%\)$", r.stderr, flags=re.M)]
    assert pct and pct == sorted(pct) and pct[-1] == 100, r.stderr
    assert "wrote" in r.stdout


def test_fit_progress_in_stage_order(tmp_path: Path) -> None:
    log = tmp_path / "s.mcap"
    assert run("simulate", "--engine", "kinematic", "--duration", "12", "--interactions",
               "2-10", "--out", str(log), "-q").returncode == 0
    r = run("fit", str(log), "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("[")]
    pct = _percentages(r.stderr)
    assert pct == sorted(pct), lines
    assert lines[-1] == "[100%] done" and sum("done" in ln for ln in lines) == 1
    assert any("rerun recording" in ln for ln in lines)
    v = run("fit", str(log), "--out", str(tmp_path / "v"), "--no-report", "-v")
    assert v.returncode == 0, v.stderr
    assert re.search(r"^\[\s*\d+%\] replay \(\d+\.\d\d s\)$", v.stderr, flags=re.M), v.stderr
    q = run("fit", str(log), "--out", str(tmp_path / "q"), "--no-report", "-q")
    assert q.returncode == 0 and q.stdout == "" and q.stderr == ""
    i = run("inspect", str(log), "-q")
    assert i.returncode == 0 and "note:" not in i.stdout and "warning:" not in i.stdout


@pytest.mark.parametrize(("fmt", "name"), [("ros1", "x.mcap"), ("mcap", "x.bag"),
                                           ("ros2-mcap", "x.mcap")])
def test_extension_that_contradicts_format_is_refused(tmp_path: Path, fmt: str,
                                                      name: str) -> None:
    out = tmp_path / name
    r = run("simulate", "--engine", "kinematic", "--duration", "2", "--format", fmt,
            "--out", str(out))
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert "--format" in r.stderr and not out.exists()


def test_bag_extension_without_format_writes_a_ros1_bag(tmp_path: Path) -> None:
    out = tmp_path / "x.bag"
    r = run("simulate", "--engine", "kinematic", "--duration", "3", "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:13] == b"#ROSBAG V2.0\n"
