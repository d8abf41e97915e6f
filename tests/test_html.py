"""The HTML report in a real headless Chromium: loads offline, no console errors, plots drawn,
zoom and hover work. Screenshots go to reports/screenshots/ (git-ignored)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NoReturn

import pytest

from dsreplay.adaptation import Hyperparameters
from dsreplay.fitting.config import resolve
from dsreplay.fitting.pipeline import FitResult, fit_streams
from dsreplay.outputs.html_report import write_html_report
from dsreplay.sim.kinematic import KinematicLog

CHROMIUM = "/usr/bin/chromium"
SHOTS = Path(__file__).resolve().parent.parent / "reports" / "screenshots"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _cannot(reason: str) -> NoReturn:
    """Skip on a user's machine; fail in CI (CI=true), where the browser tests must run."""
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"CI needs the browser tests: {reason}")
    pytest.skip(reason)


def ensure_chromium() -> str:
    """Debian's chromium, installed with apt-get when missing; if that is impossible, skip
    (fail in CI)."""
    found = shutil.which("chromium") or (CHROMIUM if Path(CHROMIUM).exists() else None)
    if found:
        return found
    if shutil.which("apt-get") is None:
        _cannot("chromium is not installed and apt-get is not available")
    try:
        subprocess.run(["apt-get", "update"], check=True, capture_output=True, timeout=600)
        subprocess.run(["apt-get", "install", "-y", "chromium"], check=True,
                       capture_output=True, timeout=900)
    except (subprocess.SubprocessError, OSError) as exc:
        _cannot(f"chromium is not installed and `apt-get install -y chromium` failed: {exc}")
    found = shutil.which("chromium")
    if not found:
        _cannot("apt-get installed no chromium binary")
    return found


def browser_context() -> Iterator[Any]:
    """Headless Debian Chromium driven by playwright (a fresh profile)."""
    exe = ensure_chromium()
    sync_api = pytest.importorskip("playwright.sync_api")
    with tempfile.TemporaryDirectory() as profile, sync_api.sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=exe, headless=True, args=FLAGS,
            viewport={"width": 1280, "height": 900})
        yield ctx
        ctx.close()


browser = pytest.fixture(scope="module")(browser_context)


def _fit(log: KinematicLog, hyper: Hyperparameters, task: str) -> FitResult:
    cfg = resolve([{"task": {"kind": task}, "adaptation": hyper.as_dict()}])
    info = {"path": "sim.mcap", "format": "mcap", "sha256": "cd" * 32}
    return fit_streams(log.streams, cfg, load_info=info, truth=log.truth,
                       command=["dsreplay", "fit", "sim.mcap", "--html"])


@pytest.fixture(scope="module")
def polishing_report(polishing_log: KinematicLog, tmp_path_factory: pytest.TempPathFactory
                     ) -> Path:
    fr = _fit(polishing_log, Hyperparameters(epsilon=1.0), "polishing")
    out = tmp_path_factory.mktemp("html_polishing")
    return write_html_report(fr.task, fr.streams, fr.replay, fr.analysis, fr.results, out)


@pytest.fixture(scope="module")
def pickplace_report(pickplace_log: KinematicLog, tmp_path_factory: pytest.TempPathFactory
                     ) -> Path:
    fr = _fit(pickplace_log, Hyperparameters(epsilon=5.0, samples=1, window=0.0), "pickplace")
    out = tmp_path_factory.mktemp("html_pickplace")
    return write_html_report(fr.task, fr.streams, fr.replay, fr.analysis, fr.results,
                             out / "pp.html")


def _open(browser: Any, path: Path) -> tuple[Any, list[str]]:
    page = browser.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(f"{m.type}: {m.text}")
            if m.type in ("error", "warning") else None)
    page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
    page.on("requestfailed", lambda r: errors.append(f"request failed: {r.url}"))
    page.goto(path.as_uri())
    page.wait_for_function("window.DSREPLAY_READY === true", timeout=30000)
    return page, errors


DRAWN = """() => Array.from(document.querySelectorAll('.fig')).map(f => {
  const paths = Array.from(f.querySelectorAll('path.trace, path.arrows'));
  return {id: f.id, svg: f.querySelectorAll('svg').length,
          drawn: paths.filter(p => (p.getAttribute('d') || '').length > 20).length,
          markers: f.querySelectorAll('.marker').length};
})"""


def test_report_is_self_contained(polishing_report: Path) -> None:
    text = polishing_report.read_text(encoding="utf-8")
    assert polishing_report.name == "report.html"
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)
    assert "<link" not in text and "@import" not in text
    for key in ("sha256", "cd" * 32, "dsreplay fit sim.mcap --html", "Hyper-parameters",
                "epsilon", "rerun-sdk", "unexcited directions", "predicted rates"):
        assert key in text, key


def test_polishing_report_renders(browser: Any, polishing_report: Path) -> None:
    page, errors = _open(browser, polishing_report)
    figs = page.evaluate(DRAWN)
    assert page.evaluate("window.DSREPLAY_PLOTS") == len(figs) >= 14
    for f in figs:
        assert f["svg"] == 1 and f["drawn"] >= 1, f
    ds = [f for f in figs if f["id"].startswith("f_ds_")]
    assert len(ds) == 2  # start + one interaction segment
    assert all(f["drawn"] >= 3 for f in ds[1:])  # arrows, trajectory, limit cycles
    bands = page.evaluate("document.querySelectorAll('#f_force rect.band').length")
    assert bands == 1
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "report_polishing.png"), full_page=True)

    # wheel zoom on the force plot zooms every time plot of the group
    def ticks(fid: str) -> list[str]:
        return page.evaluate(f"Array.from(document.querySelectorAll('#{fid} text.tick'))"
                             ".map(t => t.textContent)")

    before_f, before_v = ticks("f_force"), ticks("f_vel_x")
    box = page.locator("#f_force svg").bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
    for _ in range(4):
        page.mouse.wheel(0, -200)
    page.wait_for_timeout(200)
    assert ticks("f_force") != before_f and ticks("f_vel_x") != before_v
    # hover shows the values under the cursor
    page.mouse.move(box["x"] + box["width"] * 0.4, box["y"] + box["height"] * 0.5)
    tip = page.locator("#f_force .plot-tip")
    assert tip.is_visible() and "||F_ext||" in tip.inner_text()
    # double-click resets
    page.mouse.dblclick(box["x"] + box["width"] * 0.4, box["y"] + box["height"] * 0.5)
    page.wait_for_timeout(100)
    assert ticks("f_force") == before_f
    assert errors == []
    page.close()


def test_pickplace_report_renders(browser: Any, pickplace_report: Path) -> None:
    page, errors = _open(browser, pickplace_report)
    figs = page.evaluate(DRAWN)
    for f in figs:
        assert f["svg"] == 1 and f["drawn"] >= 1, f
    ds = [f for f in figs if f["id"].startswith("f_ds_")]
    assert len(ds) >= 3
    assert all(f["markers"] >= 3 for f in ds)  # pick, via, place targets
    assert page.locator("#f_vel_z").count() == 1
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "report_pickplace.png"), full_page=True)
    assert errors == []
    page.close()
