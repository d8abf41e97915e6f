"""The signatures to compile: ``python -m dsreplay.aot harvest LOG [LOG ...] [--write]``.

Each LOG is fitted (``dsreplay fit LOG --out TMP -q --set analysis.workers=1``, extra fit
options after ``--``) in a child process on numba's JIT path, with every kernel wrapped so that
each call from Python records its argument types (:func:`dsreplay.aot._key`) and, after it, the
return type numba inferred. The union with the signatures already listed is printed as the
text of :mod:`dsreplay.aot.signatures` (``--write``: written there; the stamp changes, so the
next ``python -m dsreplay.aot build`` compiles them). A kernel whose calls take a type no
export has runs on numba's JIT (numba imported): the same results, slower; after changing a
kernel's arguments, harvest again.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path
from typing import Any

from dsreplay.aot import PACKAGE_DIR
from dsreplay.aot.signatures import SIGNATURES

#: The modules whose kernels are compiled (their ``KERNELS``), and the modules that bind some of
#: them under their own names at import.
MODULES = ("dsreplay.streams._kernels", "dsreplay.streams._tfkernels", "dsreplay.velocity._loops",
           "dsreplay.adaptation._fast", "dsreplay.outputs._kernels", "dsreplay.ds._compiled")
ALIASES = {"dsreplay.streams._tfkernels": ("dsreplay.streams.tf",)}

PROBE = r"""
import atexit, importlib, json, sys
from dsreplay import aot
from dsreplay.aot.harvest import ALIASES, MODULES, spec_of
out_path = sys.argv.pop(1)
seen = {}
def wrap(qualname, jit):
    def call(*args, **kwargs):
        result = jit(*args, **kwargs)
        key = tuple(aot._key(a) for a in args)
        if not kwargs and None not in key and (qualname, key) not in seen:
            for sig, cres in jit.overloads.items():
                if tuple(spec_of(t) for t in sig) == key:
                    seen[(qualname, key)] = spec_of(cres.signature.return_type)
        return result
    return call
for modname in MODULES:
    module = importlib.import_module(modname)
    for name, jit in list(vars(module).items()):
        if hasattr(jit, "overloads") and getattr(jit, "__module__", "") == modname:
            wrapper = wrap(f"{modname}.{name}", jit)
            for holder in (module, *map(importlib.import_module, ALIASES.get(modname, ()))):
                if getattr(holder, name, None) is jit:
                    setattr(holder, name, wrapper)
def dump():
    with open(out_path, "w") as f:
        json.dump([[q, list(k), r] for (q, k), r in seen.items()], f)
atexit.register(dump)
sys.argv = ["dsreplay", *sys.argv[1:]]
from dsreplay.cli.main import main
main()
"""


def spec_of(t: Any) -> str:
    """A numba type in the notation of :mod:`dsreplay.aot.signatures`."""
    from numba.core import types

    codes = {"float64": "f8", "int64": "i8", "bool": "b1", "float32": "f4", "int32": "i4",
             "uint8": "u1", "none": "none"}
    if isinstance(t, types.Array):
        return f"{codes[str(t.dtype)]}:{t.ndim}{t.layout}{'' if t.mutable else 'r'}"
    if isinstance(t, types.BaseTuple):
        elements: Any = t
        return "(" + ",".join(spec_of(e) for e in elements) + ")"
    return codes[str(t)]


def harvest(logs: list[str], fit_args: list[str]) -> dict[str, set[tuple[str, str]]]:
    """The signatures of the fits of ``logs`` (numba's JIT path, a child process each)."""
    found: dict[str, set[tuple[str, str]]] = {}
    env = {**os.environ, "DSREPLAY_AOT": "0"}
    with tempfile.TemporaryDirectory(prefix="dsreplay-harvest-") as tmp:
        for i, log in enumerate(logs):
            dump = Path(tmp) / f"{i}.json"
            cmd = [sys.executable, "-c", PROBE, str(dump), "fit", log, "--out",
                   str(Path(tmp) / f"out{i}"), "-q", "--set", "analysis.workers=1", *fit_args]
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
            if proc.returncode != 0 or not dump.is_file():
                sys.stderr.write(f"dsreplay.aot harvest: the fit of {log} failed:\n"
                                 + proc.stderr[-2000:] + "\n")
                continue
            for qualname, key, ret in json.loads(dump.read_text()):
                found.setdefault(qualname, set()).add((" ".join(key), ret))
    return found


def render(signatures: dict[str, set[tuple[str, str]]]) -> str:
    """The text of :mod:`dsreplay.aot.signatures` listing ``signatures``."""
    path = PACKAGE_DIR / "signatures.py"
    head = path.read_text().split("SIGNATURES: dict", 1)[0]
    out = [head + "SIGNATURES: dict[str, list[tuple[str, str]]] = {"]
    for qualname in sorted(signatures):
        out.append(f"    {qualname!r}: [")
        for args, ret in sorted(signatures[qualname]):
            lines = textwrap.wrap(args, 80, break_on_hyphens=False) or [""]
            if len(lines) == 1:
                out.append(f"        ({lines[0]!r}, {ret!r}),")
                continue
            out.append("        (" + repr(lines[0] + " "))
            out.extend("         " + repr(line + " ") for line in lines[1:-1])
            out.append("         " + repr(lines[-1]) + ",")
            out.append(f"         {ret!r}),")
        out.append("    ],")
    out.append("}")
    return "\n".join(out) + "\n"


def fastmath_kernels() -> set[str]:
    """The kernels whose ``njit`` asks for fast-math (read from the sources' decorators)."""
    out = set()
    root = PACKAGE_DIR.parent
    for modname in MODULES:
        path = root / (modname.removeprefix("dsreplay.").replace(".", "/") + ".py")
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.FunctionDef) and any(
                    isinstance(d, ast.Call) and any(k.arg == "fastmath" for k in d.keywords)
                    for d in node.decorator_list):
                out.add(f"{modname}.{node.name}")
    return out


def general(args: str) -> str:
    """``args`` with every array of any layout (``A``), writable: an export that takes a
    call whose arrays come in another layout than the harvested one (:func:`dsreplay.aot.
    takes`; kernels without fast-math only)."""
    return " ".join(re.sub(r"^(\w+):(\d)[CFA]r?$", r"\1:\2A", a) for a in args.split())


def merged(found: dict[str, set[tuple[str, str]]]) -> dict[str, set[tuple[str, str]]]:
    """``found`` with the signatures listed today, and for each kernel without fast-math
    the :func:`general` form of each of its signatures."""
    out: dict[str, set[tuple[str, str]]] = {
        q: {(a, r) for a, r in sigs} for q, sigs in SIGNATURES.items()}
    for qualname, sigs in found.items():
        out.setdefault(qualname, set()).update(sigs)
    exact = fastmath_kernels()
    for qualname, sigs in out.items():
        if qualname not in exact:
            sigs.update({(general(a), r) for a, r in sigs})
    return out
