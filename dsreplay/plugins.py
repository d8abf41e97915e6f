"""User dynamical systems from the command line: ``--plugin module_or_file.py``.

A plugin is a Python module (by import name) or a ``.py`` file (by path) whose import calls
:func:`dsreplay.ds.register_ds` or :func:`dsreplay.ds.register_task`. Plugins come only from
the command line (``--plugin``) or from installed packages (the ``dsreplay.tasks`` entry-point
group, loaded lazily by :func:`dsreplay.ds.make_task` when a task name is unknown): a log's
embedded configuration never names code to import.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import sys
from collections.abc import Iterable
from pathlib import Path

from dsreplay.ds.registry import registered_since, registrations
from dsreplay.errors import ConfigError

#: Plugins already loaded (resolved path or module name -> the tasks they registered).
_LOADED: dict[str, list[str]] = {}


def _is_path(spec: str) -> bool:
    return spec.endswith(".py") or "/" in spec or "\\" in spec


def _import_file(path: Path) -> None:
    stem = re.sub(r"\W", "_", path.stem) or "plugin"
    name = f"dsreplay_plugin_{stem}_{len(_LOADED)}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ConfigError("--plugin", f"{path}: cannot be imported as a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise


def load_plugin(spec: str) -> list[str]:
    """Import the plugin ``spec`` (a module name or a ``.py`` path); returns the task names
    it registered. Raises :class:`ConfigError` (field ``--plugin``) when the file is missing,
    the import fails, or the plugin registers nothing."""
    key = str(Path(spec).resolve()) if _is_path(spec) else spec
    if key in _LOADED:
        return _LOADED[key]
    before = registrations()
    try:
        if _is_path(spec):
            path = Path(spec)
            if not path.is_file():
                raise ConfigError("--plugin", f"{spec}: no such file")
            _import_file(path)
        else:
            importlib.import_module(spec)
    except ConfigError:
        raise
    except ModuleNotFoundError as exc:
        if exc.name == spec:
            raise ConfigError("--plugin", f"{spec}: no such module (give a module name on "
                              "the Python path or a path to a .py file)") from None
        raise ConfigError("--plugin", f"{spec}: import failed: {type(exc).__name__}: "
                          f"{exc}") from None
    except Exception as exc:
        where = ""
        tb = exc.__traceback__
        while tb is not None:
            if tb.tb_frame.f_code.co_filename.endswith(Path(spec).name):
                where = f" (line {tb.tb_lineno})"
            tb = tb.tb_next
        raise ConfigError("--plugin", f"{spec}: import failed{where}: "
                          f"{type(exc).__name__}: {exc}") from None
    except SystemExit as exc:
        raise ConfigError("--plugin", f"{spec}: called exit({exc.code}) on import") from None
    names = registered_since(before)
    if not names:
        raise ConfigError("--plugin", f"{spec}: registered no task (decorate a "
                          "DynamicalSystem with @register_ds(...) or a factory with "
                          "@register_task(...) at import)")
    _LOADED[key] = names
    return names


def load_plugins(specs: Iterable[str] | None) -> list[str]:
    """:func:`load_plugin` for each spec, in order; all the task names registered."""
    out: list[str] = []
    for spec in specs or ():
        out.extend(load_plugin(spec))
    return out


__all__ = ["load_plugin", "load_plugins"]
