"""Swapping two paths in one step, for folders that must be replaced whole (ROS 2 bags,
result folders): Linux ``renameat2(RENAME_EXCHANGE)``. No dsreplay imports: every layer may
use it."""

from __future__ import annotations

import os
from pathlib import Path

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths in one step (Linux ``renameat2(RENAME_EXCHANGE)``); False if
    the system or the file system cannot, and then nothing has moved."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return bool(fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b),
                   _RENAME_EXCHANGE) == 0)


__all__ = ["exchange"]
