"""CSV and Parquet tables as logs (read through pandas).

One row per sample. Columns (all optional except ``t``):

====================  =========================================================
``t``                 time [s] (absolute epoch seconds or seconds from start)
``x, y, z``           end-effector position [m]           -> topic ``/pose``
``qx, qy, qz, qw``    orientation quaternion (with x, y, z) -> topic ``/pose``
``vx, vy, vz``        linear velocity [m/s]               -> topic ``/twist``
``wx, wy, wz``        angular velocity [rad/s]            -> topic ``/twist``
``fx, fy, fz``        force [N]                           -> topic ``/wrench``
``tx, ty, tz``        torque [N m]                        -> topic ``/wrench``
``name[0], name[1]``  a vector, e.g. ``theta[0]..``       -> topic ``/name``
any other column      numbers -> an ``array`` topic, text -> a ``string`` topic
====================  =========================================================

Empty cells become NaN and are dropped (and counted) per topic, like non-finite samples of
a bag. Topics use pseudo types ``table/pose``, ``table/twist``, ``table/wrench``,
``table/array`` and ``table/string``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.readers.errors import EmptyLogError, LogFormatError
from dsreplay.readers.model import POSE_COLUMNS, TWIST_COLUMNS, WRENCH_COLUMNS, Kind

_GROUPS: tuple[tuple[str, Kind, tuple[str, ...], int], ...] = (
    ("/pose", "pose", POSE_COLUMNS, 3),
    ("/twist", "twist", TWIST_COLUMNS, 3),
    ("/wrench", "wrench", WRENCH_COLUMNS, 3),
)
_VEC = re.compile(r"^(.+)\[(\d+)\]$")


@dataclass
class TableTopic:
    """One topic of a table: its columns and values."""

    topic: str
    kind: Kind
    columns: tuple[str, ...]
    values: NDArray[np.float64]
    text: list[str] | None = None


def read_table(path: Path) -> tuple[NDArray[np.int64], list[TableTopic], list[str]]:
    """Read a CSV/Parquet table; returns (t_ns, topics, warnings)."""
    import pandas as pd

    warnings: list[str] = []
    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            df = pd.read_parquet(path)
        else:
            df = pd.read_csv(path)
    except Exception as err:  # pandas/pyarrow raise many types (ParserError, ArrowInvalid ...)
        if path.stat().st_size == 0:
            raise EmptyLogError(f"{path} is a zero-byte file") from None
        raise LogFormatError(f"{path}: cannot read as a table ({type(err).__name__}: "
                             f"{str(err)[:200]})") from None
    cols = [str(c).strip() for c in df.columns]
    df.columns = pd.Index(cols)
    if "t" not in cols:
        raise LogFormatError(
            f"{path}: a table needs a time column 't' [s]; found columns {cols[:20]}. "
            "Expected e.g. t, x, y, z, qx, qy, qz, qw, vx, vy, vz, fx, fy, fz, tx, ty, tz"
        )
    if len(df) == 0:
        raise EmptyLogError(f"{path}: the table has a header but no rows")
    t = pd.to_numeric(df["t"], errors="coerce").to_numpy(dtype=np.float64)
    t_ns = np.full(t.shape, np.iinfo(np.int64).min, dtype=np.int64)
    ok = np.isfinite(t) & (np.abs(t) < 9e9)
    t_ns[ok] = np.round(t[ok] * 1e9).astype(np.int64)
    if not ok.all():
        bad = np.flatnonzero(~ok)
        rows = ", ".join(str(int(i) + 2) for i in bad[:5]) + (", ..." if bad.size > 5 else "")
        warnings.append(f"{path.name}: {bad.size} of {t.size} rows have no usable time 't' "
                        f"(empty, not a number or beyond 9e9 s; file lines {rows}) and are "
                        "dropped")
    used = {"t"}
    topics: list[TableTopic] = []

    def numeric(name: str) -> NDArray[np.float64]:
        return np.asarray(pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=np.float64))

    for topic, kind, names, base in _GROUPS:
        have = [n for n in names if n in cols]
        if not have:
            continue
        core = list(names[:base])
        if not all(n in cols for n in core):
            warnings.append(f"{path.name}: columns {have} need all of {core} to form {topic}")
            continue
        full = all(n in cols for n in names)
        part = list(names) if full else core
        if not full and len(have) > base:
            warnings.append(f"{path.name}: {topic} uses {core} only; need all of "
                            f"{list(names[base:])} for the rest")
        used.update(part)
        topics.append(TableTopic(topic, kind, tuple(part),
                                 np.column_stack([numeric(n) for n in part])))
    vectors: dict[str, list[tuple[int, str]]] = {}
    for c in cols:
        m = _VEC.match(c)
        if m and c not in used:
            vectors.setdefault(m.group(1), []).append((int(m.group(2)), c))
    for name in sorted(vectors):
        items = sorted(vectors[name])
        names_v = [c for _i, c in items]
        used.update(names_v)
        topics.append(TableTopic(f"/{name}", "array", tuple(names_v),
                                 np.column_stack([numeric(c) for c in names_v])))
    for c in cols:
        if c in used:
            continue
        col: Any = df[c]
        if col.dtype.kind in "biuf":
            topics.append(TableTopic(f"/{c}", "array", (c,), numeric(c)[:, None]))
        else:
            text = ["" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v)
                    for v in col.tolist()]
            topics.append(TableTopic(f"/{c}", "string", (), np.zeros((len(text), 0)), text))
    return t_ns, topics, warnings


__all__ = ["TableTopic", "read_table"]
