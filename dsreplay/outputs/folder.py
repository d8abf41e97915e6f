"""A result folder read back (issue 11 item 2): what the views need, from results.json and the
Parquet files ``fit`` writes, without the log and without re-fitting.

:func:`load_folder` gives the :class:`~dsreplay.fitting.pipeline.FitResult` the views take:
the task rebuilt from results.json's saved ``config.task`` section, the streams from
streams.parquet, the replay's trajectory and the sliding PE (``pe_*``) from theta.parquet and
every segment's verdicts from results.json (the same numbers ``fit`` wrote, not a new
analysis).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.adaptation.law import coordinate_scale
from dsreplay.adaptation.replay import ReplayResult
from dsreplay.analysis.analyze import Analysis, SegmentReport
from dsreplay.analysis.convergence import Convergence
from dsreplay.analysis.estimate import BatchEstimate
from dsreplay.analysis.pe import PEReport
from dsreplay.analysis.segments import Segment
from dsreplay.errors import DataError, DsreplayError
from dsreplay.fitting.config import FitConfig, build_task, resolve
from dsreplay.fitting.pipeline import FitResult
from dsreplay.streams.series import Streams

#: The files a result folder needs for the views to be rebuilt from it.
FOLDER_FILES = ("results.json", "streams.parquet", "theta.parquet")


def has_tables(folder: str | Path, *, results: bool = True) -> bool:
    """True if ``folder`` holds every file :func:`load_folder` reads; ``results=False``:
    the Parquet files only."""
    need = FOLDER_FILES if results else FOLDER_FILES[1:]
    return all((Path(folder) / f).is_file() for f in need)


def current_tables(folder: str | Path) -> bool:
    """True if ``folder``'s tables are this version's (units, time origin and the sliding PE
    in theta.parquet): its views can be drawn from it alone."""
    if not has_tables(folder):
        return False
    import pyarrow.parquet as pq

    try:
        meta = pq.read_schema(str(Path(folder) / "theta.parquet")).metadata or {}
    except (OSError, ValueError):
        return False
    return b"dsreplay.units" in meta


#: Fits read back by :func:`load_folder` (by id; held weakly): their views are drawn from
#: them as they are, without reading the files a second time.
_FROM_FILES: weakref.WeakValueDictionary[int, FitResult] = weakref.WeakValueDictionary()


def views_source(fr: FitResult, folder: str | Path) -> FitResult:
    """What the views of a fit are drawn from: the fit read back from ``folder``'s Parquet
    files (with its results dictionary), so that ``fit`` and a later ``dsreplay report DIR``
    draw the same numbers; ``fr`` itself if the folder lacks them or ``fr`` was read back
    from files already (:func:`load_folder`)."""
    if _FROM_FILES.get(id(fr)) is fr or not has_tables(folder, results=False):
        return fr
    back = load_folder(folder, results=fr.results)
    return FitResult(back.config, back.task, back.streams, back.replay, back.analysis,
                     fr.results, fr.load_report, fr.ground_truth, fr.timings)


def views_from_tables(fr: FitResult, tables: Mapping[str, Mapping[str, np.ndarray]],
                      metadata: Mapping[str, str], folder: str | Path = "") -> FitResult:
    """:func:`views_source` without reading the files back: ``tables`` are the columns of
    streams.parquet and theta.parquet as they are stored (float32 where they are) and
    ``metadata`` streams.parquet's schema metadata; the same code then rebuilds the fit, so
    the views are the ones ``dsreplay report DIR`` draws from the files. The streams are the
    views' own (:func:`_streams` ``lean``): what they draw is widened to float64, the rest
    stays as stored."""
    from dsreplay.outputs.results import results_values

    res = results_values(fr.results)  # the values results.json has
    meta = {str(k).encode(): str(v).encode() for k, v in metadata.items()}
    back = _rebuild_from(Path(folder), res, dict(tables["streams"]), meta,
                         dict(tables["theta"]), lean=True)
    return FitResult(back.config, back.task, back.streams, back.replay, back.analysis,
                     fr.results, fr.load_report, fr.ground_truth, fr.timings)


def _f(v: Any) -> float:
    """A results.json number (null: NaN)."""
    return float("nan") if v is None else float(v)


def _read(path: Path) -> tuple[dict[str, np.ndarray], dict[bytes, bytes]]:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(str(path))
    except (OSError, ValueError) as err:
        raise DataError(f"{path}: not a readable Parquet file ({err})") from None
    cols = {name: table.column(name).to_numpy(zero_copy_only=False)
            for name in table.column_names}
    return cols, dict(table.schema.metadata or {})


def _streams(cols: dict[str, np.ndarray], meta: dict[bytes, bytes], axes: tuple[str, ...],
             path: Path, *, lean: bool = False) -> Streams:
    """The streams of streams.parquet's columns: float64 (float32 columns widened exactly).

    ``lean`` (the views of a fit, :func:`views_from_tables`): a position, velocity or wrench
    whose columns are the rows of one float32 array (as :func:`~dsreplay.outputs.results.
    stored_columns` keeps them) is that array transposed, read-only, no copy; the views
    read them as stored (:func:`_lean_drawn`: ``x`` and ``xdot`` float32 views, widened
    exactly where the views keep a value) and only ``force_norm`` is float64 (an hour: 14
    MB of fresh float64, against 290 MB widened in full)."""
    def block(names: list[str], keep: bool = False) -> np.ndarray | None:
        if not all(n in cols for n in names):
            return None
        columns = [np.asarray(cols[n]) for n in names]
        rows = _rows_of(columns) if lean and not keep else None
        if rows is not None and rows.dtype == np.float32:
            return _read_only(rows.T)  # (n, k) float32, as stored (the tables' own memory)
        return _widened_block(columns)

    position = block(["x", "y", "z"])
    wrench = block(["fx", "fy", "fz", "tx", "ty", "tz"])
    if position is None or wrench is None or "t" not in cols:
        raise DataError(f"{path}: not the streams table of dsreplay fit (no t, x..z, fx..tz)")
    extras: dict[str, Any] = {}
    for key, names in (("velocity_raw", ["vx_raw", "vy_raw", "vz_raw"]),
                       ("xdot_d", ["vx_d", "vy_d", "vz_d"])):
        b = block(names, keep=True)
        if b is not None:
            extras[key] = b
    t0 = float(meta.get(b"dsreplay.t0", b"0"))
    t = np.asarray(cols["t"], dtype=np.float64)
    velocity = block(["vx", "vy", "vz"])
    return Streams(t=t, position=position, wrench=wrench, velocity=velocity, axes=axes, t0=t0,
                   extras=extras)


#: Rows of the force widened at a time for :func:`_lean_drawn`'s ``force_norm`` (a buffer
#: that stays in cache, reused: no log-length float64 copy of the force).
NORM_ROWS = 65536


def _lean_drawn(streams: Streams) -> None:
    """What the views draw of a lean :class:`Streams` (its float32 blocks as stored), set in
    Streams' cache: ``x`` and ``xdot``, the DS axes' columns of the float32 position and
    velocity as read-only views (no copy: the views' passes read float32 and widen exactly
    what they keep, so they draw what the float64 streams give); ``force_norm``, Streams'
    own definition over the force widened exactly, :data:`NORM_ROWS` rows at a time (the
    definition works row by row: the same bits as over the whole widened force)."""
    from types import SimpleNamespace

    idx = streams.axis_index
    run = idx == list(range(idx[0], idx[0] + len(idx)))
    cache = streams.__dict__  # where functools.cached_property keeps Streams' values
    for name, a in (("x", streams.position), ("xdot", streams.velocity)):
        if a is not None and a.dtype == np.float32:
            # the DS axes: a view, or (not a run of columns) their rows gathered, then (n, m)
            cache[name] = _read_only(a[:, idx[0]:idx[0] + len(idx)] if run
                                     else np.ascontiguousarray(a.T[idx]).T)
    if streams.wrench.dtype == np.float32:
        force = streams.wrench[:, :3]
        n = force.shape[0]
        norm = vars(Streams)["force_norm"].func  # Streams.force_norm's own definition
        out = np.empty(n)
        buf = np.empty((min(n, NORM_ROWS), 3))  # C order, as a widened copy of the force is
        for i in range(0, n, NORM_ROWS):
            part = buf[: min(n, i + NORM_ROWS) - i]
            np.copyto(part, force[i:i + part.shape[0]])
            out[i:i + part.shape[0]] = norm(SimpleNamespace(wrench=part))
        cache["force_norm"] = _read_only(out)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _widened_block(columns: list[np.ndarray]) -> np.ndarray:
    """(n, k) float64, C order, of k columns (float32 ones widened exactly): one transposing
    conversion of their (k, n) stack, or of the (k, n) array they are the rows of."""
    rows = _rows_of(columns)
    if rows is None:
        rows = np.stack(columns)
    return np.ascontiguousarray(rows.T, dtype=np.float64)


def _rows_of(columns: list[np.ndarray]) -> np.ndarray | None:
    """The (k, n) array whose consecutive rows ``columns`` are (no copy), if there is one."""
    base = columns[0].base
    if not isinstance(base, np.ndarray) or base.ndim != 2 or not base.flags.c_contiguous:
        return None
    start = columns[0].__array_interface__["data"][0] - base.__array_interface__["data"][0]
    first, rest = divmod(start, base.strides[0])
    if rest or first + len(columns) > base.shape[0]:
        return None
    rows = base[first:first + len(columns)]
    same = all(c.base is base and c.dtype == base.dtype and c.shape == rows.shape[1:]
               and c.__array_interface__["data"][0] == rows[i].__array_interface__["data"][0]
               for i, c in enumerate(columns))
    return rows if same else None


class _ModeIndex(dict[str, int]):
    """A mode's index by its name; anything else, that of its ``str`` (0 if none): what
    ``index.get(str(m), 0)`` gives for every m."""

    def __missing__(self, key: Any) -> int:
        return 0 if isinstance(key, str) else self.get(str(key), 0)


def _replay(cols: dict[str, np.ndarray], res: dict[str, Any], task: Any,
            hyper: Hyperparameters) -> ReplayResult:
    names = tuple(res["param_names"])
    t = np.asarray(cols["t"], dtype=np.float64)
    u = t.size
    theta = (np.column_stack([np.asarray(cols[n], dtype=np.float64) for n in names])
             if u else np.zeros((0, len(names))))
    error = (np.column_stack([np.asarray(cols[f"e_{a}"], dtype=np.float64)
                              for a in task.axes]) if u else np.zeros((0, len(task.axes))))
    index = _ModeIndex({m.name: i for i, m in enumerate(task.modes)})
    named: Any = cols.get("mode", [])  # the names, one per update: their indices (C loop)
    mode = np.fromiter(map(index.__getitem__, named), dtype=np.int64, count=len(named))
    p, m = len(names), len(task.axes)
    scale = coordinate_scale(task.parameters, hyper)
    zeros = np.broadcast_to(0.0, (u, m, p))  # not kept by fit (no view draws them)
    return ReplayResult(t=t, theta=theta, theta0=np.asarray(res["theta0"], dtype=np.float64),
                        error=error, cost=np.asarray(cols["cost"], dtype=np.float64),
                        gate=np.asarray(cols["gate"], dtype=bool), mode=mode,
                        grad=np.broadcast_to(0.0, (u, p)), S=zeros, info=None,
                        scale=np.asarray(scale, dtype=np.float64), param_names=names,
                        hyper=hyper, parameters=task.parameters,
                        engine=str((res.get("replay") or {}).get("engine", "")))


def _pe(d: dict[str, Any]) -> PEReport:
    return PEReport(satisfied=bool(d.get("satisfied")), rank=int(d.get("rank") or 0),
                    size=int(d.get("size") or 0), min_eigenvalue=_f(d.get("min_eigenvalue")),
                    condition=_f(d.get("condition")), delta=_f(d.get("delta")),
                    unexcited=list(d.get("unexcited") or []),
                    eigenvalues=[_f(v) for v in d.get("eigenvalues") or []],
                    predicted_rates=[_f(v) for v in d.get("predicted_rates") or []],
                    params=list(d.get("params") or []))


def _estimate(seg: dict[str, Any], names: list[str]) -> BatchEstimate | None:
    est = seg.get("estimate")
    if est is None or seg.get("theta_star") is None:
        return None
    star = np.array([_f(v) for v in seg["theta_star"]])
    ci = np.array([_f(v) for v in seg.get("theta_star_ci") or [None] * star.size])
    fitted = (np.asarray(est["fitted"], dtype=bool) if est.get("fitted") is not None
              else np.isfinite(ci))  # folders written before 'fitted' was kept
    known: dict[str, Any] = {k: est[k] for k in ("model", "ci_method", "message")
                             if isinstance(est.get(k), str)}
    floats: dict[str, Any] = {k: _f(est.get(k)) for k in (
        "tau", "tau_ci", "friction", "friction_ci", "lag_wald", "hausman", "k_h", "k_h_ci",
        "force_rms_velocity", "force_hausman") if k in est}
    arrays: dict[str, Any] = {k: np.array([_f(v) for v in est[k]]) for k in (
        "drift", "tau_anisotropy", "theta_star_ci_iid", "force_offset") if est.get(k)}
    return BatchEstimate(theta_star=star, theta_star_ci=ci, fitted=fitted,
                         alpha=_f(est.get("alpha")), alpha_ci=_f(est.get("alpha_ci")),
                         alpha_fitted=bool(est.get("alpha_fitted")),
                         rms_residual=_f(est.get("rms_residual")),
                         n_samples=int(est.get("n_samples") or 0),
                         success=bool(est.get("success")), **known, **floats, **arrays)


def _segment(seg: dict[str, Any], names: list[str]) -> SegmentReport:
    c = seg.get("convergence") or {}
    conv = Convergence(converged=bool(seg.get("converged")),
                       convergence_time=seg.get("convergence_time"),
                       cost_start=_f(c.get("cost_start")), cost_end=_f(c.get("cost_end")),
                       observed_rate=(seg.get("pe") or {}).get("observed_rate"),
                       tolerance=_f(c.get("tolerance")), reason=str(c.get("reason", "")),
                       status=str(c.get("status", "")),
                       parameters=list(c.get("parameters") or []),
                       noise_floor=c.get("noise_floor"))
    pe = seg.get("pe") or {}
    window = (None if pe.get("worst_window") is None or pe.get("window") is None else
              (float(pe["worst_window"][0]), float(pe["worst_window"][1]), float(pe["window"])))
    est = _estimate(seg, names)
    return SegmentReport(segment=Segment(float(seg["t_start"]), float(seg["t_end"])),
                         theta_end=np.array([_f(v) for v in seg["theta_end"]]),
                         adapted=list(seg.get("adapted") or []), convergence=conv,
                         pe=_pe(pe), estimate=est,
                         pe_average=_pe(pe["average"]) if pe.get("average") else None,
                         pe_window=window, rates=list(pe.get("rates") or []),
                         at_bound=list((seg.get("estimate") or {}).get("at_bound") or []),
                         param_names=tuple(names))


def _config(res: dict[str, Any]) -> FitConfig:
    saved = res.get("config") or {}
    sec = saved.get("task") if isinstance(saved.get("task"), dict) else None
    return resolve([saved], sec.get("kind") if sec else None, {"task": sec} if sec else None)


def load_folder(folder: str | Path, results: dict[str, Any] | None = None) -> FitResult:
    """The fit behind a result folder, read back from its files (no log, no re-fit);
    ``results``: its results dictionary if results.json is not written yet."""
    from dsreplay.outputs.contract import from_json
    from dsreplay.outputs.results import load_results, results_values

    d = Path(folder)
    missing = [f for f in FOLDER_FILES if not (d / f).is_file()
               and not (results is not None and f == "results.json")]
    if missing:
        raise DataError(f"{d}: no {', '.join(missing)} (written by dsreplay fit)")
    if results is not None:
        res = results_values(results)
    else:
        try:
            res = load_results(d)
        except (OSError, ValueError) as err:
            raise DataError(f"{d / 'results.json'}: not readable ({err})") from None
        from_json(res)  # the contract's check: a wrong key is one line, not a traceback
    try:
        back = _rebuild(d, res)
        _FROM_FILES[id(back)] = back
        return back
    except DsreplayError:
        raise
    except (KeyError, IndexError, TypeError, ValueError) as err:  # tables that do not fit
        raise DataError(f"{d}: its results.json and Parquet files do not fit together "
                        f"({type(err).__name__}: {err}); run dsreplay fit again") from None


def _rebuild(d: Path, res: dict[str, Any]) -> FitResult:
    s_cols, s_meta = _read(d / "streams.parquet")
    t_cols, _ = _read(d / "theta.parquet")
    return _rebuild_from(d, res, s_cols, s_meta, t_cols)


def _rebuild_from(d: Path, res: dict[str, Any], s_cols: dict[str, np.ndarray],
                  s_meta: dict[bytes, bytes], t_cols: dict[str, np.ndarray], *,
                  lean: bool = False) -> FitResult:
    """The fit from results.json's dictionary and the two tables' columns (``lean``: the
    streams as the views need them, :func:`_streams`)."""
    cfg = _config(res)
    axes = tuple(res["task"]["axes"])
    task = build_task(cfg.task_section, axes)
    hyper = Hyperparameters(**res["hyperparameters"])
    streams = _streams(s_cols, s_meta, axes, d / "streams.parquet", lean=lean)
    replay = _replay(t_cols, res, task, hyper)
    names = list(res["param_names"])
    pe_series = ({"t": replay.t, **{k: np.asarray(t_cols[f"pe_{k}"], dtype=np.float64) for k in
                                    ("min_eigenvalue", "max_eigenvalue", "rank")}}
                 if "pe_rank" in t_cols else {})
    analysis = Analysis(segments=[_segment(s, names) for s in res.get("segments") or []],
                        pe_series=pe_series,
                        robot_theta_source=str((res.get("replay") or {}).get("robot_theta",
                                                                              "replay")))
    streams_info = {"velocity_estimation": res.get("velocity", {}),
                    "warnings": list((res.get("input") or {}).get("warnings", []))}
    streams = Streams(t=streams.t, position=streams.position, wrench=streams.wrench,
                      velocity=streams.velocity, axes=streams.axes, t0=streams.t0,
                      extras=streams.extras, info=streams_info)
    if lean:
        _lean_drawn(streams)
    timing = {k: float(v) for k, v in (res.get("timing_s") or {}).items()
              if isinstance(v, int | float) and math.isfinite(v)}
    return FitResult(cfg, task, streams, replay, analysis, res,
                     ground_truth=res.get("ground_truth"), timings=timing)
