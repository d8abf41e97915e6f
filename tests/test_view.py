"""Viewing: `dsreplay view --web` serves rerun's real web viewer on loopback; the recording's
blueprint and time origin, read back from the .rrd with rerun's own reader."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest
import truthgen
from rerun.chunk import RrdReader

ROOT = Path(__file__).resolve().parent.parent


def run(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "dsreplay", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600, check=False)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fit with its recording, of a log that starts at truthgen.T0 (its own clock)."""
    d = tmp_path_factory.mktemp("view")
    case = truthgen.polishing_case(intent={"cx": -0.46, "cy": 0.05}, duration=30.0,
                                   rate=100.0, interactions=[(3.0, 27.0)], epsilon=1.0,
                                   window=0.2, samples=5, dt=0.1)
    log = truthgen.write_case(case, d / "polish.mcap")
    r = run("fit", str(log), "--out", str(d / "out"), "-q")
    assert r.returncode == 0, r.stderr
    return d / "out"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening_addresses(port: int) -> set[str]:
    """Local addresses of the sockets listening on ``port`` (Linux /proc/net/tcp)."""
    out = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        addr, p = local.split(":")
        if int(p, 16) == port and state == "0A":
            out.add(socket.inet_ntoa(bytes.fromhex(addr)[::-1]))
    return out


def test_view_web_serves_the_viewer_on_loopback(fitted: Path) -> None:
    web, grpc = _free_port(), _free_port()
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.Popen([sys.executable, "-m", "dsreplay", "view", str(fitted), "--web",
                             "--web-port", str(web), "--grpc-port", str(grpc)], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().strip()
        assert url.startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp"), url
        assert f"127.0.0.1%3A{grpc}%2Fproxy" in url
        page = ""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(url, timeout=5) as resp:
                    page = resp.read().decode("utf-8", "replace")
                break
            except OSError:
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
                time.sleep(0.3)
        assert "rerun" in page.lower() and "<html" in page.lower()
        if Path("/proc/net/tcp").exists():
            assert _listening_addresses(web) == {"127.0.0.1"}
            assert _listening_addresses(grpc) == {"127.0.0.1"}
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert proc.stderr is not None
    err = proc.stderr.read()
    assert "Welcome to Rerun" not in err  # rerun's banner only with --verbose


def test_view_without_display_is_one_line(fitted: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is for Linux")
    r = run("view", str(fitted), env=env)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "--web" in r.stderr
    assert r.stdout == ""


def test_view_port_in_use_is_one_line(fitted: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = run("view", str(fitted), "--web", "--web-port", str(port))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "--web-port" in r.stderr


def _blueprint_views(rrd: Path) -> dict[str, dict[str, Any]]:
    """View display name -> {origin, contents} from the stored default blueprint."""
    reader = RrdReader(rrd)
    fields: dict[str, dict[str, Any]] = {}
    for ch in reader.stream(store=reader.blueprints()[0]):
        b = ch.to_record_batch()
        key = ch.entity_path.removesuffix("/ViewContents")
        for col in ("ViewBlueprint:display_name", "ViewBlueprint:space_origin",
                    "ViewContents:query"):
            if col in b.schema.names:
                fields.setdefault(key, {})[col.split(":")[1]] = b.column(col).to_pylist()[-1][0]
    return {v["display_name"]: v for v in fields.values() if "display_name" in v}


def test_blueprint_gives_gate_cost_rank_lambda_their_own_panels(fitted: Path) -> None:
    views = _blueprint_views(fitted / "recording.rrd")
    origins = {v["space_origin"]: name for name, v in views.items()}
    for entity in ("adaptation/gate", "adaptation/cost", "adaptation/error", "pe/rank",
                   "pe/log10_eigenvalues"):
        assert entity in origins, (entity, sorted(origins))
        assert views[origins[entity]].get("query", "$origin/**") == "$origin/**"
    assert "adaptation" not in origins  # no panel mixing the gate with e and J
    assert "pe" not in origins  # nor the rank with lambda


def test_recording_log10_lambda_and_start_time(fitted: Path) -> None:
    import numpy as np

    reader = RrdReader(fitted / "recording.rrd")
    start = None
    raw: list[Any] = []
    logs: list[Any] = []
    for ch in reader.stream():
        b = ch.to_record_batch()
        if ch.entity_path == "/__properties" and "RecordingInfo:start_time" in b.schema.names:
            start = b.column("RecordingInfo:start_time").to_pylist()[-1][0]
        if ch.is_static or "Scalars:scalars" not in b.schema.names:
            continue
        if ch.entity_path == "/pe/eigenvalues":
            raw += b.column("Scalars:scalars").to_pylist()
        if ch.entity_path == "/pe/log10_eigenvalues":
            logs += b.column("Scalars:scalars").to_pylist()
    # the log's first sample is at truthgen.T0 on its own clock, not at the time of the fit
    assert start is not None and abs(start - truthgen.T0 * 1e9) < 0.02e9
    raw_a = np.array(raw, dtype=float)
    log_a = np.array(logs, dtype=float)
    assert raw_a.shape == log_a.shape and raw_a.size
    pos = raw_a > 0
    np.testing.assert_allclose(10 ** log_a[pos], raw_a[pos], rtol=1e-9)
    assert np.isnan(log_a[~pos]).all()


def test_native_viewer_failing_is_one_line(fitted: Path) -> None:
    """A display that cannot be opened: rerun's own error in one line, and --web offered."""
    if not sys.platform.startswith("linux"):
        pytest.skip("X display names are for Linux")
    env = {k: v for k, v in os.environ.items() if k != "WAYLAND_DISPLAY"}
    env["DISPLAY"] = ":97"  # no X server there
    r = run("view", str(fitted), "--grpc-port", "0", env=env)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "--web" in r.stderr
    assert "Welcome to Rerun" not in r.stderr
