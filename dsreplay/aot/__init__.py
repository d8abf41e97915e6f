"""The numba kernels compiled ahead of time (``numba.pycc``), so that a fit imports no numba.

Every kernel module (``dsreplay.streams._kernels``, ``streams._tfkernels``, ``velocity._loops``,
``adaptation._fast``, ``outputs._kernels``, ``ds._compiled``) declares its kernels through
:class:`Kernels` instead of ``numba.njit``. When the built extension (``python -m dsreplay.aot
build``, run by ``make install``) is there and current, a kernel is a :class:`Kernel`: a call
whose argument types (as numba would type them) are one of the exported signatures
(:mod:`dsreplay.aot.signatures`) runs the compiled function, with the flags of the kernel's own
``njit`` (error model, nogil, fast-math); any other call turns the module's kernels into numba
dispatchers, as without the extension (numba imported then). Without the extension, or with
``DSREPLAY_AOT=0``, ``Kernels.jit`` is ``numba.njit`` itself: the JIT path, unchanged.

"Current" is a hash of the kernel sources, this package, the Python, numpy, numba and llvmlite
versions and the CPU (:func:`stamp`); it is part of the extension's file and module name and is
returned by its ``stamp()``. A stale or missing extension changes no result, only the speed.

This module imports nothing of dsreplay (the bottom of the layers) and no numba.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import platform
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

import numpy as np

__all__ = ["ENV", "Kernel", "Kernels", "enabled", "load", "stamp"]

F = TypeVar("F", bound=Callable[..., Any])

#: ``DSREPLAY_AOT=0`` (or ``off``, ``false``, ``no``): never use the compiled extension.
ENV = "DSREPLAY_AOT"

PACKAGE_DIR = Path(__file__).resolve().parent
ROOT = PACKAGE_DIR.parent

#: The files whose bytes the stamp hashes (relative to the dsreplay package).
SOURCES = ("ds/_kernels.py", "ds/_compiled.py", "streams/_kernels.py", "streams/_tfkernels.py",
           "velocity/_loops.py", "adaptation/_fast.py", "outputs/_kernels.py",
           "aot/__init__.py", "aot/signatures.py", "aot/build.py")

#: Prefix of the extension's module name (``_kernels_`` + 16 hex digits of the stamp).
PREFIX = "_kernels_"

_LOCK = threading.RLock()
_STATE: dict[str, Any] = {}


#: Whether the extension is used when ``DSREPLAY_AOT`` is not set (it is, when current).
DEFAULT_ON = True


def _off() -> bool:
    value = os.environ.get(ENV, "").strip().lower()
    if not value:
        return not DEFAULT_ON
    return value in {"0", "off", "false", "no"}


def _package_version_file(name: str) -> bytes:
    """The bytes of a package's ``_version.py`` (its version), found without importing it."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return b"none"
    if spec is None or not spec.submodule_search_locations:
        return b"none"
    path = Path(next(iter(spec.submodule_search_locations))) / "_version.py"
    try:
        return path.read_bytes()
    except OSError:
        return str(spec.origin).encode()


def _cpu() -> bytes:
    """What the extension was compiled for: the machine and, on Linux, the CPU's model and
    flags (the extension targets the host CPU)."""
    out = [platform.machine().encode()]
    try:
        with open("/proc/cpuinfo", "rb") as f:
            for line in f:
                if line.startswith((b"model name", b"flags")):
                    out.append(line.strip())
                if len(out) == 3:
                    break
    except OSError:
        pass
    return b"\n".join(out)


def stamp() -> str:
    """The sha256 (hex) of what the extension depends on (see the module's docstring)."""
    with _LOCK:
        if "stamp" not in _STATE:
            h = hashlib.sha256()
            for rel in SOURCES:
                h.update(rel.encode() + b"\0")
                try:
                    h.update((ROOT / rel).read_bytes())
                except OSError:
                    h.update(b"missing")
            h.update(sys.version.encode() + b"\0" + np.__version__.encode())
            for name in ("numba", "llvmlite"):
                h.update(b"\0" + _package_version_file(name))
            h.update(b"\0" + _cpu())
            _STATE["stamp"] = h.hexdigest()
        return str(_STATE["stamp"])


def stamp_int(st: str) -> int:
    """The stamp as the extension's ``stamp()`` returns it: its last 60 bits (the module name
    holds its first 64)."""
    return int(st[-15:], 16)


def module_name(st: str | None = None) -> str:
    """The extension's module name for the stamp ``st`` (default: the current one)."""
    return PREFIX + (st or stamp())[:16]


def cache_dir() -> Path:
    """Where the extension goes when the package directory is not writable."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dsreplay" / "aot"


def candidates(st: str | None = None) -> list[Path]:
    """The places the current extension may be, in the order they are tried."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    name = module_name(st) + suffix
    return [PACKAGE_DIR / name, cache_dir() / name]


def _import(path: Path, st: str) -> ModuleType | None:
    name = module_name(st)
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, str(path), loader=loader)
    if spec is None:
        return None
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    if int(module.stamp()) != stamp_int(st):
        return None
    return module


def forget_missing() -> None:
    """A :func:`load` that found no extension is forgotten (one was just built: the next
    :func:`load` of this process imports it)."""
    with _LOCK:
        if "module" in _STATE and _STATE["module"] is None:
            del _STATE["module"]


def load(*, respect_env: bool = True) -> ModuleType | None:
    """The current compiled extension, imported (once), or None: none built for the current
    sources, or ``DSREPLAY_AOT=0`` (unless ``respect_env`` is False), or it does not import."""
    if respect_env and _off():
        return None
    with _LOCK:
        if "module" not in _STATE:
            module = None
            st = stamp()
            for path in candidates(st):
                if path.is_file():
                    try:
                        module = _import(path, st)
                    except (ImportError, OSError, AttributeError):
                        module = None
                    if module is not None:
                        break
            _STATE["module"] = module
        found: ModuleType | None = _STATE["module"]
        return found


def enabled() -> bool:
    """Whether the kernels run compiled ahead of time in this process (:func:`load`)."""
    return load() is not None


_CODES = {"float64": "f8", "int64": "i8", "bool": "b1", "float32": "f4", "int32": "i4",
          "uint8": "u1"}


def _key(v: Any) -> str | None:
    """``v``'s numba type in the notation of :mod:`dsreplay.aot.signatures` (None: a type no
    export takes): arrays as ``code:ndim`` + layout (C, F or A, as numba's ``typeof``) + ``r``
    when read-only; ``f8``, ``i8``, ``b1`` for Python or numpy scalars."""
    t = type(v)
    if t is np.ndarray:
        flags = v.flags
        if not flags.aligned or not v.dtype.isnative:
            return None
        code = _CODES.get(v.dtype.name)
        if code is None:
            return None
        layout = "C" if flags.c_contiguous else "F" if flags.f_contiguous else "A"
        return f"{code}:{v.ndim}{layout}{'' if flags.writeable else 'r'}"
    if t is float or t is np.float64:
        return "f8"
    if t is bool or t is np.bool_:
        return "b1"
    if t is int:
        return "i8" if -(2**63) <= v < 2**63 else None
    if t is np.int64:
        return "i8"
    return None


def symbol(module: str, name: str, i: int) -> str:
    """The exported name of signature ``i`` of kernel ``module.name``."""
    return f"{module.removeprefix('dsreplay.').replace('.', '_')}__{name}__{i}"


def takes(spec: str, key: str) -> bool:
    """Whether an export's argument type ``spec`` takes an argument of type ``key``: the same,
    or an array of the same dtype and ndim where the export's layout is ``A`` (any strides) or
    the same, and it is read-only or the argument writable. Without fast-math, code compiled for
    ``A`` does the floating-point operations of code compiled for ``C`` or ``F`` in the same
    order (LLVM may not reorder them): the same bits."""
    if spec == key:
        return True
    if key is None or ":" not in spec or ":" not in key:
        return False
    code, rest = spec.split(":")
    kcode, krest = key.split(":")
    return (code == kcode and rest[0] == krest[0] and rest[1] in ("A", krest[1])
            and (rest.endswith("r") or not krest.endswith("r")))


def match(exports: list[tuple[tuple[str, ...], Callable[..., Any]]], keys: tuple[Any, ...],
          *, exact_only: bool) -> Callable[..., Any] | None:
    """The first export (signature, function) that takes arguments of types ``keys`` (exactly
    those, if ``exact_only``: a fast-math kernel, whose code may differ with the layout)."""
    for sig, fn in exports:
        if sig == keys:
            return fn
    if exact_only:
        return None
    for sig, fn in exports:
        if len(sig) == len(keys) and all(map(takes, sig, keys)):
            return fn
    return None


class Kernel:
    """A kernel with its compiled exports: ``kernel(*args)`` runs the export whose signature
    the arguments have (or, without fast-math, one that takes them: :func:`takes`), else
    (keywords, another type) numba's dispatcher of the same function (:meth:`Kernels.to_jit`:
    numba imported, the module's kernels jitted)."""

    def __init__(self, owner: Kernels, fn: Callable[..., Any], options: dict[str, Any],
                 table: dict[tuple[str, ...], Callable[..., Any]]) -> None:
        self.owner = owner
        self.py_func = fn
        self.options = options
        self.table = table
        self.jitted: Any = None
        self.__name__ = fn.__name__
        self.__qualname__ = fn.__qualname__
        self.__doc__ = fn.__doc__
        self.__module__ = fn.__module__
        self.__wrapped__ = fn

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if not kwargs:
            keys = tuple(map(_key, args))
            compiled = self.table.get(keys)  # type: ignore[arg-type]
            if compiled is None and not self.options.get("fastmath"):
                compiled = match(list(self.table.items()), keys, exact_only=False)
                if compiled is not None:
                    self.table[keys] = compiled  # type: ignore[index]
            if compiled is not None:
                return compiled(*args)
        if self.jitted is None:
            import logging

            logging.getLogger("dsreplay.aot").info(
                "%s.%s: no export for %s; the module's kernels on numba's JIT from here "
                "(python -m dsreplay.aot harvest)", self.__module__, self.__name__,
                " ".join(str(_key(a)) for a in args) + (" with keywords" if kwargs else ""))
            self.owner.to_jit()
        return self.jitted(*args, **kwargs)

    def __repr__(self) -> str:
        return f"<aot kernel {self.__module__}.{self.__name__} ({len(self.table)} exports)>"


class Kernels:
    """The kernels of one module: ``K = Kernels(__name__, before=...)``, then ``@K.jit(...)``
    in place of ``@numba.njit(...)``. ``before`` runs once before numba compiles or loads any
    of them (``register_jitables``): at once on the JIT path, on the first fallback here."""

    def __init__(self, module: str, before: Callable[[], None] | None = None) -> None:
        self.module = module
        self.before = before
        self.aot = load()
        self.kernels: dict[str, Kernel] = {}
        self.jitted = False
        if self.aot is None and before is not None:
            before()

    @property
    def compiled(self) -> bool:
        """Whether this module's kernels run compiled ahead of time."""
        return self.aot is not None and not self.jitted

    def jit(self, **options: Any) -> Callable[[F], F]:
        """``numba.njit(**options)`` on the JIT path; else the :class:`Kernel` of the function
        with the exports listed for it."""
        def decorate(fn: F) -> F:
            if self.aot is None:
                from numba import njit

                return njit(**options)(fn)  # type: ignore[no-any-return]
            from dsreplay.aot.signatures import SIGNATURES

            table = {}
            for i, (args, _ret) in enumerate(SIGNATURES.get(f"{self.module}.{fn.__name__}", ())):
                exported = getattr(self.aot, symbol(self.module, fn.__name__, i), None)
                if exported is not None:
                    table[tuple(args.split())] = exported
            kernel = Kernel(self, fn, options, table)
            self.kernels[fn.__name__] = kernel
            return kernel  # type: ignore[return-value]
        return decorate

    def to_jit(self) -> None:
        """Every kernel of the module as numba's dispatcher (the module's globals too, which
        compiled callers look their callees up in): a call no export takes."""
        with _LOCK:
            if self.jitted:
                return
            if self.before is not None:
                self.before()
            from numba import njit

            module = sys.modules[self.module]
            jitted = {name: njit(**k.options)(k.py_func) for name, k in self.kernels.items()}
            for name, kernel in self.kernels.items():  # the callees first, then the callers
                if getattr(module, name, None) is kernel:
                    setattr(module, name, jitted[name])
            for name, kernel in self.kernels.items():
                kernel.jitted = jitted[name]
            self.jitted = True
