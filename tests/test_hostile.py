"""Hostile strings: topic names, frame ids, metadata from a log and result-folder names are
text in report.html and compare.html (escaped, textContent, a Content-Security-Policy), in
real Chromium with hovering; a log's embedded config imports nothing and writes nowhere."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_html import browser_context

from dsreplay.writers import TopicData, write_log

ROOT = Path(__file__).resolve().parent.parent
TOPIC = "<img src=x onerror=alert(1)>"
FRAME = "</script><script>alert(2)</script>"
WRENCH = "/ft\"><svg onload=alert(3)>"
NOTE = "<!--<script>alert(4)</script>"
FOLDERS = ("<img src=x onerror=alert(11)>", "<!--<script>")

browser = pytest.fixture(scope="module")(browser_context)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "dsreplay", *args], check=False,
                          capture_output=True, text=True, cwd=ROOT, timeout=300)


def _topics(n: int = 1500, rate: float = 100.0) -> list[TopicData]:
    """A robot circling, pushed for a while; names and frames chosen to attack the page."""
    t = 1.7e9 + np.arange(n) / rate
    s = t - t[0]
    pos = np.column_stack([-0.5 + 0.1 * np.cos(1.5 * s), 0.1 * np.sin(1.5 * s), 0.3 + 0 * s])
    force = np.zeros((n, 3))
    push = (s > 3) & (s < 11)
    force[push, 0] = 12.0 * np.sin(0.7 * s[push])
    force[push, 1] = 9.0
    return [TopicData(TOPIC, "geometry_msgs/msg/PoseStamped", t,
                      {"position": pos, "orientation": np.tile([0, 0, 0, 1.0], (n, 1))}, FRAME),
            TopicData(WRENCH, "geometry_msgs/msg/WrenchStamped", t,
                      {"force": force, "torque": np.zeros((n, 3))}, FRAME)]


@pytest.fixture(scope="module")
def hostile_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("hostile") / "hostile.mcap"
    write_log(path, _topics(), metadata={"dsreplay.note": {NOTE: NOTE, "type": FRAME}})
    return path


@pytest.fixture(scope="module")
def results(hostile_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("hostile_out")
    r = _cli("fit", str(hostile_log), "--out", str(root / "fit"), "-q")
    assert r.returncode == 0, r.stderr
    for name in FOLDERS:
        shutil.copytree(root / "fit", root / name)
    return root


def _visit(browser: Any, path: Path, grid: int = 1) -> tuple[Any, list[str], list[str]]:
    """Open the page and hover over every plot (a grid x grid raster of rows, so the
    nearest-point tooltips of x-y plots fire too)."""
    page = browser.new_page()
    errors: list[str] = []
    dialogs: list[str] = []
    page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
    page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.goto(path.as_uri())
    page.wait_for_function("window.DSREPLAY_READY === true", timeout=30000)
    for fig in page.locator(".fig svg").all():  # hover everywhere: legends and tooltips
        box = fig.bounding_box()
        if not box:
            continue
        fig.scroll_into_view_if_needed()
        box = fig.bounding_box()
        for fy in np.linspace(0.1, 0.9, grid) if grid > 1 else [0.5]:
            for fx in np.linspace(0.05, 0.95, max(9, grid)):
                page.mouse.move(box["x"] + box["width"] * fx, box["y"] + box["height"] * fy)
    page.wait_for_timeout(200)
    return page, errors, dialogs


INJECTED = """() => ({
  imgs: document.querySelectorAll('img').length,
  svgOnload: Array.from(document.querySelectorAll('svg'))
             .filter(s => s.hasAttribute('onload')).length,
  handlers: Array.from(document.querySelectorAll('*')).filter(e => Array.from(e.attributes)
            .some(a => a.name.startsWith('on'))).length,
  scripts: Array.from(document.querySelectorAll('script')).map(s => s.type || 'js'),
  text: document.querySelector('main').textContent,
  tips: Array.from(document.querySelectorAll('.plot-tip')).map(t => t.textContent).join(' '),
  legends: Array.from(document.querySelectorAll('.plot-legend')).map(t => t.textContent)
           .join(' '),
  plots: window.DSREPLAY_PLOTS
})"""


def _no_injection(state: dict[str, Any], errors: list[str], dialogs: list[str]) -> None:
    assert dialogs == []
    assert state["imgs"] == 0 and state["svgOnload"] == 0 and state["handlers"] == 0
    assert state["scripts"] == ["application/json", "js", "js"]  # the data, plot.js, boot
    assert not [e for e in errors if "Content Security Policy" not in e], errors
    assert state["plots"] and state["plots"] > 0


def test_strings_from_a_log_are_text_in_the_report(browser: Any, results: Path) -> None:
    html = (results / "fit" / "report.html").read_text(encoding="utf-8")
    assert "Content-Security-Policy" in html and "script-src 'sha256-" in html
    assert "'unsafe-inline'" not in re.search(r"script-src[^;]*", html).group(0)  # type: ignore[union-attr]
    for bad in (TOPIC, FRAME, WRENCH):
        assert bad not in html
    page, errors, dialogs = _visit(browser, results / "fit" / "report.html")
    state = page.evaluate(INJECTED)
    _no_injection(state, errors, dialogs)
    for text in (TOPIC, FRAME, WRENCH):
        assert json.dumps(text)[1:-1] in state["text"], text  # shown, as text (in JSON)
    page.close()


def test_result_folder_names_are_text_in_compare(browser: Any, results: Path) -> None:
    out = results / "compare.html"
    r = subprocess.run([sys.executable, "-m", "dsreplay", "report", *FOLDERS, "--out",
                        str(out), "-q"], check=False, capture_output=True, text=True,
                       cwd=results, timeout=300)
    assert r.returncode == 0, r.stderr
    page, errors, dialogs = _visit(browser, out)
    # the x-y plot's tooltip names the nearest point's run: hover down the columns of the
    # x ticks (the parameter indices, where the points are)
    xs = page.evaluate("""() => Array.from(document.querySelectorAll(
        '#f_theta_cmp text.tick')).filter(t => t.getAttribute('text-anchor') === 'middle'
        && Number.isInteger(parseFloat(t.textContent))).map(t => {
        const b = t.getBoundingClientRect();
        return b.x + b.width / 2; })""")
    box = page.locator("#f_theta_cmp svg").bounding_box()
    assert xs and box
    for x in xs:
        for y in np.arange(box["y"] + 20, box["y"] + box["height"] - 30, 4.0):
            page.mouse.move(x, y)
            if any(n in page.locator("#f_theta_cmp .plot-tip").text_content() or ""
                   for n in FOLDERS):
                break
    page.wait_for_timeout(100)
    state = page.evaluate(INJECTED)
    _no_injection(state, errors, dialogs)
    for name in FOLDERS:
        assert name in state["text"]
    assert any(name in state["tips"] for name in FOLDERS)  # a tooltip showed one, as text
    page.close()


def test_a_page_script_that_is_not_its_own_is_blocked(browser: Any, results: Path,
                                                      tmp_path: Path) -> None:
    """The CSP is what stops a script that escaping missed: one slipped in does not run."""
    html = (results / "fit" / "report.html").read_text(encoding="utf-8")
    evil = tmp_path / "evil.html"
    evil.write_text(html.replace("<main>", "<main><script>alert(99)</script>"
                                 "<img src=x onerror=alert(98)>", 1), encoding="utf-8")
    page, _errors, dialogs = _visit(browser, evil)
    assert dialogs == []
    page.close()


def test_embedded_config_imports_nothing_and_writes_nowhere(tmp_path: Path) -> None:
    marker = tmp_path / "imported"
    evil = tmp_path / "evil.py"
    evil.write_text(f"open({str(marker)!r}, 'w').write('x')\n")
    for cfg in ({"task": {"kind": str(evil)}}, {"task": {"kind": "evil"}},
                {"output": {"dir": str(tmp_path / "elsewhere")}}):
        log = tmp_path / "cfg.mcap"
        write_log(log, _topics(400), metadata={"dsreplay.config": {"json": json.dumps(cfg)}})
        r = subprocess.run([sys.executable, "-m", "dsreplay", "fit", str(log), "--out",
                            str(tmp_path / "out"), "-q"], check=False, capture_output=True,
                           text=True, cwd=tmp_path, timeout=300,
                           env={"PYTHONPATH": f"{ROOT}:{tmp_path}", "PATH": "/usr/bin:/bin"})
        assert r.returncode == 2, (cfg, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not marker.exists() and not (tmp_path / "elsewhere").exists()
