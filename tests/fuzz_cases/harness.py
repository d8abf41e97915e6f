"""A seeded, replayable fuzz harness for the whole command (open, inspect, fit).

A *case* is a JSON document: the format, the base log's recipe (``dsreplay simulate
--engine kinematic`` with a seed, short), and a list of mutations (truncate, flip bits,
splice another log in, zero a region, write a huge length field). ``draw_case(seed, index)``
makes the same case from the same numbers; ``mutate`` applies it to the base bytes.
``run_cases`` feeds cases to a worker subprocess under resource limits (address space and
CPU time) and a wall-clock timeout per case; the worker runs every stage through the CLI's
own functions (typer's runner), so exit codes and messages are the user's. Each stage's
outcome is one of:

* ``ok``: exit 0;
* ``clean``: exit 2 with one line ``dsreplay: error: ...`` on stderr;
* ``multiline``: exit 2 but a message of several lines;
* ``uncaught``: any other exit (a traceback), ``MemoryError`` included;
* ``hang`` / ``crash``: the worker passed the timeout, or died (then it is restarted).

A failing case is written to ``tests/fuzz_cases/<name>.json`` (``save_case``); the test
``tests/test_fuzz_pipeline.py`` re-runs every saved case.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

CASES_DIR = Path(__file__).resolve().parent
ROOT = CASES_DIR.parent.parent

#: Log formats: what ``dsreplay simulate --format`` writes, and tables made from its streams.
FORMATS = ("mcap", "ros1", "ros2-mcap", "ros2-sqlite3", "csv", "parquet")
MUTATIONS = ("truncate", "flip", "splice", "zero", "huge")
STAGES = ("open", "inspect", "fit")
OUTCOMES = ("ok", "clean", "multiline", "uncaught", "hang", "crash")

#: The base logs: ``simulate --engine kinematic``, short (the reproduction is 20 s at 100 Hz).
DEFAULT_BASE = {"duration": 20.0, "log_rate": 100.0, "seed": 0, "interactions": "3-12"}


def _suffix(fmt: str) -> str:
    return {"mcap": ".mcap", "ros1": ".bag", "csv": ".csv", "parquet": ".parquet"}.get(fmt, "")


def _write_table(src: Path, dst: Path) -> None:
    """A CSV/Parquet table of a simulated log's streams, columns as readers/tables.py reads."""
    import pandas as pd

    from dsreplay.streams.load import load_streams

    s, _rep = load_streams(src, {"extras": {"theta": "/dsreplay/theta",
                                            "mode": "/dsreplay/mode"}})
    cols: dict[str, Any] = {"t": s.t + s.t0}
    for j, a in enumerate("xyz"):
        cols[a] = s.position[:, j]
    for j, a in enumerate(("fx", "fy", "fz", "tx", "ty", "tz")):
        cols[a] = s.wrench[:, j]
    theta = s.extras.get("theta")
    if theta is not None:
        for j in range(np.shape(theta)[1]):
            cols[f"theta[{j}]"] = np.asarray(theta)[:, j]
    df = pd.DataFrame(cols)
    if dst.suffix == ".csv":
        df.to_csv(dst, index=False)
    else:
        df.to_parquet(dst, index=False)


def make_base(root: Path, fmt: str, base: dict[str, Any] | None = None) -> Path:
    """The base log of ``fmt`` under ``root`` (made once, then reused)."""
    b = {**DEFAULT_BASE, **(base or {})}
    tag = hashlib.sha256(json.dumps(b, sort_keys=True).encode()).hexdigest()[:10]
    path = root / f"base-{tag}-{fmt}{_suffix(fmt)}"
    if path.exists():
        return path
    from dsreplay.sim.run import run_simulation, sim_config

    cfg = sim_config("polishing", float(b["duration"]), "LWR4", None, str(b["interactions"]),
                     int(b["seed"]), True, {"log_rate": float(b["log_rate"])})
    if fmt in ("csv", "parquet"):
        src = make_base(root, "mcap", base)
        _write_table(src, path)
        return path
    run_simulation(cfg, path, engine="kinematic", format=fmt)  # type: ignore[arg-type]
    return path


def storage(path: Path) -> Path:
    """The file holding the bytes: the log itself, or the storage file of a bag folder."""
    if path.is_dir():
        return next(p for p in sorted(path.iterdir()) if p.suffix in (".mcap", ".db3"))
    return path


def draw_case(seed: int, index: int, formats: Iterable[str] = FORMATS,
              base: dict[str, Any] | None = None) -> dict[str, Any]:
    """Case ``index`` of run ``seed``: a format, 1-3 mutations, positions as fractions."""
    rng = np.random.default_rng([seed, index])
    fmts = list(formats)
    fmt = fmts[int(rng.integers(len(fmts)))]
    muts = []
    for _ in range(int(rng.integers(1, 4))):
        op = MUTATIONS[int(rng.integers(len(MUTATIONS)))]
        if op == "truncate":
            muts.append({"op": op, "at": float(rng.uniform(0.02, 1.0))})
        elif op == "flip":
            muts.append({"op": op, "bits": [[float(rng.random()), int(rng.integers(8))]
                                            for _ in range(int(rng.integers(1, 9)))]})
        elif op == "splice":
            muts.append({"op": op, "at": float(rng.random()), "donor": str(
                fmts[int(rng.integers(len(fmts)))]), "from": float(rng.random())})
        elif op == "zero":
            muts.append({"op": op, "at": float(rng.random()),
                         "length": int(rng.integers(1, 4096))})
        else:
            width = int(rng.choice([2, 4, 8]))
            values = [2 ** (8 * width) - 1, 2 ** (8 * width - 1), 2 ** (8 * width - 2) + 12345]
            muts.append({"op": op, "at": float(rng.random()), "width": width,
                         "value": values[int(rng.integers(3))]})
    return {"name": f"s{seed}-{index}", "format": fmt, "base": {**DEFAULT_BASE, **(base or {})},
            "mutations": muts}


def mutate(data: bytes, case: dict[str, Any], donor: Callable[[str], bytes]) -> bytes:
    """Apply the case's mutations, in order, to ``data``."""
    buf = bytearray(data)
    for m in case["mutations"]:
        n = max(len(buf), 1)
        pos = min(int(m.get("at", 0.0) * n), len(buf))
        op = m["op"]
        if op == "truncate":
            del buf[pos:]
        elif op == "flip":
            for frac, bit in m["bits"]:
                i = min(int(frac * n), len(buf) - 1)
                if i >= 0:
                    buf[i] ^= 1 << int(bit)
        elif op == "splice":
            other = donor(str(m["donor"]))
            buf = buf[:pos] + bytearray(other[int(m["from"] * len(other)):])
        elif op == "zero":
            end = min(pos + int(m["length"]), len(buf))
            buf[pos:end] = bytes(end - pos)
        elif op == "huge":
            w = int(m["width"])
            raw = int(m["value"]).to_bytes(w, "little")
            buf[pos:pos + w] = raw
        else:
            raise ValueError(f"unknown mutation {op!r}")
    return bytes(buf)


def materialize(case: dict[str, Any], root: Path, work: Path) -> Path:
    """Write the case's mutated log under ``work``; returns its path."""
    fmt = case["format"]
    base = make_base(root, fmt, case.get("base"))
    cache: dict[str, bytes] = {}

    def donor(f: str) -> bytes:
        if f not in cache:
            cache[f] = storage(make_base(root, f, case.get("base"))).read_bytes()
        return cache[f]

    blob = mutate(storage(base).read_bytes(), case, donor)
    target = work / f"case{_suffix(fmt)}"
    if target.exists():
        shutil.rmtree(target) if target.is_dir() else target.unlink()
    if base.is_dir():
        shutil.copytree(base, target)
        (target / storage(base).name).write_bytes(blob)
    else:
        target.write_bytes(blob)
    return target


# --- the worker ---------------------------------------------------------------------------

#: Lines a library prints to stderr by itself, not part of dsreplay's message: none known
#: (mcap_ros2's rosidl parser prints before it raises; dsreplay/readers/decode.py keeps that
#: off stderr). A line here would count as clean; keep the tuple empty unless unavoidable.
KNOWN_CHATTER: tuple[str, ...] = ()


def classify(exit_code: int, stderr: str, exc: BaseException | None) -> tuple[str, str]:
    """Outcome and a one-line detail of one CLI invocation."""
    lines = [x for x in stderr.splitlines() if x.strip()]
    if exc is not None and not isinstance(exc, SystemExit):
        return "uncaught", f"{type(exc).__name__}: {str(exc)[:300]}"
    if exit_code == 0:
        return "ok", ""
    errs = [x for x in lines if not x.startswith(("[", *KNOWN_CHATTER))]  # [: progress
    if exit_code == 2 and any(x.startswith("dsreplay: error:") for x in errs):
        if len(errs) == 1:
            return "clean", errs[0][:300]
        return "multiline", " | ".join(errs)[:300]
    return "uncaught", f"exit {exit_code}: {' | '.join(lines[-3:])[:300]}"


def run_stages(log: Path, out: Path) -> dict[str, tuple[str, str]]:
    """open (inspect --json), inspect, fit --no-report of one log, through the CLI."""
    from typer.testing import CliRunner

    from dsreplay.cli.main import app

    runner = CliRunner()
    res: dict[str, tuple[str, str]] = {}
    argv = {"open": ["inspect", str(log), "--json"], "inspect": ["inspect", str(log)],
            "fit": ["fit", str(log), "--out", str(out), "--no-report", "-q"]}
    for stage in STAGES:
        try:
            r = runner.invoke(app, argv[stage])
            res[stage] = classify(r.exit_code, r.stderr, r.exception)
        except MemoryError as exc:  # the runner itself may run out
            res[stage] = ("uncaught", f"MemoryError: {exc}")
    return res


def worker_main(root: str, mem_mb: int, cpu_s: int) -> None:
    """Read case JSON lines on stdin, answer result JSON lines on stdout."""
    if mem_mb > 0:
        lim = mem_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
    os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(root) / "numba-cache"))
    out_stream = sys.stdout
    sys.stdout = sys.stderr
    warm = Path(tempfile.mkdtemp(prefix="warm-", dir=root))
    bases = sorted(Path(root).glob("base-*-mcap.mcap"))
    if bases:  # imports and JIT compilation outside the per-case timer
        run_stages(bases[0], warm / "out")
    shutil.rmtree(warm, ignore_errors=True)
    out_stream.write(json.dumps({"ready": True}) + "\n")
    out_stream.flush()
    for line in sys.stdin:
        case = json.loads(line)
        t0 = time.perf_counter()
        work = Path(tempfile.mkdtemp(prefix="case-", dir=root))
        _soft, hard = resource.getrlimit(resource.RLIMIT_CPU)
        used = int(resource.getrusage(resource.RUSAGE_SELF).ru_utime
                   + resource.getrusage(resource.RUSAGE_SELF).ru_stime)
        if cpu_s > 0:
            resource.setrlimit(resource.RLIMIT_CPU, (used + cpu_s, hard))
        try:
            log = materialize(case, Path(root), work)
            res = run_stages(log, work / "out")
        except MemoryError as exc:
            res = {s: ("uncaught", f"MemoryError: {exc}") for s in STAGES}
        finally:
            shutil.rmtree(work, ignore_errors=True)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        out_stream.write(json.dumps({"name": case["name"], "stages": res,
                                     "seconds": time.perf_counter() - t0,
                                     "max_rss_mb": rss}) + "\n")
        out_stream.flush()


@dataclass
class Runner:
    """A worker subprocess under limits, restarted after a hang or a crash."""

    root: Path
    timeout: float = 60.0
    mem_mb: int = 3072
    cpu_s: int = 60
    proc: subprocess.Popen[str] | None = None
    warmup: float = 600.0  # imports and JIT compilation, before the first case
    results: list[dict[str, Any]] = field(default_factory=list)

    def _start(self) -> subprocess.Popen[str]:
        code = ("import sys; sys.path[:0] = [sys.argv[1], sys.argv[2]]; "
                "from fuzz_cases.harness import worker_main; "
                "worker_main(sys.argv[3], int(sys.argv[4]), int(sys.argv[5]))")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        return subprocess.Popen(
            [sys.executable, "-c", code, str(ROOT), str(ROOT / "tests"), str(self.root),
             str(self.mem_mb), str(self.cpu_s)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, text=True, env=env, cwd=str(self.root))

    def run(self, case: dict[str, Any]) -> dict[str, Any]:
        import selectors

        if self.proc is None or self.proc.poll() is not None:
            self.proc = self._start()
            assert self.proc.stdout is not None
            sel = selectors.DefaultSelector()
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            ready = sel.select(self.warmup)
            sel.close()
            if not ready or not self.proc.stdout.readline():
                self.close()
                raise RuntimeError(f"the fuzz worker did not start within {self.warmup} s")
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(case) + "\n")
        self.proc.stdin.flush()
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        t0 = time.perf_counter()
        ready = sel.select(self.timeout)
        sel.close()
        line = self.proc.stdout.readline() if ready else ""
        if line:
            res: dict[str, Any] = json.loads(line)
        else:
            try:
                code = self.proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                code = None
            self.close()
            kind = "hang" if code is None or code == -signal.SIGXCPU else "crash"
            res = {"name": case["name"], "seconds": time.perf_counter() - t0,
                   "stages": {s: (kind, "") for s in STAGES}}
        res["case"] = case
        self.results.append(res)
        return res

    def close(self) -> None:
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait()
            self.proc = None

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def failed(res: dict[str, Any]) -> bool:
    return any(o not in ("ok", "clean") for o, _d in res["stages"].values())


def tally(results: Iterable[dict[str, Any]]) -> dict[str, dict[str, int]]:
    out = {s: dict.fromkeys(OUTCOMES, 0) for s in STAGES}
    for r in results:
        for s, (o, _d) in r["stages"].items():
            out[s][o] += 1
    return out


def save_case(res: dict[str, Any], where: Path = CASES_DIR) -> Path:
    """Write a failing case for the replay test (the case plus what it did)."""
    case = dict(res["case"])
    case["found"] = {s: list(v) for s, v in res["stages"].items()}
    path = where / f"{case['name']}.json"
    path.write_text(json.dumps(case, indent=1) + "\n")
    return path


def saved_cases(where: Path = CASES_DIR) -> Iterator[dict[str, Any]]:
    for p in sorted(where.glob("*.json")):
        yield json.loads(p.read_text())


def prepare(root: Path, formats: Iterable[str] = FORMATS,
            base: dict[str, Any] | None = None) -> None:
    """Make the base logs (once) before a worker reads them."""
    for fmt in formats:
        make_base(root, fmt, base)


__all__ = ["FORMATS", "MUTATIONS", "OUTCOMES", "STAGES", "Runner", "classify", "draw_case",
           "failed", "make_base", "materialize", "mutate", "prepare", "run_stages", "save_case",
           "saved_cases", "storage", "tally"]
