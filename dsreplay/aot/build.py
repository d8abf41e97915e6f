"""Building the ahead-of-time extension (``python -m dsreplay.aot build``; ``make install``).

:func:`build` is a no-op when the current extension exists (:func:`dsreplay.aot.load`); else it
compiles one in a child process with ``DSREPLAY_AOT=0`` (so the kernel modules hold numba's own
dispatchers) and a fresh numba cache directory, into a temporary directory, then moves it into
the package directory (or, if that is not writable, :func:`dsreplay.aot.cache_dir`) and removes
the extensions of other stamps there.

:func:`compile_extension` (the child) exports every signature of
:data:`~dsreplay.aot.signatures.SIGNATURES` with ``numba.pycc.CC``. pycc compiles every export
with default flags; here each export gets the flags of its kernel's own ``njit`` options
(``error_model``, ``nogil`` = the wrapper releases the GIL, ``fastmath``), and the code is
generated for the host CPU with the host's features, as numba's JIT does: tests/test_aot.py
holds every export bit-equal to its JIT twin. pycc is deprecated upstream: if it, a C compiler
or anything else is missing, the build says so and the kernels stay on the JIT path.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from dsreplay.aot import (
    PACKAGE_DIR,
    PREFIX,
    cache_dir,
    candidates,
    forget_missing,
    load,
    module_name,
    stamp,
    stamp_int,
    symbol,
)
from dsreplay.aot.signatures import SIGNATURES


def _numba(name: str) -> Any:
    """A numba module (untyped here: numba's internals)."""
    return importlib.import_module(name)


def parse(spec: str) -> Any:
    """The numba type of one entry of the signatures' notation."""
    types = _numba("numba.core.types")
    scalars = {"f8": types.float64, "i8": types.int64, "b1": types.boolean,
               "f4": types.float32, "i4": types.int32, "u1": types.uint8, "none": types.none}
    if spec in scalars:
        return scalars[spec]
    if spec.startswith("("):
        return types.Tuple(tuple(parse(s) for s in spec[1:-1].split(",")))
    code, rest = spec.split(":")
    return types.Array(scalars[code], int(rest[0]), rest[1], readonly=rest.endswith("r"))


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(d, os.W_OK)


def target_dir() -> Path:
    """The package directory if writable, else the cache directory."""
    return PACKAGE_DIR if _writable(PACKAGE_DIR) else cache_dir()


def current() -> Path | None:
    """The current extension's file, if it exists and imports (looked for afresh: one another
    process built since this one's last :func:`load` counts)."""
    forget_missing()
    if load(respect_env=False) is None:
        return None
    return next((p for p in candidates() if p.is_file()), None)


def build(*, force: bool = False, quiet: bool = False) -> Path | None:
    """Compile the extension unless the current one exists (``force``: anyway); its path, or
    None when it cannot be built here (the reason printed to stderr; the JIT path stays)."""
    found = None if force else current()
    if found is not None:
        if not quiet:
            print(f"dsreplay.aot: up to date ({found})")
        return found
    st = stamp()
    out = target_dir()
    if not _writable(out):
        sys.stderr.write(f"dsreplay.aot: no writable directory for the extension ({out})\n")
        return None
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="dsreplay-aot-", dir=out) as tmp:
        env = dict(os.environ, DSREPLAY_AOT="0", NUMBA_CACHE_DIR=str(Path(tmp) / "numba"))
        proc = subprocess.run([sys.executable, "-m", "dsreplay.aot", "_compile", tmp, st],
                              env=env, capture_output=True, text=True, check=False)
        built = Path(tmp) / (module_name(st) + _suffix())
        if proc.returncode != 0 or not built.is_file():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
            sys.stderr.write("dsreplay.aot: not built, the kernels stay on numba's JIT path:\n"
                             + "\n".join("  " + line for line in tail) + "\n")
            return None
        dest = out / built.name
        os.replace(built, dest)
    forget_missing()
    for old in out.glob(PREFIX + "*"):
        if old != dest and old.is_file():
            old.unlink(missing_ok=True)
    if not quiet:
        size = dest.stat().st_size / 1e6
        print(f"dsreplay.aot: built {dest} ({size:.1f} MB, {time.perf_counter() - t0:.0f} s)")
    return dest


def _suffix() -> str:
    import importlib.machinery

    return importlib.machinery.EXTENSION_SUFFIXES[0]


def _patch_pycc(options: dict[Any, dict[str, Any]]) -> None:
    """Build-time only: each export compiled with its own kernel's flags, for the host CPU
    and its features (as numba's JIT compiles)."""
    pycc_compiler = _numba("numba.pycc.compiler")
    codegen = _numba("numba.core.codegen")
    flags_type = _numba("numba.core.compiler").Flags
    target_options = _numba("numba.core.cpu").CPUTargetOptions
    plain = pycc_compiler.compile_extra

    def compile_extra(typingctx: Any, targetctx: Any, func: Any, args: Any, return_type: Any,
                      flags: Any, locals: Any, library: Any) -> Any:
        own = options.get(func)
        if own is not None:
            mine = flags_type()
            target_options.parse_as_flags(mine, {k: v for k, v in own.items()
                                                   if k != "cache"})
            for name in ("no_compile", "no_cpython_wrapper", "no_cfunc_wrapper", "nrt"):
                setattr(mine, name, getattr(flags, name))
            flags = mine
        return plain(typingctx, targetctx, func, args, return_type, flags, locals=locals,
                     library=library)

    pycc_compiler.compile_extra = compile_extra
    codegen.AOTCPUCodegen._customize_tm_features = lambda self: self._get_host_cpu_features()


def compile_extension(outdir: str, st: str) -> None:
    """The child of :func:`build`: every export, and ``stamp()``, into ``outdir``."""
    if os.environ.get("DSREPLAY_AOT") != "0":
        raise SystemExit("compile_extension runs with DSREPLAY_AOT=0 (see build())")
    types = _numba("numba.core.types")
    cc_type = _numba("numba.pycc").CC
    options: dict[Any, dict[str, Any]] = {}
    cc = cc_type(module_name(st))
    cc.output_dir = outdir
    cc.target_cpu = "host"
    cc.verbose = False
    for qualname, sigs in SIGNATURES.items():
        modname, name = qualname.rsplit(".", 1)
        dispatcher = getattr(importlib.import_module(modname), name)
        fn = dispatcher.py_func
        options[fn] = dict(dispatcher.targetoptions)
        for i, (args, ret) in enumerate(sigs):
            sig = parse(ret)(*(parse(a) for a in args.split()))
            cc.export(symbol(modname, name, i), sig)(fn)
    value = stamp_int(st)

    def stamp_fn() -> int:
        return value

    cc.export("stamp", types.int64())(stamp_fn)
    _patch_pycc(options)
    cc.compile()
    shutil.rmtree(Path(outdir) / "numba", ignore_errors=True)
