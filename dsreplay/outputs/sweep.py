"""Hyper-parameter sweeps: many replays + analyses of one log, locally or on a Dask cluster.

The streams are read and filtered once; configurations that share ``window``, ``samples`` and
``dt`` share one :func:`dsreplay.adaptation.make_windows`. Each run is a full replay and
analysis (without the batch Theta* fit: the reference Theta* is computed once, see below), and
gives one row of metrics:

* ``convergence_time``: mean over the segments that converged of the time from the segment's
  start to settling [s] (NaN if none did); ``converged_fraction``: their share.
* ``final_error``: mean over segments of the error of Theta at the segment's end against the
  reference Theta*: for polishing max(centre distance, semi-axis error) [m]
  (:func:`dsreplay.ds.ellipse_errors`), otherwise the largest absolute error of the adapted
  parameters (raw units); ``final_error_max`` the worst segment. The reference is the ground
  truth (``ground_truth["segments"]``, matched by overlap) when given, else the batch estimate
  of each segment (Eq. 8) fitted once with the base hyper-parameters.
* ``fluctuation``: mean over converged segments of the RMS (over adapted parameters) of the
  standard deviation of normalised Theta after the convergence time, within the segment.
* ``pe_margin``: min over segments of lambda_min / delta of the PE verdict (Eq. 13 over its
  worst window; > 1: every direction excited).
* ``pareto``: on the speed/fluctuation Pareto front (minimising both) among converged runs.

A run that fails (the law diverges, an invalid configuration) is recorded with
``status = "failed"`` and its ``error`` message, not raised.
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.adaptation.replay import make_windows, replay
from dsreplay.analysis.analyze import Analysis, AnalysisConfig, analyze
from dsreplay.ds.base import Task
from dsreplay.ds.polishing import ellipse_errors
from dsreplay.errors import ConfigError, DsreplayError
from dsreplay.streams.series import Streams

FloatArray = NDArray[np.float64]
Executor = Literal["local", "dask"]
Progress = Callable[[int, int], None]

#: Keys a sweep may vary (``adaptation.`` prefix optional) and their value types.
SWEEP_KEYS: dict[str, type] = {"epsilon": float, "h": float, "window": float, "samples": int,
                               "dt": float, "force_threshold": float}
METRICS = ("convergence_time", "converged_fraction", "final_error", "final_error_max",
           "fluctuation", "pe_margin")

Reference = list[tuple[float, float, FloatArray]]


def _key(name: str) -> str:
    short = name.split(".", 1)[1] if name.startswith("adaptation.") else name
    if short not in SWEEP_KEYS:
        raise ConfigError(f"sweep.{name}", f"cannot sweep {name!r}; sweepable: "
                          f"{', '.join('adaptation.' + k for k in SWEEP_KEYS)}")
    return short


def _value(short: str, v: Any) -> Any:
    if SWEEP_KEYS[short] is int:
        if isinstance(v, float) and v.is_integer():
            return int(v)
        return v
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else v


def configurations(grid: Mapping[str, Sequence[Any]] | None = None, random: int | None = None,
                   ranges: Mapping[str, Sequence[float]] | None = None,
                   seed: int = 0) -> list[dict[str, Any]]:
    """The Cartesian product of ``grid`` followed by ``random`` configurations drawn uniformly
    within ``ranges`` (``{key: (lo, hi)}``; integers are rounded; ``epsilon`` and ``h`` are
    drawn log-uniformly). Keys are returned as given (e.g. ``"adaptation.epsilon"``)."""
    out: list[dict[str, Any]] = []
    grid = dict(grid or {})
    for k in grid:
        _key(k)
    if grid:
        names = list(grid)
        for combo in itertools.product(*(list(grid[k]) for k in names)):
            out.append({k: _value(_key(k), v) for k, v in zip(names, combo, strict=True)})
    if random:
        rng = np.random.default_rng(seed)
        rr = dict(ranges or {})
        if not rr:
            rr = {k: (min(v), max(v)) for k, v in grid.items() if len(v)}
        if not rr:
            raise ConfigError("sweep.ranges", "random configurations need ranges")
        for _ in range(int(random)):
            cfg: dict[str, Any] = {}
            for k, span in rr.items():
                short = _key(k)
                lo, hi = float(span[0]), float(span[1])
                if not lo <= hi:
                    raise ConfigError(f"sweep.ranges.{k}", f"needs lo <= hi, got {span}")
                if short in ("epsilon", "h") and lo > 0:
                    v = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
                else:
                    v = float(rng.uniform(lo, hi))
                cfg[k] = round(v) if SWEEP_KEYS[short] is int else v
            out.append(cfg)
    return out or [{}]


def _hyper(base: Hyperparameters, cfg: Mapping[str, Any]) -> Hyperparameters:
    return base.replace(**{_key(k): v for k, v in cfg.items()})


# --------------------------------------------------------------------------------------------
# One run
# --------------------------------------------------------------------------------------------


def _match(reference: Reference, t0: float, t1: float) -> FloatArray | None:
    best, overlap = None, 0.0
    for a, b, star in reference:
        ov = min(t1, b) - max(t0, a)
        if ov > overlap:
            best, overlap = star, ov
    return best


def _segment_error(task: Task, theta: FloatArray, star: FloatArray, cols: list[int]) -> float:
    if task.settings.get("ds") == "polishing":
        e = ellipse_errors(theta, star)
        return float(max(e["centre"], e["axes"]))
    if not cols:
        return math.nan
    return float(np.max(np.abs(theta[cols] - star[cols])))


def run_metrics(task: Task, analysis: Analysis, tu: FloatArray,
                u: FloatArray) -> dict[str, Any]:
    """The metrics of one run that need no reference (see the module docstring), and the
    segments' end points (``_segments``) for :func:`error_metrics`."""
    names = list(task.param_names)
    conv_times, flucts, margins, ends = [], [], [], []
    for s in analysis.segments:
        cols = [names.index(n) for n in s.adapted]
        c = s.convergence
        if c.converged and c.convergence_time is not None:
            conv_times.append(float(c.convergence_time))
            sel = (tu >= s.segment.t_start + c.convergence_time) & (tu <= s.segment.t_end)
            if sel.sum() >= 2 and cols:
                sd = np.std(u[sel][:, cols], axis=0)
                flucts.append(float(np.sqrt(np.mean(sd ** 2))))
        ends.append((s.segment.t_start, s.segment.t_end, np.asarray(s.theta_end).tolist(),
                     cols))
        if s.pe.size:
            margins.append(s.pe.min_eigenvalue / s.pe.delta if s.pe.delta > 0 else
                           (math.inf if s.pe.min_eigenvalue > 0 else 0.0))
    n = len(analysis.segments)
    return {
        "n_segments": n,
        "convergence_time": float(np.mean(conv_times)) if conv_times else math.nan,
        "converged_fraction": len(conv_times) / n if n else math.nan,
        "fluctuation": float(np.mean(flucts)) if flucts else math.nan,
        "pe_margin": float(np.min(margins)) if margins else math.nan,
        "_segments": ends,
    }


def error_metrics(task: Task, ends: list[tuple[float, float, list[float], list[int]]],
                  reference: Reference) -> dict[str, float]:
    """``final_error`` (mean over segments) and ``final_error_max`` against the reference."""
    errors = []
    for t0, t1, theta, cols in ends:
        star = _match(reference, t0, t1)
        if star is not None and np.all(np.isfinite(star[cols])):
            errors.append(_segment_error(task, np.asarray(theta), star, cols))
    return {"final_error": float(np.mean(errors)) if errors else math.nan,
            "final_error_max": float(np.max(errors)) if errors else math.nan}


def _run_chunk(task: Task, streams: Streams, base: Hyperparameters,
               analysis_config: AnalysisConfig,
               items: list[tuple[int, dict[str, Any]]],
               references: Reference | None = None) -> list[dict[str, Any]]:
    """Run configurations that share one window set (same window, samples, dt); convergence
    is judged against ``references`` (the runs fit no Theta* of their own)."""
    rows: list[dict[str, Any]] = []
    windows: Any = None
    for idx, cfg in items:
        t0 = time.perf_counter()
        row: dict[str, Any] = {"config_id": idx, **cfg}
        try:
            hyper = _hyper(base, cfg)
            if windows is None:
                windows = make_windows(streams, hyper)
            result = replay(task, streams, hyper, windows=windows)
            an = analyze(task, streams, result, analysis_config, references=references)
            u = result.parameters.normalize(result.theta)
            row.update(run_metrics(task, an, result.t, u))
            row["theta_final"] = result.theta_final.tolist()
            row["status"], row["error"] = "ok", ""
        except DsreplayError as exc:
            row.update({m: math.nan for m in METRICS})
            row["status"], row["error"] = "failed", f"{type(exc).__name__}: {exc}"
        except FloatingPointError as exc:  # numerical blow-up outside the law's checks
            row.update({m: math.nan for m in METRICS})
            row["status"], row["error"] = "failed", f"FloatingPointError: {exc}"
        row["runtime_s"] = time.perf_counter() - t0
        rows.append(row)
    return rows


def _mp_context() -> Any:
    """``fork`` (fast start, no re-import) when this process runs a single thread and the
    platform has it, else ``spawn`` (safe with threads; needs the ``__main__`` guard)."""
    if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


# the worker processes' copy of the inputs (sent once, by the pool initializer)
_WORKER: dict[str, Any] = {}


def _init_worker(task: Task, streams: Streams, base: Hyperparameters,
                 analysis_config: AnalysisConfig, references: Reference | None = None) -> None:
    _WORKER.update(task=task, streams=streams, base=base, cfg=analysis_config,
                   ref=references)


def _run_in_worker(items: list[tuple[int, dict[str, Any]]]) -> list[dict[str, Any]]:
    w = _WORKER
    return _run_chunk(w["task"], w["streams"], w["base"], w["cfg"], items, w.get("ref"))


# --------------------------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------------------------


def reference_theta(task: Task, streams: Streams, base: Hyperparameters,
                    analysis_config: AnalysisConfig,
                    ground_truth: Mapping[str, Any] | None) -> tuple[Reference, str]:
    """Theta* per segment: the ground truth's, else the batch estimates with ``base``."""
    if ground_truth and ground_truth.get("segments"):
        ref = [(float(s["t_start"]), float(s["t_end"]),
                np.asarray(s["theta_star"], dtype=np.float64))
               for s in ground_truth["segments"] if s.get("theta_star") is not None]
        return ref, "ground_truth"
    an = analyze(task, streams, replay(task, streams, base), replace(analysis_config,
                                                                       estimate=True))
    ref = [(s.segment.t_start, s.segment.t_end, np.asarray(s.estimate.theta_star))
           for s in an.segments if s.estimate is not None]
    return ref, "batch_estimate"


def _chunks(configs: list[dict[str, Any]], base: Hyperparameters,
            n_tasks: int) -> list[list[tuple[int, dict[str, Any]]]]:
    """Group by (window, samples, dt) and split groups so there are >= ``n_tasks`` chunks."""
    groups: dict[tuple[Any, ...], list[tuple[int, dict[str, Any]]]] = {}
    for i, cfg in enumerate(configs):
        try:
            h = _hyper(base, cfg)
            key: tuple[Any, ...] = (h.window, h.samples, h.dt)
        except DsreplayError:
            key = ("invalid", i)
        groups.setdefault(key, []).append((i, cfg))
    chunks = list(groups.values())
    while len(chunks) < n_tasks and max(len(c) for c in chunks) > 1:
        chunks.sort(key=len)
        big = chunks.pop()
        half = len(big) // 2
        chunks += [big[:half], big[half:]]
    return chunks


def pareto_front(speed: NDArray[Any], fluct: NDArray[Any]) -> NDArray[np.bool_]:
    """Points not dominated in (speed, fluctuation), both minimised; NaNs are never on it."""
    s = np.asarray(speed, dtype=np.float64)
    f = np.asarray(fluct, dtype=np.float64)
    ok = np.isfinite(s) & np.isfinite(f)
    front = np.zeros(s.size, dtype=bool)
    idx = np.flatnonzero(ok)
    for i in idx:
        dominated = np.any((s[idx] <= s[i]) & (f[idx] <= f[i]) & ((s[idx] < s[i])
                                                                 | (f[idx] < f[i])))
        front[i] = not dominated
    return front


def run_sweep(task: Task, streams: Streams, base_hyper: Hyperparameters,
              grid: Mapping[str, Sequence[Any]] | None = None, random: int | None = None,
              ranges: Mapping[str, Sequence[float]] | None = None,
              analysis_config: AnalysisConfig | None = None, executor: Executor = "local",
              scheduler: Any = None, workers: int = 2, progress: Progress | None = None, *,
              ground_truth: Mapping[str, Any] | None = None, seed: int = 0,
              baseline: bool = False, tune: bool = True) -> pd.DataFrame:
    """Replay and analyse ``streams`` for every configuration of the sweep.

    Args:
        grid: ``{"adaptation.epsilon": [...], ...}``: the Cartesian product is run.
        random, ranges: also run ``random`` configurations drawn within ``ranges``
            (``{key: (lo, hi)}``; default: the grid's extent), reproducibly from ``seed``.
        analysis_config: settings of :func:`dsreplay.analysis.analyze` (the batch Theta* fit
            is done once for the reference, not per run).
        executor: ``"local"``: a process pool of ``workers`` processes (``workers <= 1``: in
            this process); ``"dask"``: a ``dask.distributed`` cluster at ``scheduler`` (an
            address or a ``Client``).
        progress: called as ``progress(done, total)`` after each chunk of runs.
        ground_truth: ``{"segments": [{"t_start", "t_end", "theta_star"}]}`` (results.json's
            ``ground_truth``) for the final error; without it the batch estimates are used.
        baseline: also run ``base_hyper`` itself (the log's own hyper-parameters), as the last
            row with ``source = "baseline"``: the reference the comparison page colours by.
        tune: (Dask) the fleet's worker plugin on the cluster for the sweep
            (:func:`dsreplay.fitting.fleet.tuned_workers`: each worker's profiler paused and
            its malloc thresholds set while the sweep runs, then restored).

    Returns:
        One row per configuration: ``config_id``, ``source`` ("grid" or "random"), the swept
        keys, the metrics, ``pareto``,
        ``status`` ("ok"/"failed"), ``error``, ``runtime_s`` and ``theta_final``; the frame's
        ``attrs`` hold the reference source, the keys and the base hyper-parameters.
    """
    cfg = analysis_config or AnalysisConfig()
    configs = configurations(grid, random, ranges, seed)
    baseline_id = len(configs) if baseline and configs != [{}] else None
    if baseline_id is not None:
        configs = [*configs, {}]
    run_cfg = replace(cfg, estimate=False)
    n_workers = max(1, int(workers))
    parallel = executor == "dask" or n_workers > 1
    chunks = _chunks(configs, base_hyper, 2 * n_workers if parallel else 1)
    total = len(configs)
    done = 0
    rows: list[dict[str, Any]] = []

    def collect(part: list[dict[str, Any]]) -> None:
        nonlocal done
        rows.extend(part)
        done += len(part)
        if progress is not None:
            progress(done, total)

    def ref() -> tuple[Reference, str]:
        return reference_theta(task, streams, base_hyper, cfg, ground_truth)

    if executor == "dask":
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed

        client = (scheduler if isinstance(scheduler, Client) else Client(scheduler)  # type: ignore[no-untyped-call]
                  if scheduler else  # H6: a cluster dsreplay starts is local, no dashboard
                  Client(host="127.0.0.1", dashboard_address=None))  # type: ignore[no-untyped-call]
        from dsreplay.fitting.fleet import tuned_workers

        try:
            reference, source = ref()  # first: the runs judge convergence against it
            with tuned_workers(client, tune=tune):
                data = client.scatter([task, streams, base_hyper, run_cfg],  # type: ignore[no-untyped-call]
                                      broadcast=True)
                futures = [client.submit(_run_chunk, *data, ch, reference, pure=False)
                           for ch in chunks]
                for fut in dask_completed(futures):  # type: ignore[no-untyped-call]
                    collect(fut.result())
        finally:
            if client is not scheduler:
                client.close()  # type: ignore[no-untyped-call]
    elif executor == "local" and parallel and len(chunks) > 1:
        ctx = _mp_context()
        reference, source = ref()  # first: the runs judge convergence against it
        with ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(task, streams, base_hyper, run_cfg,
                                           reference)) as pool:
            futs = [pool.submit(_run_in_worker, ch) for ch in chunks]
            for f in as_completed(futs):
                collect(f.result())
    elif executor == "local":
        reference, source = ref()
        for ch in chunks:
            collect(_run_chunk(task, streams, base_hyper, run_cfg, ch, reference))
    else:
        raise ConfigError("sweep.executor", f"must be 'local' or 'dask', got {executor!r}")
    for row in rows:
        ends = row.pop("_segments", None)
        if row.get("status") == "ok" and ends is not None:
            row.update(error_metrics(task, ends, reference))

    df = pd.DataFrame(rows).sort_values("config_id").reset_index(drop=True)
    n_grid = len(configurations(grid)) if grid else 0
    df["source"] = np.where(df["config_id"] < n_grid, "grid", "random")
    if baseline_id is not None:
        df.loc[df["config_id"] == baseline_id, "source"] = "baseline"
    keys = list(dict.fromkeys(k for c in configs for k in c))
    for m in METRICS:
        if m not in df:
            df[m] = math.nan
    for k in keys:  # a key a configuration did not set takes the base value
        df[k] = df[k].where(df[k].notna(), getattr(base_hyper, _key(k)))
    ok = df["status"] == "ok"
    df["pareto"] = pareto_front(np.where(ok, df["convergence_time"], np.nan),
                                np.where(ok, df["fluctuation"], np.nan))
    cols = ["config_id", "source", *keys, *METRICS, "n_segments", "pareto", "status",
            "error", "runtime_s", "theta_final"]
    df = df[[c for c in cols if c in df.columns]]
    df.attrs.update({"reference": source, "keys": keys, "base_hyper": base_hyper.as_dict(),
                     "task": task.kind, "param_names": list(task.param_names)})
    return df


# --------------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------------


def sweep_units(columns: Sequence[str]) -> dict[str, str]:
    """The unit of each column of sweep.csv/parquet (as in compare.html's heads)."""
    from dsreplay.outputs.compare_report import KEY_UNITS, METRIC_INFO

    out = {}
    for c in columns:
        if c in METRIC_INFO:
            out[c] = METRIC_INFO[c][1]
        elif c.startswith(("adaptation.", "hyper.")):
            out[c] = KEY_UNITS.get(c.rsplit(".", maxsplit=1)[-1], "")
        elif c.startswith("theta_final."):
            out[c] = "task units (results.json task.params)"
        elif c == "runtime_s":
            out[c] = "s"
        elif c == "converged_fraction":
            out[c] = "1"
    return out


def _write_sweep_parquet(flat: pd.DataFrame, path: Path) -> None:
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(flat, preserve_index=False)
    meta = {**(table.schema.metadata or {}),
            b"dsreplay.units": json.dumps(sweep_units(list(flat.columns))).encode()}
    pq.write_table(table.replace_schema_metadata(meta), str(path))


def write_sweep_outputs(df: pd.DataFrame, out_dir: str | Path,
                        axes: tuple[str, str] | None = None) -> dict[str, Path]:
    """``sweep.parquet``, ``sweep.csv`` and ``compare.html`` in ``out_dir`` (atomically).

    ``axes``: the two grid keys of the heatmaps (default: the first two swept keys).
    """
    from dsreplay.outputs.atomic import write_atomic, write_text_atomic
    from dsreplay.outputs.compare_report import sweep_report_html

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    flat = df.copy()
    if "theta_final" in flat:  # one column per parameter (theta_final.<name>)
        names = list(df.attrs.get("param_names") or [])
        vals = [None if v is None or (isinstance(v, float) and math.isnan(v)) else list(v)
                for v in flat.pop("theta_final")]
        width = max([len(names), *(len(v) for v in vals if v is not None)])
        names += [f"p{j}" for j in range(len(names), width)]
        for j, n in enumerate(names):
            flat[f"theta_final.{n}"] = [v[j] if v is not None and j < len(v) else math.nan
                                        for v in vals]
    flat.attrs = {}
    return {
        "parquet": write_atomic(out / "sweep.parquet", lambda p: _write_sweep_parquet(flat, p)),
        "csv": write_atomic(out / "sweep.csv", lambda p: flat.to_csv(p, index=False)),
        "html": write_text_atomic(out / "compare.html", sweep_report_html(df, axes)),
    }


def write_fleet_outputs(summaries: Sequence[Mapping[str, Any]], out_dir: str | Path
                        ) -> dict[str, Path]:
    """The dataset table of a fleet (:func:`dsreplay.fitting.fleet.dataset_rows`: one row per
    segment) as ``dataset.parquet`` and ``dataset.csv``, and ``compare.html`` comparing the
    logs that were fitted, in ``out_dir`` (atomically)."""
    from dsreplay.fitting.fleet import dataset_rows
    from dsreplay.outputs.atomic import write_atomic
    from dsreplay.outputs.compare_report import write_comparison_report

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = pd.DataFrame(dataset_rows([dict(s) for s in summaries]))
    paths = {
        "parquet": write_atomic(out / "dataset.parquet",
                                lambda p: table.to_parquet(p, index=False)),
        "csv": write_atomic(out / "dataset.csv", lambda p: table.to_csv(p, index=False)),
    }
    ok = [s for s in summaries if s.get("status") == "ok" and s.get("results")]
    if ok:
        paths["html"] = write_comparison_report(
            [s["results"] for s in ok], out / "compare.html",
            labels=[Path(str(s.get("out"))).name for s in ok])
    return paths
