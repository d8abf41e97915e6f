"""results.json and the Parquet tables of a fit, written atomically."""

from __future__ import annotations

import functools
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dsreplay.outputs.atomic import write_atomic, write_text_atomic

if TYPE_CHECKING:  # pandas and the pipeline are imported where used (start-up time)
    import pandas as pd

    from dsreplay.fitting.pipeline import FitResult

#: Keys that change from run to run with the same input (left out of comparisons).
TIMING_KEYS = ("timing_s",)


def _clean(value: Any) -> Any:
    """JSON-safe: numpy scalars/arrays to Python, NaN/inf to None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def float32_precise(v: np.ndarray) -> bool:
    """True if float32 loses nothing a reader could see in ``v``: exact, or its rounding error
    at most 1 % of the sample-to-sample noise (the median absolute second difference)."""
    return _as_float32(v) is not None


#: Rounding to float32 errs by at most |float32(x)| 2^-24 (nearest, 24-bit significand) ...
_F32_EPS = 2.0 ** -24
#: ... or 2^-150 in its subnormal range.
_F32_TINY = 2.0 ** -150
#: The noise level is the median of about this many second differences.
_NOISE_SAMPLES = 200_000


def _second_differences(vf: np.ndarray) -> np.ndarray:
    """|second differences| of ``vf`` over a regular subsample of about
    :data:`_NOISE_SAMPLES` (only those are computed): the noise level is their median."""
    m = vf.size - 2
    if m <= 0:
        return np.zeros(0)
    step = max(1, m // _NOISE_SAMPLES)
    first = vf[1:m + 1:step] - vf[0:m:step]  # np.diff(vf, 2)[::step], term by term
    second = vf[2:m + 2:step] - vf[1:m + 1:step]
    return np.asarray(np.abs(second - first))


def _noise(vf: np.ndarray) -> float:
    """The median absolute second difference of the finite values ``vf`` (subsampled)."""
    d2 = _second_differences(vf)
    return float(np.median(d2)) if d2.size else 0.0


def _median_at_least(d: np.ndarray, x: float) -> bool:
    """True if ``np.median(d) >= x`` for sure, by counting (no sort): both middle values are
    at least ``x``."""
    return d.size > 0 and int(np.count_nonzero(d >= x)) >= d.size - (d.size - 1) // 2


def _as_float32(v: np.ndarray) -> np.ndarray | None:
    """``v`` as float32 if :func:`float32_precise`, else ``None``.

    The rounding error is bounded before it is computed: at most |float32(v)| 2^-24, so when
    that bound is within 1 % of the noise the answer is yes after one pass (the conversion,
    its min and max, the subsampled second differences: :func:`~dsreplay.outputs._kernels.
    float32_scan`); when a regular subsample already rounds worse than allowed it is no;
    only what is left (exact data, integers) is compared in full. The verdict is the full
    comparison's in every case."""
    if v.dtype != np.float64 or v.ndim != 1 or v.size == 0:
        return _as_float32_numpy(v)
    return _as_float32_block(v.reshape(-1, 1), [0])[0]


def _as_float32_block(block: np.ndarray, columns: Sequence[int]) -> list[np.ndarray | None]:
    """:func:`_as_float32` of the columns ``columns`` of ``block`` (n, c) float64, in one
    row-by-row pass over the block (its columns are strided: one pass per column would read
    the whole block each time)."""
    from dsreplay.outputs._kernels import float32_scan

    n = block.shape[0]
    f32, lo, hi, finite, d2 = float32_scan(block, max(1, (n - 2) // _NOISE_SAMPLES))
    out: list[np.ndarray | None] = []
    for j in columns:
        v = block[:, j]
        if not finite[j]:
            out.append(_as_float32_nonfinite(v, f32[j]))
        else:
            out.append(_decide(v, f32[j], float(lo[j]), float(hi[j]), d2[j]))
    return out


def _blocks(values: Mapping[str, np.ndarray]) -> list[tuple[np.ndarray, list[tuple[str, int]]]]:
    """Columns of one row-major 2-D array (x, y, z of the position: float64 views with one
    row stride into the same memory), as a (n, width) view of that array spanning them and
    each column's index in it."""
    groups: dict[tuple[int, int, int], list[tuple[int, str, np.ndarray]]] = {}
    for name, v in values.items():
        step = v.strides[0] if v.ndim == 1 else 0
        if (v.dtype == np.float64 and v.ndim == 1 and isinstance(v.base, np.ndarray)
                and v.shape[0] >= 2 and step > v.itemsize and step % v.itemsize == 0):
            at = v.__array_interface__["data"][0]
            groups.setdefault((id(v.base), step, v.shape[0]), []).append((at, name, v))
    out = []
    for (_, step, n), group in groups.items():
        cols = sorted(group, key=lambda c: c[0])
        first = cols[0][0]
        while cols:  # those within one row of the first: one block (the rest: another)
            row = [c for c in cols if c[0] - first < step]
            cols = [c for c in cols if c[0] - first >= step]
            width = (row[-1][0] - first) // row[0][2].itemsize + 1
            if len(row) > 1 and all((c[0] - first) % c[2].itemsize == 0 for c in row):
                block = np.lib.stride_tricks.as_strided(
                    row[0][2], shape=(n, width), strides=(step, row[0][2].itemsize),
                    writeable=False)  # only the columns' own memory: from the first to the last
                out.append((block, [(c[1], (c[0] - first) // c[2].itemsize) for c in row]))
            if cols:
                first = cols[0][0]
    return out


def _as_float32_numpy(v: np.ndarray) -> np.ndarray | None:
    """:func:`_as_float32` in numpy (any shape or float dtype)."""
    with np.errstate(over="ignore"):  # an overflow is a no, below
        f32 = v.astype(np.float32)
    if f32.size == 0:
        return f32
    lo, hi = float(f32.min()), float(f32.max())  # NaN or inf: v has them, or overflows
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return _as_float32_nonfinite(v, f32)
    return _decide(v, f32, lo, hi, _second_differences(v.ravel()))


def _decide(v: np.ndarray, f32: np.ndarray, lo: float, hi: float, d2: np.ndarray
            ) -> np.ndarray | None:
    """The verdict for finite ``v`` from its float32 ``f32``, their min ``lo`` and max ``hi``
    and the subsampled |second differences| ``d2``."""
    bound = max(max(-lo, hi) * _F32_EPS, _F32_TINY)  # the largest rounding error at most
    if _median_at_least(d2, 101.0 * bound):  # then 1 % of the noise exceeds the bound
        return f32
    noise = float(np.median(d2)) if d2.size else 0.0
    limit = 0.01 * noise if noise > 0.0 else 0.0  # 0: float32 only if exact
    if bound <= limit:
        return f32
    step = max(1, v.size // _NOISE_SAMPLES)
    sub = v.ravel()[::step]
    if float(np.max(np.abs(f32.ravel()[::step].astype(np.float64) - sub))) > limit:
        return None
    err = f32.astype(np.float64)
    np.subtract(err, v, out=err)
    np.abs(err, out=err)
    return f32 if float(err.max()) <= limit else None


def _as_float32_nonfinite(v: np.ndarray, f32: np.ndarray) -> np.ndarray | None:
    """:func:`_as_float32` of a ``v`` with NaN or inf (or too large for float32): the finite
    values decide."""
    fin = np.isfinite(v)
    if not np.array_equal(np.isfinite(f32), fin):
        return None  # overflow to inf
    if not fin.any():
        return f32  # nothing finite: nothing rounded
    vf = v[fin]
    err = np.abs(f32[fin].astype(np.float64) - vf)
    top = float(err.max())
    if top == 0.0:
        return f32
    noise = _noise(vf)
    return f32 if noise > 0.0 and top <= 0.01 * noise else None


def stored_columns(frame: pd.DataFrame | Mapping[str, Any]) -> dict[str, np.ndarray]:
    """A table's columns as :func:`write_parquet` stores them: float64 columns that are
    float32-precise as float32 (:func:`float32_precise`), the others as they are."""
    names = [str(c) for c in (frame.columns if hasattr(frame, "columns") else frame)]
    values = {name: np.asarray(frame[name]) for name in names}
    from dsreplay.outputs._threads import map_threads

    # columns of one 2-D array (x, y, z of the position, ...) are checked in one pass over it;
    # the arrays (and the other float columns) are checked in threads (the scan is nogil)
    blocks = _blocks(values)
    in_block = {name for _, cols in blocks for name, _ in cols}
    alone = [n for n, v in values.items() if v.dtype == np.float64 and n not in in_block]
    jobs: list[tuple[np.ndarray, list[tuple[str, int]]]] = [
        *blocks, *((v.reshape(-1, 1), [(n, 0)]) for n in alone
                   for v in [values[n]] if v.ndim == 1 and v.size)]
    # the largest first (a block's columns are its work): the threads end together
    jobs.sort(key=lambda job: job[0].shape[0] * len(job[1]), reverse=True)
    checked: dict[str, np.ndarray | None] = {}
    for (_, cols), verdicts in zip(jobs, map_threads(
            lambda job: _as_float32_block(job[0], [j for _, j in job[1]]), jobs), strict=True):
        checked.update({name: f32 for (name, _), f32 in zip(cols, verdicts, strict=True)})
    out: dict[str, np.ndarray] = {}
    for name, v in values.items():
        f32 = None
        if v.dtype == np.float64:
            f32 = checked[name] if name in checked else _as_float32(v)
        out[name] = f32 if f32 is not None else v
    return out


def write_parquet(frame: pd.DataFrame | Mapping[str, Any], path: str | Path,
                  metadata: Mapping[str, str] | None = None) -> None:
    """A table as compressed Parquet: zstd (:data:`ZSTD_LEVEL`), floats byte-stream-split
    (no dictionary, which noisy floats defeat at a high cost), other columns
    dictionary-encoded; float64 columns that are float32-precise are stored as float32
    (:func:`float32_precise`).
    ``metadata``: key/value pairs of the file's schema (units, time origin)."""
    write_stored(stored_columns(frame), path, metadata)


#: zstd's level for the Parquet files: -1, its fastest positive-ratio mode (1 h of streams:
#: 0.22 s CPU and 74.8 MB, against 0.26 s and 73.2 MB at the default level 1; float noise
#: hardly compresses further).
ZSTD_LEVEL = -1
#: From this many rows a table's float columns other than ``t`` are written without min/max
#: statistics (the log-rate tables: nobody selects row groups by a noisy signal's range,
#: and computing them is a tenth of the write: 0.03 s CPU for 1 h of streams).
FLOAT_STATS_ROWS = 100_000


def write_stored(columns: Mapping[str, np.ndarray], path: str | Path,
                 metadata: Mapping[str, str] | None = None) -> None:
    """:func:`write_parquet` of columns already as stored (:func:`stored_columns`)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = list(columns)
    floats = [n for n in names if columns[n].dtype.kind == "f"]
    rows = len(columns[names[0]]) if names else 0
    stats: bool | list[str] = (True if rows < FLOAT_STATS_ROWS else
                               [n for n in names if n == "t" or n not in floats])
    table = pa.table([pa.array(columns[n]) for n in names], names=names)
    if metadata:
        table = table.replace_schema_metadata(dict(metadata))
    pq.write_table(table, str(path), compression="zstd", compression_level=ZSTD_LEVEL,
                   use_dictionary=[c for c in names if c not in floats],
                   column_encoding=dict.fromkeys(floats, "BYTE_STREAM_SPLIT"),
                   write_statistics=stats)


def arrow_without_pandas() -> bool:
    """pyarrow's conversions told that pandas is not installed, if pandas is not imported yet:
    True if so. For a process that writes a fit's outputs and ends (``dsreplay fit``).

    pyarrow's first conversion of a numpy array or a list (``pa.array``: the Parquet tables'
    columns, every rerun component) imports pandas to ask whether the value is a pandas
    object: 0.2-0.4 s of CPU holding the GIL, though no output needs pandas. Here that first
    check is made with pandas' import refused to this thread (a finder of its own at the
    head of ``sys.meta_path``; another thread importing pandas meanwhile gets it, and then
    pyarrow sees it): pyarrow then converts numpy arrays and lists without looking for
    pandas, into the same arrays and files. What asks pyarrow for pandas itself
    (``Table.from_pandas``, ``to_pandas``) imports it then as usual; until one of those has
    run, ``pa.array`` of a pandas Series would take it for a plain sequence, hence a process
    of its own."""
    import importlib.abc
    import sys
    import threading

    if "pandas" in sys.modules:
        return False
    import pyarrow as pa

    me = threading.get_ident()

    class _Refuse(importlib.abc.MetaPathFinder):
        def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> None:
            if threading.get_ident() == me and fullname.partition(".")[0] == "pandas":
                raise ModuleNotFoundError("pandas: not needed by the outputs", name=fullname)

    finder = _Refuse()
    sys.meta_path.insert(0, finder)
    try:
        pa.array([])  # pyarrow's first (and only) try of pandas, refused
    finally:
        sys.meta_path.remove(finder)
    return "pandas" not in sys.modules


def results_json(results: dict[str, Any], *, indent: int | None = 2) -> str:
    """results.json's text: ``schema_version`` first (:mod:`dsreplay.outputs.contract`);
    ``indent=None``: the same values on one line (json's C encoder: for a read-back)."""
    return json.dumps(results_values(results), indent=indent, sort_keys=False,
                      allow_nan=False) + "\n"


def results_values(results: dict[str, Any]) -> dict[str, Any]:
    """What ``json.loads(results_json(results))`` gives, without the text: the values of
    results.json (``schema_version`` first; numpy values as Python's, NaN and inf as None,
    tuples as lists, keys as strings; new containers throughout)."""
    from dsreplay.outputs.version import SCHEMA_VERSION  # not the contract (import time)

    cleaned: dict[str, Any] = _clean({"schema_version": SCHEMA_VERSION, **results})
    return cleaned


def streams_frame(fr: FitResult) -> pd.DataFrame:
    import pandas as pd

    return pd.DataFrame(streams_columns(fr))


def streams_columns(fr: FitResult) -> dict[str, Any]:
    """The columns of streams.parquet."""
    s = fr.streams
    t = np.asarray(s.t, dtype=np.float64)
    # t - t[0]; a clock from +0.0 (a fit's: seconds from the first sample) is that already,
    # bit for bit (no log-length copy)
    cols: dict[str, Any] = {"t": t if t[0] == 0.0 and not np.signbit(t[0]) else t - t[0]}
    for j, a in enumerate("xyz"):
        cols[a] = s.position[:, j]
    if s.velocity is not None:
        for j, a in enumerate("xyz"):
            cols[f"v{a}"] = s.velocity[:, j]
    raw = s.extras.get("velocity_raw")
    if raw is not None:
        for j, a in enumerate("xyz"):
            cols[f"v{a}_raw"] = np.asarray(raw)[:, j]
    for j, name in enumerate(("fx", "fy", "fz", "tx", "ty", "tz")):
        cols[name] = s.wrench[:, j]
    xdot_d = s.extras.get("xdot_d")  # the robot's own logged desired velocity (views)
    if xdot_d is not None and np.shape(xdot_d) == (s.n, 3):
        for j, a in enumerate("xyz"):
            cols[f"v{a}_d"] = np.asarray(xdot_d, dtype=np.float64)[:, j]
    cols["force_norm"] = s.force_norm
    cols["gate"] = s.force_norm > fr.replay.hyper.force_threshold
    return cols


#: Units of the Parquet columns by name (``{name}_normalized``: 1; a parameter: the task's).
COLUMN_UNITS = {"t": "s", **{a: "m" for a in "xyz"}, **{f"v{a}": "m/s" for a in "xyz"},
                **{f"v{a}_raw": "m/s" for a in "xyz"}, **{f"v{a}_d": "m/s" for a in "xyz"},
                **{f"f{a}": "N" for a in "xyz"}, **{f"t{a}": "N m" for a in "xyz"},
                **{f"e_{a}": "m/s" for a in "xyz"}, "force_norm": "N", "gate": "bool",
                "mode": "", "cost": "m^2/s^2 (the adaptation.cost form)",
                "pe_min_eigenvalue": "Gram of S (Eq. 13), the step's coordinates",
                "pe_max_eigenvalue": "Gram of S (Eq. 13), the step's coordinates",
                "pe_rank": "1"}


def parquet_metadata(fr: FitResult, columns: Mapping[str, Any]) -> dict[str, str]:
    """Schema metadata of a Parquet file of a fit: each column's unit and the time origin
    (``t`` is seconds from the log's first sample; ``dsreplay.t0`` its absolute time)."""
    units = {}
    for c in columns:
        if c in COLUMN_UNITS:
            units[c] = COLUMN_UNITS[c]
        elif c.endswith("_normalized"):
            units[c] = "1 (0 at min, 1 at max)"
        else:
            units[c] = "task units (see results.json task.params)"
    t0 = float(fr.streams.t0) + float(fr.streams.t[0])
    return {"dsreplay.units": json.dumps(units), "dsreplay.t0": repr(t0),
            "dsreplay.time_origin": "t [s] from the log's first sample, whose time is "
                                    "dsreplay.t0 [s, the log's clock]",
            "dsreplay.schema": "results.json schema_version " + _schema_version()}


def _schema_version() -> str:
    from dsreplay.outputs.version import SCHEMA_VERSION

    return SCHEMA_VERSION


def theta_frame(fr: FitResult) -> pd.DataFrame:
    import pandas as pd

    return pd.DataFrame(theta_columns(fr))


def theta_columns(fr: FitResult) -> dict[str, Any]:
    """The columns of theta.parquet."""
    r = fr.replay
    cols: dict[str, Any] = {"t": r.t}
    u = r.parameters.normalize(r.theta)
    for j, n in enumerate(r.param_names):
        cols[n] = r.theta[:, j]
    for j, n in enumerate(r.param_names):
        cols[f"{n}_normalized"] = u[:, j]
    for j, a in enumerate(fr.task.axes):
        cols[f"e_{a}"] = r.error[:, j]
    cols["cost"] = r.cost
    cols["gate"] = r.gate
    names = np.array([m.name for m in fr.task.modes], dtype=object)
    cols["mode"] = names[np.asarray(r.mode, dtype=np.int64)]
    pe = fr.analysis.pe_series  # Eq. 13 over the sliding window ending at each update
    if pe and "t" in pe and np.shape(pe["t"]) == r.t.shape:
        for k in ("min_eigenvalue", "max_eigenvalue", "rank"):
            cols[f"pe_{k}"] = np.asarray(pe[k], dtype=np.float64)
    return cols


def stored_tables(fr: FitResult) -> dict[str, tuple[dict[str, np.ndarray], dict[str, str]]]:
    """streams.parquet's and theta.parquet's columns as stored, with their schema metadata."""
    out = {}
    for name, cols in (("streams", streams_columns(fr)), ("theta", theta_columns(fr))):
        out[name] = (stored_columns(cols), parquet_metadata(fr, cols))
    return out


#: Tables written by :func:`write_results` and not yet drawn by :func:`write_views`, by
#: folder: the views draw them from memory, as stored, instead of reading the files back.
_STAGED: dict[str, tuple[FitResult,
                         dict[str, tuple[dict[str, np.ndarray], dict[str, str]]] | None]] = {}
#: Files of a folder still being written in a thread (:func:`wait_written`).
_PENDING: dict[str, list[Future[Path]]] = {}


def _key(out_dir: str | Path) -> str:
    return str(Path(out_dir).resolve())


def _submit(out_dir: str | Path, writes: Sequence[Callable[[], Path]]) -> None:
    """``writes`` in threads (pyarrow's writer runs without the GIL, so they overlap with the
    views being drawn); the threads end with their work (none is left idle in the process:
    a later fork, a long-lived process)."""
    pool = ThreadPoolExecutor(max_workers=len(writes) or 1, thread_name_prefix="dsreplay-out")
    _PENDING.setdefault(_key(out_dir), []).extend(pool.submit(w) for w in writes)
    pool.shutdown(wait=False)


def wait_written(out_dir: str | Path) -> None:
    """Wait for the files of ``out_dir`` still being written in threads; the first error
    among them is raised (after all have ended)."""
    futures = _PENDING.pop(_key(out_dir), [])
    errors = [f.exception() for f in futures]
    for err in errors:
        if err is not None:
            raise err


def write_results(fr: FitResult, out_dir: str | Path, *, json_file: bool = True
                  ) -> dict[str, Path]:
    """results.json, streams.parquet and theta.parquet in ``out_dir``.

    ``json_file=False`` leaves results.json to :func:`finish_results` (written last, with
    the time the outputs took) and the Parquet files may still be being written when this
    returns: :func:`write_views` and :func:`finish_results` wait for them
    (:func:`wait_written`), and meanwhile the views draw the tables from memory."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tables = stored_tables(fr)
    paths = {name: out / f"{name}.parquet" for name in tables}
    _submit(out, [functools.partial(write_atomic, paths[name],
                                    functools.partial(_write_table, cols, meta))
                  for name, (cols, meta) in tables.items()])
    if json_file:
        wait_written(out)
        paths["results"] = write_text_atomic(out / "results.json", results_json(fr.results))
    else:  # write_views and finish_results follow: they take the tables from here
        _STAGED[_key(out)] = (fr, tables)
    return paths


def _write_table(cols: Mapping[str, np.ndarray], meta: Mapping[str, str], path: Path) -> None:
    write_stored(cols, path, meta)


def process_age() -> float | None:
    """Seconds since this process started (Linux ``/proc``; ``None`` elsewhere)."""
    try:
        stat = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return max(0.0, uptime - int(stat[19]) / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None


def finish_results(fr: FitResult, out_dir: str | Path, outputs_start: float,
                   startup: float | None = None) -> Path:
    """``timing_s`` completed (``outputs`` since ``outputs_start``, a ``time.perf_counter``
    value; ``startup``, the process's age when the command began; ``total``, its age now),
    then results.json written (after the files still being written, :func:`wait_written`)."""
    wait_written(out_dir)
    _STAGED.pop(_key(out_dir), None)
    tm = fr.results.setdefault("timing_s", {})
    tm["outputs"] = time.perf_counter() - outputs_start
    if startup is not None:
        tm["startup"] = startup
    age = process_age()
    stages = sum(float(tm.get(k, 0.0)) for k in ("read", "velocity", "replay", "analysis",
                                                  "outputs"))
    tm["total"] = age if age is not None and age >= stages else stages
    return write_text_atomic(Path(out_dir) / "results.json", results_json(fr.results))


def load_results(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    return json.loads(p.read_text(encoding="utf-8"))  # type: ignore[no-any-return]


def views_source(fr: FitResult, out_dir: str | Path) -> FitResult:
    """What the views of ``fr`` are drawn from: its tables as :func:`write_results` stored
    them in ``out_dir`` (from memory if it wrote them in this process, else read back), the
    same numbers ``dsreplay report DIR`` draws later; ``fr`` itself if there are none."""
    from dsreplay.outputs.folder import views_from_tables
    from dsreplay.outputs.folder import views_source as read_back

    staged = _STAGED.pop(_key(out_dir), None)
    if staged is not None and staged[0] is fr:
        tables = staged[1]
        if tables is None:  # fr is the source already (staged_views)
            return fr
        return views_from_tables(fr, {k: cols for k, (cols, _) in tables.items()},
                                 tables["streams"][1], out_dir)
    wait_written(out_dir)
    return read_back(fr, out_dir)


def staged_views(fr: FitResult, out_dir: str | Path) -> FitResult:
    """The fit as :func:`write_results` staged its tables in ``out_dir``
    (:func:`views_source`: streams rounded as stored, views of the float32 tables), to go on
    with in place of ``fr``: :func:`write_views` draws from it as it is and
    :func:`finish_results` writes its ``results`` (``fr``'s own dict). A caller that lets go
    of ``fr`` then frees its float64 streams before the views are drawn (``dsreplay fit`` on
    1 h of 500 Hz: a peak of 0.80 -> 0.64 GB). Without staged tables, ``fr`` itself."""
    from dataclasses import replace

    staged = _STAGED.get(_key(out_dir))
    if staged is None or staged[0] is not fr or staged[1] is None:
        return fr
    src = replace(views_source(fr, out_dir), warmup=fr.warmup)
    _STAGED[_key(out_dir)] = (src, None)
    return src


def write_views(fr: FitResult, out_dir: str | Path,
                progress: Callable[[str, float], None] | None = None, *,
                before_recording: Callable[[], object] | None = None) -> None:
    """recording.rrd and report.html of a fit (each skipped if its library is missing),
    drawn from the tables written to ``out_dir`` (:func:`views_source`: the same page as
    ``dsreplay report DIR`` gives later). ``progress(stage, fraction)``: told as each begins.
    ``before_recording()``: called once the views' arrays are made, before rerun is used
    (``dsreplay fit``: the warm-up joined there, its rerun import overlapping them).

    The desired velocity is computed once for both; rerun encodes the recording and writes
    it in a thread while the page is built; returns when every file of ``out_dir`` is
    written (:func:`wait_written`)."""
    from dsreplay.outputs.html_report import desired_velocity, write_html_report

    out = Path(out_dir)
    try:
        src = views_source(fr, out)
        args = (src.task, src.streams, src.replay, src.analysis, src.results)
        xd = desired_velocity(src.task, src.streams, src.replay)
        if before_recording is not None:
            before_recording()
        try:  # imported now (after before_recording: no import beside the warm-up's)
            from dsreplay.outputs.rerun_rec import start_recording
        except ImportError:
            start_recording = None  # type: ignore[assignment]
        pending = None
        if start_recording is not None:
            if progress is not None:
                progress("rerun recording", 0.9)
            pending = start_recording(*args, out / "recording.rrd", xdot_d=xd)
        try:
            if progress is not None:
                progress("html report", 0.95)
            write_html_report(*args, out / "report.html", xdot_d=xd)
            del src, args, xd  # the views' arrays freed while rerun still encodes (peak RSS)
        finally:
            if pending is not None:
                pending.result()
    finally:
        wait_written(out)


def fleet_job(log: str, out_dir: str, options: Any) -> dict[str, Any]:
    """One log of a fleet (:mod:`dsreplay.fitting.fleet`): fit it and write its result folder.
    Never raises: a failure comes back as ``status = "failed"`` with the error's one line."""
    from dsreplay.errors import DsreplayError
    from dsreplay.fitting.pipeline import fit
    from dsreplay.outputs.atomic import OutputFolder

    t0 = time.perf_counter()
    dest: OutputFolder | None = None
    try:
        # like `dsreplay fit`: the folder is locked, written aside and swapped in whole
        dest = OutputFolder(out_dir, create_parent=True, option="fleet folder")
        fr = fit(log, config_layers=list(options.config_layers), task=options.task,
                 sets=dict(options.sets), command=[*options.command, log])
        t_out = time.perf_counter()
        write_results(fr, dest.stage, json_file=False)
        if options.report:
            write_views(fr, dest.stage)
        finish_results(fr, dest.stage, t_out)
        dest.commit()
        fr.results["timing_s"]["total"] = time.perf_counter() - t0
        res = results_values({k: fr.results[k] for k in (
            "input", "task", "param_names", "segments", "theta_final", "timing_s",
            "warnings") if k in fr.results})
        return {"log": log, "out": out_dir, "status": "ok", "error": "", "results": res}
    except DsreplayError as err:
        msg = str(err)
    except Exception as err:  # one bad log must not stop the fleet
        msg = f"{type(err).__name__}: {str(err)[:300]}"
    finally:
        if dest is not None and not dest.committed:
            dest.release()
    return {"log": log, "out": out_dir, "status": "failed", "error": msg, "results": None,
            "runtime_s": time.perf_counter() - t0}
