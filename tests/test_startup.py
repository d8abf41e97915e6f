"""Start-up in proportion to the job (issue 10, item 4) and a complete ``timing_s`` (item 7).

What a command imports is read from ``python -X importtime`` of the real command (a
subprocess); no timing is asserted here (the figures are benchmarks/bench_fit.py's).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_aot import extension  # noqa: F401  (the fixture: the extension, built if need be)

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "datasets" / "polishing.mcap"

#: Libraries a command must not import unless it uses them.
HEAVY = ("scipy", "numba", "llvmlite", "rerun", "pandas", "pyarrow", "filterpy", "robosuite",
         "mujoco", "matplotlib")

STAGES = ("startup", "read", "prepare", "velocity", "replay", "analysis", "outputs")


def imported(*args: str, code: str | None = None, env: dict[str, str] | None = None
             ) -> set[str]:
    """Top-level packages imported by ``python -m dsreplay ARGS`` (or ``python -c CODE``)."""
    cmd = [sys.executable, "-X", "importtime",
           *(["-c", code] if code is not None else ["-m", "dsreplay", *args])]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "NO_COLOR": "1", **(env or {})}, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = set()
    for line in proc.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            name = line.rsplit("|", 1)[1].strip()
            if name and name != "package":
                names.add(name.split(".")[0])
    return names


@pytest.mark.parametrize("args", [("--help",), ("fit", "--help"), ("--version",)])
def test_help_imports_nothing_heavy(args: tuple[str, ...]) -> None:
    assert not imported(*args) & set(HEAVY)


def test_config_and_model_layers_import_nothing_heavy() -> None:
    """The DS, adaptation and velocity packages (what the configuration is built from) import
    numba, scipy and filterpy only when the velocity filter or the replay runs."""
    got = imported(code="import dsreplay.ds, dsreplay.adaptation, dsreplay.velocity; "
                        "from dsreplay.adaptation import Hyperparameters; "
                        "from dsreplay.ds import make_task; make_task('polishing')")
    assert not got & set(HEAVY)


def test_fit_timing_adds_up_and_nothing_compiles_twice(tmp_path: Path) -> None:
    """A fit's timing_s stages add up to its total (the process's age at the end); the second
    fit loads every numba kernel from numba's on-disk cache (none compiled and saved)."""
    env = {**os.environ, "NUMBA_DEBUG_CACHE": "1"}
    runs = []
    for name in ("first", "second"):
        proc = subprocess.run([sys.executable, "-m", "dsreplay", "fit", str(SAMPLE), "--out",
                               str(tmp_path / name), "-q"], cwd=ROOT, capture_output=True,
                              text=True, timeout=300, env=env, check=False)
        assert proc.returncode == 0, proc.stderr[-2000:]
        runs.append(proc)
        for f in ("results.json", "streams.parquet", "theta.parquet", "recording.rrd",
                  "report.html"):
            assert (tmp_path / name / f).stat().st_size > 0
    saved = [ln for ln in runs[1].stdout.splitlines() + runs[1].stderr.splitlines()
             if "[cache] data saved" in ln]
    assert not saved, saved
    tm = json.loads((tmp_path / "second" / "results.json").read_text())["timing_s"]
    assert set(STAGES) <= set(tm)
    assert all(tm[k] >= 0.0 for k in STAGES)
    gap = tm["total"] - sum(tm[k] for k in STAGES)
    # /proc's clock ticks are 10 ms; what is left out (the output folder made, the stage
    # calls themselves) is a few ms
    assert -0.05 <= gap <= 0.05 + 0.02 * tm["total"], tm


WARM_CHECK = """
import json, sys
from dsreplay.fitting import fit, resolve
from dsreplay.fitting.warmup import Warmup, logs_a_twist
from dsreplay.readers import open_log
from dsreplay.velocity import _loops
from dsreplay.adaptation import _fast
cfg = resolve([], "polishing", {"adaptation": {"epsilon": 0.1}})
with open_log(sys.argv[1]) as log:
    measured = logs_a_twist(log)
w = Warmup(cfg, lambda: cfg.build_task(("x", "y")), views=False, measured=measured)
w.join()
kernels = {"kf_forward": _loops.kf_forward, "rts_backward": _loops.rts_backward,
           "riccati_settle": _loops.riccati_settle, "steady_velocity": _loops.steady_velocity,
           "steady_velocity_back": _loops.steady_velocity_back,
           "windows_kernel": _fast.windows_kernel,
           "replay_kernel": _fast.replay_kernel}
warm = {k: len(v.signatures) for k, v in kernels.items()}
fr = fit(sys.argv[1], sets={"adaptation": {"epsilon": 0.1}})
print(json.dumps({"warm": warm, "errors": sorted(w.errors), "measured": measured,
                  "source": fr.streams.info["velocity_estimation"].get("source"),
                  "fit": {k: len(v.signatures) for k, v in kernels.items()}}))
"""


def test_warmup_loads_the_kernels_the_fit_uses() -> None:
    """The background start-up loads every compiled kernel of the velocity filter and the
    replay with the fit's own signatures: the fit adds none (nothing is loaded twice). The
    sample logs a twist: the warm-up filters a measured velocity, as the fit does."""
    proc = subprocess.run([sys.executable, "-c", WARM_CHECK, str(SAMPLE)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["errors"] == []
    assert got["measured"] and got["source"] == "measured", got
    assert all(n == 1 for n in got["warm"].values()), got
    assert got["fit"] == got["warm"], got


def test_package_names_are_the_functions_whatever_was_imported_first() -> None:
    """``from dsreplay.adaptation import replay`` is the function even after the submodule of
    the same name was imported (a lazy package attribute would be the module then)."""
    code = ("import dsreplay.adaptation.replay, dsreplay.velocity.api, types\n"
            "from dsreplay.adaptation import replay, make_windows\n"
            "from dsreplay.velocity import estimate_velocity\n"
            "assert not any(isinstance(f, types.ModuleType) for f in "
            "(replay, make_windows, estimate_velocity))\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]


AFTER_READ_CHECK = """
import json, os, sys, threading, time
from dsreplay.fitting import resolve
from dsreplay.fitting import warmup as W
cfg = resolve([], "polishing", {"adaptation": {"epsilon": 0.1}})
w = W.Warmup(cfg, lambda: cfg.build_task(("x", "y")), views=False, after_read=True)
w._done["read"].wait(120)  # the first step, during the read: numba and the stream kernels
time.sleep(0.3)
before = sorted(w.seconds)
numba_loaded = "numba" in sys.modules and "dsreplay.streams._kernels" in sys.modules
w.read_done()
w.ready("analysis")
# a fork while a step holds the step lock waits for the step to end
held, order = threading.Event(), []
def step():
    with W._STEP:
        held.set()
        time.sleep(0.2)
        order.append("step")
t = threading.Thread(target=step)
t.start()
held.wait()
pid = os.fork()
if pid == 0:
    os._exit(0)
order.append("fork")
os.waitpid(pid, 0)
t.join()
w.join()
print(json.dumps({"before": before, "steps": sorted(w.seconds), "errors": sorted(w.errors),
                  "order": order, "numba": numba_loaded}))
"""


def test_long_log_warmup_waits_for_the_read_and_forks_wait_for_a_step() -> None:
    """A long log's background start-up loads numba and the stream stage's kernels at once
    (during the read: the main thread finds them loaded when the read is over), then waits
    until the log is read before its other imports (they would stall the read's threads),
    leaves the kernels of the velocity filter and the replay to the main thread, and a fork
    (the analysis's workers) never happens in the middle of one of its steps."""
    proc = subprocess.run([sys.executable, "-c", AFTER_READ_CHECK], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["before"] == ["read"]
    assert got["numba"]
    assert got["steps"] == ["analysis", "outputs", "read", "tables"]
    assert got["errors"] == []
    assert got["order"] == ["step", "fork"]


NO_READ_DONE_CHECK = """
from dsreplay.fitting import resolve
from dsreplay.fitting import warmup as W
cfg = resolve([], "polishing", {"adaptation": {"epsilon": 0.1}})
w = W.Warmup(cfg, lambda: cfg.build_task(("x", "y")), views=False, after_read=True)
w.ready("velocity")
w.ready("analysis")
w.join()
print(sorted(w.seconds))
"""


def test_a_stage_that_never_said_read_done_does_not_hang() -> None:
    """A caller that skips :meth:`Warmup.read_done` (e.g. a stage run on streams it loaded
    itself) is past the read when it asks for a stage: the thread goes on, nothing waits
    forever (a full-suite run once hung there)."""
    proc = subprocess.run([sys.executable, "-c", NO_READ_DONE_CHECK], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == "['analysis', 'outputs', 'read', 'tables']"


SERIAL_TABLES_CHECK = """
import sys
from dsreplay.fitting import resolve
from dsreplay.fitting import warmup as W
cfg = resolve([], "polishing", {"adaptation": {"epsilon": 0.1}})
w = W.Warmup(cfg, lambda: cfg.build_task(("x", "y")), views=False, after_read=True)
w.read_done()
w.ready("tables")  # the analysis ran serially: no fork ever came
print("tables" in w.seconds)
"""


def test_the_tables_after_a_serial_analysis_do_not_wait_for_a_fork() -> None:
    """A long log's warm-up holds its tables' step until the analysis has forked; when the
    analysis ran in this process (a busy machine, one segment), asking for the tables
    lets it go instead of waiting for a fork or a join that never comes."""
    proc = subprocess.run([sys.executable, "-c", SERIAL_TABLES_CHECK], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == "True"


READ_STEP_CHECK = """
import json, sys, threading
class Who:
    names = {}
    def find_spec(self, name, path=None, target=None):
        if name in ("numba", "dsreplay.streams._kernels", "dsreplay.streams.load"):
            self.names.setdefault(name, threading.current_thread().name)
        return None
sys.meta_path.insert(0, Who())
from dsreplay.fitting import fit
fr = fit(sys.argv[1], sets={"adaptation": {"epsilon": 0.1}}, warm=True, views=False)
fr.warmup.join()
print(json.dumps({"who": Who.names, "steps": sorted(fr.warmup.seconds),
                  "errors": sorted(fr.warmup.errors)}))
"""


def test_numba_is_loaded_beside_the_open_and_the_read() -> None:
    """A fit with the background start-up imports numba and the stream stage's kernels on a
    thread begun before the log is opened (``ReadStep``), not on the main thread: the
    stream stage's modules the main thread imports to read the log import no numba."""
    proc = subprocess.run([sys.executable, "-c", READ_STEP_CHECK, str(SAMPLE)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["who"]["dsreplay.streams.load"] == "MainThread", got
    assert got["who"]["numba"] == "dsreplay-warmup-read", got
    assert got["who"]["dsreplay.streams._kernels"] == "dsreplay-warmup-read", got
    assert "read" in got["steps"] and got["errors"] == [], got


TABLES_CHECK = """
import json, sys
from dsreplay.fitting import resolve
from dsreplay.fitting import warmup as W
cfg = resolve([], "polishing", {"adaptation": {"epsilon": 0.1}})
class AtRerun:
    seen = {}
    def find_spec(self, name, path=None, target=None):
        if name == "rerun" and not self.seen:  # what was there when rerun's import began
            self.seen.update({m: m in sys.modules for m in ("pyarrow.parquet", "pandas")},
                             tables_ready=w._done["tables"].is_set())
        return None
sys.meta_path.insert(0, AtRerun())
w = W.Warmup(cfg, lambda: cfg.build_task(("x", "y")), views=True)
w.ready("tables")
w.join()
print(json.dumps({"at_rerun": AtRerun.seen, "rerun": "rerun" in sys.modules,
                  "errors": sorted(w.errors)}))
"""


def test_the_tables_are_ready_before_rerun_is_imported() -> None:
    """The outputs' imports come in two steps: pyarrow (with its pandas shim) for the
    tables, then rerun for the recording, so that the tables can be written meanwhile."""
    proc = subprocess.run([sys.executable, "-c", TABLES_CHECK], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["at_rerun"] == {"pyarrow.parquet": True, "pandas": True,
                               "tables_ready": True}, got
    assert got["rerun"] and got["errors"] == [], got


def imported_modules(*args: str, code: str | None = None) -> set[str]:
    """Every module (full dotted name) imported by ``python -m dsreplay ARGS`` or ``-c CODE``."""
    cmd = [sys.executable, "-X", "importtime",
           *(["-c", code] if code is not None else ["-m", "dsreplay", *args])]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_COLOR": "1"}, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return {line.rsplit("|", 1)[1].strip() for line in proc.stderr.splitlines()
            if line.startswith("import time:") and "|" in line}


def test_the_configuration_imports_no_compiler() -> None:
    """What the command imports before the fit begins (the configuration, with the stream
    stage's Limits and wrench options) leaves numba to the stages that run kernels."""
    got = imported_modules(code="import dsreplay.cli.main\n"
                                "from dsreplay.fitting import parse_set, resolve\n"
                                "resolve([], 'polishing', parse_set(['adaptation.epsilon=0.1']))")
    assert not {m.split(".")[0] for m in got} & {"numba", "llvmlite", "scipy"}


def test_a_fit_of_the_sample_imports_no_optimiser(tmp_path: Path) -> None:
    """The batch estimate's solver is numpy's and the wrench's quiet clusters are found with
    numpy: a fit whose estimates stay inside their bounds imports neither scipy.optimize nor
    scipy.spatial (0.4 s together); its metadata topic (std_msgs/String) is read without
    rosbags, whose typestore the fit then never builds."""
    got = imported_modules("fit", str(SAMPLE), "--out", str(tmp_path / "a"), "-q")
    assert not got & {"scipy.optimize", "scipy.spatial"}, sorted(got & {"scipy.optimize",
                                                                        "scipy.spatial"})
    assert not {m for m in got if m.split(".")[0] == "rosbags"}


def _blas_threads(env: dict[str, str]) -> int:
    """OpenBLAS' thread count in a fresh process that imports the command line, then numpy."""
    code = ("import dsreplay.cli.main, numpy; from threadpoolctl import threadpool_info; "
            "print(sum(i['num_threads'] for i in threadpool_info() "
            "if i['internal_api'] == 'openblas'))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, env=env, check=True)
    return int(proc.stdout.strip())


def test_the_command_line_runs_blas_on_one_thread_unless_told_otherwise() -> None:
    """OpenBLAS' idle workers spin after each call (CPU a fit does not use); a user's own
    ``OPENBLAS_NUM_THREADS`` wins."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    assert _blas_threads(env) == 1
    assert _blas_threads({**env, "OPENBLAS_NUM_THREADS": "2"}) == 2


MISSED = ("a kernel was called with types no export has: `dsreplay fit LOG -v` logs which "
          "(dsreplay.aot); `python -m dsreplay.aot harvest LOG --write`, then `make install`")


@pytest.mark.usefixtures("extension")
def test_a_fit_with_the_kernels_compiled_ahead_of_time_imports_no_numba(tmp_path: Path
                                                                         ) -> None:
    """With the extension of dsreplay.aot built and current, the whole fit of the sample (all
    outputs, the background start-up, the analysis) imports neither numba nor llvmlite, even
    to load a kernel; the results are the JIT's (tests/test_aot.py compares them byte for
    byte)."""
    got = imported("fit", str(SAMPLE), "--out", str(tmp_path / "out"), "-q",
                   env={"DSREPLAY_AOT": "1"})
    assert not got & {"numba", "llvmlite"}, MISSED
    assert {"dsreplay", "numpy"} <= got
    assert (tmp_path / "out" / "report.html").is_file()


@pytest.mark.slow
@pytest.mark.usefixtures("extension")
@pytest.mark.parametrize(("fmt", "task"), [("mcap", "pickplace"), ("ros1", "polishing"),
                                           ("ros2-sqlite3", "polishing"),
                                           ("ros2-mcap", "polishing")])
def test_fits_of_every_format_find_every_kernel_compiled(tmp_path: Path, fmt: str, task: str
                                                          ) -> None:
    """Logs as ``dsreplay simulate`` writes them (six topics, a measured twist among them), in
    each format: the fit's kernels are all exported for the arrays its readers hand over
    (a call of another type would import numba for the JIT)."""
    log = tmp_path / ("log.bag" if fmt == "ros1" else "log.mcap" if fmt == "mcap" else "log")
    proc = subprocess.run([sys.executable, "-m", "dsreplay", "simulate", "-o", str(log),
                           "--format", fmt, "--task", task, "--duration", "12", "--engine",
                           "kinematic", "--interactions", "2-9", "-q"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = imported("fit", str(log), "--out", str(tmp_path / "out"), "-q",
                   env={"DSREPLAY_AOT": "1"})
    assert not got & {"numba", "llvmlite"}, MISSED
