"""The kernels compiled ahead of time (dsreplay.aot) against numba's JIT of the same source.

The suite runs the JIT path (tests/conftest.py sets ``DSREPLAY_AOT=0``); here every kernel
call of real work -- the stream stage on the hostile inputs of tests/test_validate_fast.py,
a load through tf, whole fits of datasets/polishing.mcap and pickplace.mcap with all outputs
-- is made twice, by the JIT dispatcher and by the export of the built extension for the
same argument types, on the same arrays (restored in between), and the results and every
array the kernel wrote must be equal to the bit. Also: every export was called at least
once, the GIL is released where the kernel says ``nogil``, numba's error model is kept (a
ZeroDivisionError where the JIT raises one), and a fit with the extension imports no numba
and gives the JIT's results, one with it missing or stale gives them too.

The session fixture builds the extension if it is not current (about a minute).
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from dsreplay import aot
from dsreplay.aot.build import build
from dsreplay.aot.signatures import SIGNATURES

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "datasets" / "polishing.mcap"
PICKPLACE = ROOT / "datasets" / "pickplace.mcap"

#: the names other modules bind the tf kernels under at import
ALIASES = {"dsreplay.streams._tfkernels": ("dsreplay.streams.tf",)}


@pytest.fixture(scope="session")
def extension() -> ModuleType:
    """The current extension (built here if it is not)."""
    if build(quiet=True) is None:
        msg = "the extension cannot be built here (numba.pycc or a C compiler missing?)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    module = aot.load(respect_env=False)
    assert module is not None
    return module


def _bits(a: Any, b: Any) -> bool:
    """Equal to the bit (arrays: dtype, shape, bytes; tuples element-wise; scalars by repr,
    so that NaN equals NaN and -0.0 differs from 0.0)."""
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(map(_bits, a, b))
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes())
    return type(a) is type(b) and repr(a) == repr(b)


#: kernels returning (values, ok) whose values are np.empty's garbage when not ok (their
#: callers then take numpy's path)
UNDEFINED_WHEN_NOT_OK = {"dsreplay.streams._kernels.block_spread"}


#: the part of an argument a kernel writes, where threads write the rest of it at once
#: (held_velocity: out[a:b] of the outputs' threads); only that part is restored and compared
REGIONS = {"dsreplay.outputs._kernels.held_velocity":
           lambda args: {10: slice(args[8], args[9])}}


class Twin:
    """Each call of a JIT kernel also run by its export; what differed, and what ran."""

    def __init__(self, ext: ModuleType) -> None:
        self.ext = ext
        self.calls: dict[str, int] = defaultdict(int)
        self.unexported: dict[str, set[tuple[Any, ...]]] = defaultdict(set)
        self.errors: list[str] = []
        self.relaxed: set[str] = set()

    def export(self, qualname: str, args: tuple[Any, ...], *, fastmath: bool = False) -> Any:
        """The export a call with ``args`` runs (as :class:`dsreplay.aot.Kernel` picks it)."""
        key = tuple(aot._key(a) for a in args)
        modname, name = qualname.rsplit(".", 1)
        exports = [(tuple(sig.split()), getattr(self.ext, aot.symbol(modname, name, i)))
                   for i, (sig, _ret) in enumerate(SIGNATURES.get(qualname, ()))]
        found = aot.match(exports, key, exact_only=fastmath)
        if found is None:
            self.unexported[qualname].add(key)
        elif not any(sig == key for sig, _ in exports):
            self.relaxed.add(qualname)
        return found

    def wrap(self, qualname: str, jit: Any) -> Any:
        fastmath = bool(jit.targetoptions.get("fastmath"))

        def twin(*args: Any) -> Any:
            compiled = self.export(qualname, args, fastmath=fastmath)
            if compiled is None or self.calls[qualname] >= 6:
                return jit(*args)
            self.calls[qualname] += 1
            regions = REGIONS.get(qualname, lambda _args: {})(args)
            seen = [a[regions[i]] if i in regions else a for i, a in enumerate(args)]
            before = [a.copy() if isinstance(a, np.ndarray) else a for a in seen]
            got_jit = jit(*args)
            after_jit = [a.copy() if isinstance(a, np.ndarray) else a for a in seen]
            for a, b in zip(seen, before, strict=True):
                if isinstance(a, np.ndarray) and a.flags.writeable:
                    a[...] = b
            got_aot = compiled(*args)
            a_jit, a_aot = got_jit, got_aot
            if qualname in UNDEFINED_WHEN_NOT_OK and not got_jit[1]:
                a_jit, a_aot = got_jit[1], got_aot[1]  # np.empty left as it was
            if not _bits(a_jit, a_aot):
                self.errors.append(f"{qualname}: results differ")
            for i, (a, b) in enumerate(zip(seen, after_jit, strict=True)):
                if isinstance(a, np.ndarray) and not _bits(a, b):
                    self.errors.append(f"{qualname}: argument {i} written differently")
            return got_jit
        return twin


@contextmanager
def twins(ext: ModuleType) -> Iterator[Twin]:
    """Every exported kernel's module name bound to its :class:`Twin` wrapper."""
    t = Twin(ext)
    saved: list[tuple[ModuleType, str, Any]] = []
    for qualname in SIGNATURES:
        modname, name = qualname.rsplit(".", 1)
        module = importlib.import_module(modname)
        jit = getattr(module, name)
        assert hasattr(jit, "py_func"), f"{qualname} is not numba's dispatcher here"
        wrapper = t.wrap(qualname, jit)
        for holder in (module, *(importlib.import_module(m) for m in ALIASES.get(modname, ()))):
            if getattr(holder, name, None) is jit:
                saved.append((holder, name, jit))
                setattr(holder, name, wrapper)
    try:
        yield t
    finally:
        for holder, name, jit in saved:
            setattr(holder, name, jit)


def _stream_stage() -> None:
    """tests/test_validate_fast.py's hostile inputs through the stream stage."""
    import test_validate_fast as tvf

    from dsreplay.streams import align, validate, wrench

    for i, (_case, kw) in enumerate(tvf.CASES.items()):
        inp = tvf.hostile(100 + i, **kw)  # type: ignore[arg-type]
        for opts in (tvf.OPTIONS["none"], tvf.OPTIONS["auto"]):
            try:
                w = wrench.prepare_wrench(inp.wrench, None, "base", opts)
                streams, _ = align.align(replace(inp, wrench=w[0]))
                validate.validate_streams(streams, None)
                validate.validate_streams(streams, {"jump": 0.02, "force": 30.0,
                                                    "torque": 3.0, "fill": 0.5})
            except Exception as exc:  # a DataError of the case itself: the calls counted
                if type(exc).__name__ != "DataError":
                    raise


def _tf_load(tmp: Path) -> None:
    sys.path.insert(0, str(ROOT / "datasets" / "tf"))
    from make_tf_log import read_source, write_tf_log

    from dsreplay.streams.load import load_streams
    from dsreplay.streams.select import StreamConfig

    path = tmp / "tf"
    write_tf_log(path, read_source(SAMPLE, 4), "ros2")
    for base in ("base_link", "link3"):
        load_streams(path, StreamConfig(pose_frame="tool0", base_frame=base, wrench="/ft",
                                        wrench_bias="auto"))
    from dsreplay.readers import open_log
    from dsreplay.streams.tf import read_tf

    with open_log(path) as log:
        tree = read_tf(log)
    clock = tree.clock("tool0", "base_link")
    between = (clock[:-1] + np.diff(clock) // 3)[::7]  # between the samples: interpolated
    tree.lookup("tool0", "base_link", between)
    tree.lookup("link3", "link6", between)  # the base below the child: the relative transform


def _fit(log: Path, out: Path) -> None:
    from typer.testing import CliRunner

    from dsreplay.cli.main import app

    res = CliRunner().invoke(app, ["fit", str(log), "--out", str(out), "-q",
                                   "--set", "analysis.workers=1"])
    assert res.exit_code == 0, res.output


@pytest.mark.slow
def test_every_export_is_its_jit_twin_bit_for_bit(extension: ModuleType, tmp_path: Path
                                                  ) -> None:
    with twins(extension) as t:
        _stream_stage()
        _tf_load(tmp_path)
        _fit(SAMPLE, tmp_path / "polishing")
        _fit(PICKPLACE, tmp_path / "pickplace")
        from dsreplay.outputs import _kernels as out_kernels

        out_kernels._warm_kernels()  # the outputs' read-only and strided variants
    assert not t.errors, t.errors
    never = sorted(set(SIGNATURES) - set(t.calls) - {"dsreplay.ds._compiled._polishing_loop"})
    assert not never, f"exports no call reached: {never}"
    fit_kernels = {"dsreplay.velocity._loops.steady_velocity",
                   "dsreplay.adaptation._fast.replay_kernel",
                   "dsreplay.outputs._kernels.held_velocity"}
    assert not fit_kernels & set(t.unexported), dict(t.unexported)


def test_the_polishing_loop_is_the_ufunc_bit_for_bit(extension: ModuleType) -> None:
    """ds/_compiled.py's loop (what the extension holds instead of the generalised ufunc) on
    broadcast inputs, NaN and inf among them."""
    from dsreplay.ds import _compiled

    assert not _compiled.KERNELS.compiled  # the JIT path here: polishing_field is the ufunc
    aot_field = _compiled._aot_field
    saved = _compiled.KERNELS.aot
    _compiled.KERNELS.aot = extension
    try:
        rng = np.random.default_rng(5)
        for shape_x, shape_t in (((2000, 2), (5,)), ((40, 1, 2), (30, 5)), ((7, 2), (7, 5))):
            x = rng.normal(scale=0.3, size=shape_x)
            th = np.abs(rng.normal(size=shape_t)) + 0.05
            x.flat[3] = np.nan
            th.flat[2] = np.inf
            cx, cy, a, b, phi = (th[..., i] for i in range(5))
            shape = np.broadcast_shapes(x.shape[:-1], th.shape[:-1])
            args = (x[..., 0], x[..., 1], cx, cy, np.cos(phi), np.sin(phi), 1.0 / a, 1.0 / b,
                    a, b, 1.5, 2.0, 1.0, 0.2)
            ref, got = np.empty((*shape, 2)), np.empty((*shape, 2))
            with np.errstate(invalid="ignore"):
                _compiled.polishing_field(*args, ref[..., 0], ref[..., 1])
            aot_field(*args, got[..., 0], got[..., 1])
            assert _bits(ref, got), shape
    finally:
        _compiled.KERNELS.aot = saved


def test_the_python_error_model_is_kept(extension: ModuleType) -> None:
    """velocity/_loops compiles with numba's default error model: a division by zero raises
    there, and does in the export too."""
    from dsreplay.velocity import _loops

    y = np.zeros(8)
    args = (np.ones(10), 0, 0.0, y, np.zeros(3), np.zeros(2), 0.5, np.zeros(2),
            np.eye(2), np.zeros(8), 6, np.zeros((2, 2)), 1)
    tw = Twin(extension)
    compiled = tw.export("dsreplay.velocity._loops.steady_velocity", args)
    if compiled is None:  # argument 0 strided in the fit's signature
        z = np.ones(20)[::2]
        args = (z, *args[1:9], np.zeros(16)[::2], *args[10:])
        compiled = tw.export("dsreplay.velocity._loops.steady_velocity", args)
    assert compiled is not None, dict(tw.unexported)
    with pytest.raises(ZeroDivisionError):
        _loops.steady_velocity(*args)
    with pytest.raises(ZeroDivisionError):
        compiled(*args)


def _gaps_while(fn: Any) -> tuple[float, float]:
    """(the longest stretch the main thread could not run, the call's duration) while ``fn``
    runs on another thread."""
    done = threading.Event()

    def run() -> None:
        fn()
        done.set()

    th = threading.Thread(target=run)
    last = time.perf_counter()
    start = last
    worst = 0.0
    th.start()
    while not done.is_set():
        now = time.perf_counter()
        worst = max(worst, now - last)
        last = now
    th.join()
    return worst, time.perf_counter() - start


def test_nogil_kernels_release_the_gil(extension: ModuleType) -> None:
    """The export of a ``nogil`` kernel (the stream stage's running median of five) lets the
    main thread run while it works; an export without (the tf composition) holds the GIL: the
    measure tells the two apart."""
    rng = np.random.default_rng(0)
    n = 3_000_000
    t, x = np.cumsum(rng.random(n)), rng.normal(size=(n, 3))
    spikes = Twin(extension).export("dsreplay.streams._kernels.spikes", (t, x, 0.05, 10.0))
    assert spikes is not None
    p, q = rng.normal(size=(n, 3)), rng.normal(size=(n, 4))
    pe, qe = rng.normal(size=(1, 3)), rng.normal(size=(1, 4))
    compose = Twin(extension).export("dsreplay.streams._tfkernels._compose", (p, q, pe, qe))
    assert compose is not None
    free, took = min(_gaps_while(lambda: spikes(t, x, 0.05, 10.0)) for _ in range(2))
    held, took_c = max(_gaps_while(lambda: [compose(p, q, pe, qe) for _ in range(4)])
                       for _ in range(2))
    assert free < 0.5 * took, (free, took)
    assert held > 0.5 * took_c / 4, (held, took_c)  # about one call's time


FIT_PROBE = """
import atexit, json, sys
def report():
    import dsreplay.aot as aot
    print("PROBE " + json.dumps({"numba": sorted(m for m in ("numba", "llvmlite")
                                                   if m in sys.modules),
                                  "aot": aot.enabled()}), file=sys.stderr)
atexit.register(report)
sys.argv = ["dsreplay", *sys.argv[1:]]
from dsreplay.cli.main import main
main()
"""


def fit_probe(log: Path, out: Path, env: dict[str, str], *extra: str) -> dict[str, Any]:
    """``dsreplay fit`` in a fresh interpreter; what it imported and its results."""
    proc = subprocess.run([sys.executable, "-c", FIT_PROBE, "fit", str(log), "--out",
                           str(out), "-q", *extra], env={**os.environ, **env},
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [s for s in proc.stderr.splitlines() if s.startswith("PROBE ")][-1]
    got: dict[str, Any] = json.loads(line[6:])
    results = json.loads((out / "results.json").read_text())
    results.pop("timing_s", None)
    got["results"] = json.dumps(results, sort_keys=True).replace(str(out), "OUT")
    got["theta"] = (out / "theta.parquet").read_bytes()
    return got


STALE = """
import sys
import dsreplay.aot as aot
real = aot.stamp()
# sources changed since the build, yet the file name (the stamp's first 16 hex digits) the
# same: the module's own stamp() tells
aot._STATE["stamp"] = real[:16] + ("0" if real[-1] != "0" else "1") * 48
exec(compile({probe!r}, "probe", "exec"))
"""


@pytest.mark.slow
def test_fits_with_stale_or_missing_extension_give_the_same_results(
        extension: ModuleType, tmp_path: Path) -> None:
    """With the extension: no numba in the process; without it (DSREPLAY_AOT=0) or with a stale
    one (a file of the current name whose module holds another stamp): numba's JIT, and the
    same results to the byte."""
    on = fit_probe(SAMPLE, tmp_path / "aot", {"DSREPLAY_AOT": "1"})
    assert on["aot"] and on["numba"] == [], on["numba"]
    off = fit_probe(SAMPLE, tmp_path / "jit", {"DSREPLAY_AOT": "0"})
    assert not off["aot"] and "numba" in off["numba"]
    code = STALE.format(probe=FIT_PROBE)
    out = tmp_path / "stale"
    proc = subprocess.run([sys.executable, "-c", code, "fit", str(SAMPLE), "--out", str(out),
                           "-q"], env={**os.environ, "DSREPLAY_AOT": "1"},
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    probe = json.loads([s for s in proc.stderr.splitlines() if s.startswith("PROBE ")][-1][6:])
    assert not probe["aot"] and "numba" in probe["numba"]
    stale = json.loads((out / "results.json").read_text())
    stale.pop("timing_s", None)
    for got in (off, {"results": json.dumps(stale, sort_keys=True).replace(str(out), "OUT"),
                      "theta": (out / "theta.parquet").read_bytes()}):
        assert got["results"].replace("jit", "aot") == on["results"].replace("jit", "aot")
        assert got["theta"] == on["theta"]


def test_a_call_no_export_takes_falls_back_to_numba(extension: ModuleType) -> None:
    """A float32 input (no export): the module's kernels become numba's dispatchers, the
    result is the JIT's."""
    code = """
import io, logging, sys, numpy as np
log = io.StringIO()
logging.basicConfig(level=logging.INFO, stream=log)
from dsreplay.streams import _kernels
assert _kernels.KERNELS.compiled and "numba" not in sys.modules
x = np.linspace(0, 1, 30, dtype=np.float32).reshape(10, 3)
a = _kernels.out_of_range_rows(np.ascontiguousarray(x, dtype=np.float64), 0.5)
b = _kernels.out_of_range_rows(x, 0.5)
assert "numba" in sys.modules and not _kernels.KERNELS.compiled
assert "out_of_range_rows: no export for f4:2C f8" in log.getvalue(), log.getvalue()
assert hasattr(_kernels.out_of_range_rows, "py_func")  # the module's global: the dispatcher
assert (a == b).all() and a.sum() > 0
print("ok")
"""
    proc = subprocess.run([sys.executable, "-c", code], env={**os.environ, "DSREPLAY_AOT": "1"},
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr[-2000:]


BLOCK_PYCC = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name == "numba.pycc":
            raise ImportError("numba.pycc blocked by the test")
sys.meta_path.insert(0, Block())
"""


def test_a_build_that_cannot_compile_says_so_and_leaves_the_jit_path(tmp_path: Path) -> None:
    """No numba.pycc (deprecated upstream) in the build's child: the build prints why, exits
    0 (make install goes on), writes nothing, and the kernels stay on numba's JIT."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(BLOCK_PYCC)
    before = sorted(p.name for p in aot.PACKAGE_DIR.iterdir())
    env = {**os.environ, "PYTHONPATH": str(site), "DSREPLAY_AOT": "1"}
    code = ("from dsreplay.aot import build as b; import sys; "
            "b.current = lambda: None; sys.exit(0 if b.build() is None else 3)")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "not built" in proc.stderr and "numba.pycc blocked" in proc.stderr
    assert sorted(p.name for p in aot.PACKAGE_DIR.iterdir()) == before


def test_the_listed_signatures_cover_what_a_fit_calls() -> None:
    """``python -m dsreplay.aot harvest`` (the fit of the sample on numba's JIT, every kernel
    call from Python recorded): an export takes each signature it finds (a kernel whose
    arguments changed needs a harvest), and signatures.py is what a harvest writes."""
    from dsreplay.aot import harvest

    found = harvest.harvest([str(SAMPLE)], [])
    assert {"dsreplay.streams._kernels.spikes", "dsreplay.velocity._loops.steady_velocity",
            "dsreplay.adaptation._fast.replay_kernel"} <= set(found)
    missing = {}
    for qualname, sigs in found.items():
        modname, name = qualname.rsplit(".", 1)
        fastmath = bool(getattr(importlib.import_module(modname), name).targetoptions.get(
            "fastmath"))
        exports = [(tuple(a.split()), a) for a, _ret in SIGNATURES.get(qualname, ())]
        for args, _ret in sigs:
            if aot.match(exports, tuple(args.split()), exact_only=fastmath) is None:
                missing.setdefault(qualname, []).append(args)
    assert not missing, f"run python -m dsreplay.aot harvest ... --write: {missing}"
    assert harvest.render(harvest.merged({})) == (  # the file is what harvest writes
        Path(aot.PACKAGE_DIR) / "signatures.py").read_text()


def test_an_export_for_any_layout_takes_other_layouts_bit_for_bit(extension: ModuleType
                                                                   ) -> None:
    """An export compiled for 'A' (any strides) runs calls of other layouts (Fortran order,
    negative strides, read-only), bit-equal to the JIT's specialisation for them; a fast-math
    kernel (the replay) only runs its exact signatures."""
    from dsreplay.outputs import _kernels as out

    t = Twin(extension)
    rng = np.random.default_rng(9)
    base = rng.normal(size=(3000, 3))
    base[::97, 1] = np.nan
    frozen = np.asfortranarray(base)
    frozen.flags.writeable = False
    edges = np.arange(0, 3001, 250, dtype=np.int64)
    for v in (np.asfortranarray(base), base[::-1], frozen, base[:, ::-2]):
        for name, args in (("fixed_bucket_envelope", (v, 7)), ("nan_extremes", (v,)),
                           ("float32_scan", (v, 3)),
                           ("edge_bucket_envelope_block", (v, edges)),
                           ("edge_bucket_envelope", (v[:, 0], edges))):
            qualname = f"dsreplay.outputs._kernels.{name}"
            t.wrap(qualname, getattr(out, name))(*args)
            assert t.calls[qualname], (qualname, [aot._key(a) for a in args])
    from dsreplay.streams import _kernels as streams

    times = np.cumsum(rng.random(3000))
    for v in (np.asfortranarray(base), base[::-1], base[:, ::-1]):
        for name, args in (("spikes", (times, v, 0.05, 10.0)), ("pose_flags", (v, 1.5)),
                           ("out_of_range_rows", (v, 1.0)),
                           ("split_pose", (np.asfortranarray(rng.normal(size=(50, 7))),
                                           np.arange(3, dtype=np.int64), 3))):
            qualname = f"dsreplay.streams._kernels.{name}"
            t.wrap(qualname, getattr(streams, name))(*args)
            assert t.calls[qualname], (qualname, [aot._key(a) for a in args])
    assert not t.errors, t.errors
    assert {"dsreplay.outputs._kernels.fixed_bucket_envelope",
            "dsreplay.streams._kernels.spikes"} <= t.relaxed
    replay_args = SIGNATURES["dsreplay.adaptation._fast.replay_kernel"][0][0].split()
    assert Twin(extension).export("dsreplay.adaptation._fast.replay_kernel",
                                  tuple(np.zeros((2, 2, 2), order="F") if k == "f8:3C" else
                                        np.zeros(2) if k == "f8:1C" else 0.0 if k == "f8" else
                                        np.zeros(2, dtype=np.int64) if k == "i8:1C" else
                                        np.zeros((2, 2), dtype=np.int64) if k == "i8:2C" else
                                        np.zeros(2, dtype=np.bool_) if k == "b1:1C" else
                                        np.zeros((2, 2)) if k == "f8:2C" else
                                        True if k == "b1" else 0
                                        for k in replay_args), fastmath=True) is None


def test_the_extension_is_found_in_the_cache_directory(extension: ModuleType, tmp_path: Path
                                                        ) -> None:
    """Where the package directory is not writable the build writes to the cache directory
    (``$XDG_CACHE_HOME/dsreplay/aot``), and a fit finds the extension there."""
    import shutil

    from dsreplay.aot import build as aot_build

    cache = tmp_path / "cache"
    here = aot.candidates()[0]
    code = f"""
import sys
import dsreplay.aot as aot
from dsreplay.aot import build
aot.PACKAGE_DIR = build.PACKAGE_DIR = aot.Path({str(tmp_path / "empty")!r})  # read-only
build._writable = lambda d: d != aot.PACKAGE_DIR
assert build.target_dir() == aot.cache_dir(), build.target_dir()
from dsreplay.streams import _kernels
assert _kernels.KERNELS.compiled and "numba" not in sys.modules
assert aot.load().__file__.startswith({str(cache)!r})
print("ok")
"""
    dest = cache / "dsreplay" / "aot"
    dest.mkdir(parents=True)
    shutil.copy(here, dest / here.name)
    assert aot_build.current() == here
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "DSREPLAY_AOT": "1", "XDG_CACHE_HOME": str(cache)},
                          timeout=120, check=False)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr[-2000:]


def test_a_build_after_a_load_that_found_none_is_loaded(extension: ModuleType) -> None:
    """A process that looked for the extension before it was built (load() found none) finds
    it once build() has made it: the missing one is not remembered."""
    with aot._LOCK:
        saved = aot._STATE.get("module")
        aot._STATE["module"] = None  # as a load() before the build leaves it
    try:
        assert aot.load(respect_env=False) is None
        on_disk = next(p for p in aot.candidates() if p.is_file())
        before = on_disk.stat().st_mtime_ns
        assert build(quiet=True) == on_disk
        assert on_disk.stat().st_mtime_ns == before  # found, not compiled again
        assert aot.load(respect_env=False) is not None
    finally:
        with aot._LOCK:
            aot._STATE["module"] = saved
