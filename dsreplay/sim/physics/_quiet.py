"""Import robosuite without its console chatter.

robosuite 1.5 logs warnings on import ("No private macro file found", optional packages) and an
INFO line per environment. ``robosuite/macros.py`` ends with ``from robosuite.macros_private
import *``; providing that module in :data:`sys.modules` before the first import sets
``CONSOLE_LOGGING_LEVEL = "ERROR"`` without writing into site-packages. If robosuite was already
imported by someone else, the logger level is lowered after the fact.
"""

from __future__ import annotations

import logging
import sys
import types
import warnings
from typing import Any

_LOGGER_NAME = "robosuite_logs"


def import_robosuite() -> Any:
    """Import and return the ``robosuite`` package with console logging at ERROR."""
    if "robosuite" not in sys.modules and "robosuite.macros_private" not in sys.modules:
        private = types.ModuleType("robosuite.macros_private")
        private.CONSOLE_LOGGING_LEVEL = "ERROR"  # type: ignore[attr-defined]
        private.FILE_LOGGING_LEVEL = None  # type: ignore[attr-defined]
        sys.modules["robosuite.macros_private"] = private
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import robosuite
    logging.getLogger(_LOGGER_NAME).setLevel(logging.ERROR)
    return robosuite
