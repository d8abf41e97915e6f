"""Your own DS from the CLI (issue 9 item 4): --plugin files and modules, the dsreplay.tasks
entry-point group, and the errors a user meets.

The spiral test fits a user DS to demonstrations integrated here with scipy from the
spiral's own formula (a truth that does not come from dsreplay): the recovered centre and
rate must be the ones the data were made with.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.integrate import solve_ivp

from dsreplay.errors import ConfigError
from dsreplay.fitting import resolve
from dsreplay.plugins import load_plugin

ROOT = Path(__file__).resolve().parent.parent

SPIRAL = '''
import numpy as np
from dsreplay.ds import DynamicalSystem, register_ds


@register_ds("{name}", defaults={{"cx": {{"init": -0.5, "min": -0.7, "max": -0.3}},
                                 "cy": {{"init": 0.0, "min": -0.2, "max": 0.2}},
                                 "k": {{"init": 1.0, "min": 0.1, "max": 5.0}}}})
class Spiral(DynamicalSystem):
    param_names = ("cx", "cy", "k")
    dim = 2

    def __init__(self, omega=1.5):
        self.omega = omega

    def __call__(self, x, theta):
        d = x - theta[..., 0:2]
        turn = np.stack((-d[..., 1], d[..., 0]), axis=-1)
        return -theta[..., 2:3] * d + self.omega * turn
'''

TRUTH = {"cx": -0.42, "cy": 0.06, "k": 0.8, "omega": 1.0}


def dsreplay(*args: str, cwd: Path = ROOT, env: dict[str, str] | None = None
             ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "dsreplay", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600, check=False,
                          env={**os.environ, **(env or {})})


def spiral_demos(folder: Path) -> list[Path]:
    """Two demonstrations of the true spiral, integrated with scipy (100 Hz, 6 s)."""
    c = np.array([TRUTH["cx"], TRUTH["cy"]])

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        d = x - c
        return -TRUTH["k"] * d + TRUTH["omega"] * np.array([-d[1], d[0]])

    out = []
    for i, x0 in enumerate(([-0.30, 0.10], [-0.50, -0.05])):
        t = np.arange(0.0, 6.0, 0.01)
        sol = solve_ivp(f, (0.0, 6.0), x0, t_eval=t, rtol=1e-10, atol=1e-12)
        p = folder / f"spiral_{i}.csv"
        pd.DataFrame({"t": t, "x": sol.y[0], "y": sol.y[1], "z": 0.0}).to_csv(p, index=False)
        out.append(p)
    return out


def one_line_error(r: subprocess.CompletedProcess[str], *words: str) -> None:
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_plugin_file_fits_a_user_ds_to_its_own_data(tmp_path: Path) -> None:
    (tmp_path / "spiral.py").write_text(SPIRAL.format(name="spiral"))
    demos = spiral_demos(tmp_path)
    r = dsreplay("fit", *map(str, demos), "--demonstration", "--plugin", "spiral.py",
                 "--task", "spiral", "--set", f"task.ds.omega={TRUTH['omega']}",
                 "--out", "out", "--no-report", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert res["task"]["kind"] == "spiral" and res["param_names"] == ["cx", "cy", "k"]
    want = [TRUTH["cx"], TRUTH["cy"], TRUTH["k"]]
    assert np.allclose(res["joint"]["theta_star"], want, atol=2e-3)
    for seg in res["segments"]:
        assert np.allclose(seg["theta_star"], want, atol=5e-3)
    # re-rendering the report needs the plugin again, and all the demonstrations' logs
    r = dsreplay("report", "out", "--plugin", "spiral.py", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out" / "report.html").stat().st_size > 0
    r = dsreplay("report", "out", "-q", cwd=tmp_path)
    one_line_error(r, "unknown task 'spiral'", "--plugin")


def test_plugin_module_by_name_and_entry_point(tmp_path: Path) -> None:
    pkg = tmp_path / "site"
    (pkg / "mydsmod").mkdir(parents=True)
    (pkg / "mydsmod" / "__init__.py").write_text(SPIRAL.format(name="ep-spiral"))
    dist = pkg / "mydsmod-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mydsmod\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[dsreplay.tasks]\nep-spiral = mydsmod\n"
                                           "broken = json\n")
    demos = spiral_demos(tmp_path)
    env = {"PYTHONPATH": str(pkg)}
    # an installed entry point: no --plugin needed
    r = dsreplay("fit", str(demos[0]), "--demonstration", "--task", "ep-spiral",
                 "--out", str(tmp_path / "a"), "--no-report", "-q", env=env)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "a" / "results.json").read_text())["task"]["kind"] == \
        "ep-spiral"
    # the same module by import name
    r = dsreplay("fit", str(demos[0]), "--demonstration", "--plugin", "mydsmod", "--task",
                 "ep-spiral", "--out", str(tmp_path / "b"), "--no-report", "-q", env=env)
    assert r.returncode == 0, r.stderr
    # an entry point whose import registers nothing
    r = dsreplay("fit", str(demos[0]), "--demonstration", "--task", "broken",
                 "--out", str(tmp_path / "c"), "--no-report", env=env)
    one_line_error(r, "dsreplay.tasks:broken", "registered no task")


ERRORS = [
    (None, "missing.py", ["--plugin", "missing.py", "no such file"]),
    ("import numpy\nraise RuntimeError('boom')\n", "bad.py",
     ["bad.py", "import failed", "line 2", "boom"]),
    ("def f(:\n", "syntax.py", ["syntax.py", "SyntaxError"]),
    ("x = 1\n", "empty.py", ["empty.py", "registered no task"]),
    ("import not_a_real_module_xyz\n", "deps.py", ["deps.py", "not_a_real_module_xyz"]),
    (None, "no_such_module_xyz", ["no_such_module_xyz", "no such module"]),
]


@pytest.mark.parametrize(("source", "spec", "words"), ERRORS)
def test_plugin_errors_name_the_plugin(tmp_path: Path, source: str | None, spec: str,
                                       words: list[str], monkeypatch: pytest.MonkeyPatch
                                       ) -> None:
    if source is not None:
        (tmp_path / spec).write_text(source)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_plugin(spec)
    for w in words:
        assert w in str(info.value), str(info.value)


@pytest.mark.parametrize(("source", "spec", "words"), [ERRORS[0], ERRORS[1]])
def test_plugin_errors_are_one_line_at_the_cli(tmp_path: Path, source: str | None, spec: str,
                                               words: list[str]) -> None:
    if source is not None:
        (tmp_path / spec).write_text(source)
    pd.DataFrame({"t": [0.0, 0.1, 0.2], "x": 0.0, "y": 0.0, "z": 0.0}).to_csv(
        tmp_path / "log.csv", index=False)
    r = dsreplay("fit", "log.csv", "--plugin", spec, "--out", "o", cwd=tmp_path)
    one_line_error(r, *words)


def test_unknown_task_hints_at_plugin(tmp_path: Path) -> None:
    pd.DataFrame({"t": [0.0, 0.1, 0.2], "x": 0.0, "y": 0.0, "z": 0.0}).to_csv(
        tmp_path / "log.csv", index=False)
    r = dsreplay("fit", "log.csv", "--task", "spiral", "--out", "o", cwd=tmp_path)
    one_line_error(r, "unknown task 'spiral'", "--plugin", "dsreplay.tasks")


def test_loading_twice_and_replacing_a_name(tmp_path: Path) -> None:
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text(SPIRAL.format(name="twice-spiral"))
    b.write_text(SPIRAL.format(name="twice-spiral"))
    assert load_plugin(str(a)) == ["twice-spiral"]
    assert load_plugin(str(a)) == ["twice-spiral"]  # cached, not an error
    assert load_plugin(str(b)) == ["twice-spiral"]  # a new registration of the same name


def test_a_config_cannot_name_code_to_import() -> None:
    for layer in ({"task": {"plugin": "os"}}, {"plugins": ["os"]}):
        with pytest.raises(ConfigError):
            resolve([layer])
