"""``fit``: a log in, the replay, its analysis and the results dictionary out."""

from __future__ import annotations

import functools
import json
import platform
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from functools import lru_cache
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from dsreplay import __version__
from dsreplay.adaptation.replay import ReplayResult, replay
from dsreplay.analysis.analyze import Analysis, analyze
from dsreplay.analysis.diagnostics import diagnose
from dsreplay.ds.base import Task
from dsreplay.ds.polishing import ellipse_errors
from dsreplay.errors import ConfigError, DataError
from dsreplay.fitting.config import FitConfig, check_budget, resolve
from dsreplay.streams.series import Streams
from dsreplay.streams.validate import hold_rows, validate_streams
from dsreplay.velocity.api import fill_velocity

Progress = Callable[[str, float], None]

CONFIG_RECORD = "dsreplay.config"
TRUTH_RECORD = "dsreplay.ground_truth"


@dataclass(frozen=True)
class FitResult:
    """Everything ``dsreplay fit`` computed; ``results`` is what results.json holds."""

    config: FitConfig
    task: Task
    streams: Streams
    replay: ReplayResult
    analysis: Analysis
    results: dict[str, Any]
    load_report: Any = None
    ground_truth: dict[str, Any] | None = None
    timings: dict[str, float] = field(default_factory=dict)
    warmup: Any = None
    """The background start-up (:class:`~dsreplay.fitting.warmup.Warmup`) of ``fit(...,
    warm=True)``: join it before the outputs (pyarrow, rerun) are written."""


def _record_json(metadata: Mapping[str, Mapping[str, str]], name: str) -> dict[str, Any] | None:
    rec = metadata.get(name)
    if not rec:
        return None
    text = rec.get("json") or next(iter(rec.values()), "")
    try:
        value = json.loads(text)
    except (TypeError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def package_versions() -> dict[str, str]:
    return dict(_package_versions())


@lru_cache(maxsize=1)
def _package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "numba", "filterpy", "pandas", "pyarrow", "mcap",
                 "mcap-ros2-support", "rosbags", "rerun-sdk", "robosuite", "mujoco"):
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            continue
    return out


def truth_errors(task: Task, theta: np.ndarray, truth: np.ndarray,
                 cols: list[int]) -> dict[str, float]:
    """Errors of ``theta`` against the truth over the parameters ``cols``: ellipse metrics for
    polishing when all five are compared, else per mode (norm) and ``max_abs``."""
    if task.settings.get("ds") == "polishing" and len(cols) == len(task.param_names):
        return ellipse_errors(theta, truth)
    out: dict[str, float] = {}
    for m in task.modes:
        idx = [i for i in m.index if i in cols]
        if idx:
            out[m.name] = float(np.linalg.norm(theta[idx] - truth[idx]))
    out["max_abs"] = float(np.max(np.abs(theta[cols] - truth[cols]))) if cols else 0.0
    return out


def _match_truth(seg: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any] | None:
    best, best_overlap = None, 0.0
    for ts in truth.get("segments", []):
        overlap = min(seg["t_end"], ts["t_end"]) - max(seg["t_start"], ts["t_start"])
        if overlap > best_overlap:
            best, best_overlap = ts, overlap
    return best


def build_results(fr_config: FitConfig, task: Task, streams: Streams, result: ReplayResult,
                  analysis: Analysis, load_info: dict[str, Any],
                  truth: dict[str, Any] | None, command: list[str] | None) -> dict[str, Any]:
    names = list(task.param_names)
    segments = []
    for rep in analysis.segments:
        seg = rep.as_dict()
        if truth is not None:
            ts = _match_truth(seg, truth)
            if ts is not None:
                star = np.asarray(ts["theta_star"], dtype=np.float64)
                cols = [names.index(n) for n in rep.adapted]
                if ts.get("expressed") is not None:  # only what the human demonstrated
                    cols = [c for c in cols if names[c] in ts["expressed"]]
                seg["error_vs_truth"] = {
                    "truth_segment": [ts["t_start"], ts["t_end"]],
                    "compared": [names[c] for c in cols],
                    "theta_end": truth_errors(task, rep.theta_end, star, cols) if cols else None,
                    "theta_star": (truth_errors(task, rep.estimate.theta_star, star, cols)
                                   if rep.estimate is not None and cols else None),
                }
        segments.append(seg)
    out: dict[str, Any] = {
        "dsreplay_version": __version__,
        "input": load_info,
        "task": task.describe(),
        "param_names": names,
        "theta0": result.theta0.tolist(),
        "theta_final": result.theta_final.tolist(),
        "hyperparameters": result.hyper.as_dict(),
        "replay": {"updates": int(result.t.size), "adapting_updates": int(result.gate.sum()),
                   "engine": result.engine, "robot_theta": analysis.robot_theta_source},
        "velocity": streams.info.get("velocity_estimation", {}),
        "streams": {"rejected": streams.info.get("rejected", {})},
        "segments": segments,
        "config": fr_config.as_dict(),
        "provenance": {"command": command or [], "versions": package_versions()},
    }
    if truth is not None:
        out["ground_truth"] = truth
    return out


def _guard_inputs(streams: Streams, config: FitConfig, load_info: dict[str, Any] | None,
                  truth: dict[str, Any] | None) -> tuple[Streams, dict[str, Any] | None]:
    """Streams validated (if not yet), a logged mode the task does not have dropped, and
    ground truth of the wrong shape ignored; each with a warning in the load warnings."""
    warns: list[str] = []
    if "rejected" not in streams.info:
        streams, warns = validate_streams(streams, config.streams.limits)
    task = config.build_task(tuple(streams.axes))
    check_budget(config.hyper, streams.duration, len(task.param_names), len(streams.axes))
    n_modes = len(task.modes)
    mode = streams.extras.get("mode")
    if mode is not None:
        m = np.asarray(mode)
        if (m.dtype.kind not in "fiu" or m.shape != (streams.n,) or not np.isfinite(m).all()
                or np.any(m != np.round(m)) or m.min() < 0 or m.max() >= n_modes):
            warns.append(f"the logged mode is not an integer in 0..{n_modes - 1} at every "
                         "sample; not used (modes from the replay)")
            streams = replace(streams, extras={k: v for k, v in streams.extras.items()
                                               if k != "mode"})
    streams = _guard_theta(streams, task, limits=config.streams.limits, warns=warns)
    if truth is not None and not _truth_ok(truth, len(config.build_task(
            tuple(streams.axes)).param_names)):
        warns.append("the log's ground truth (dsreplay.ground_truth) is malformed; ignored")
        truth = None
    if warns:
        info_w = [*streams.info.get("warnings", []), *warns]
        streams = replace(streams, info={**streams.info, "warnings": info_w})
        if load_info is not None:
            load_info["warnings"] = [*load_info.get("warnings", []), *warns]
    return streams, truth


def _guard_theta(streams: Streams, task: Task, *, limits: Any, warns: list[str]) -> Streams:
    """The logged Theta(t) where the task's DS is finite: rows that make f(x; Theta)
    non-finite or absurd (a semi-axis flipped to 1e-313) are held over, or the extra is
    dropped (Theta_r then comes from the replay)."""
    theta = streams.extras.get("theta")
    if theta is None or np.shape(theta) != (streams.n, task.p):
        return streams
    th = np.asarray(theta, dtype=np.float64)
    bad = np.zeros(streams.n, dtype=bool)
    with np.errstate(all="ignore"):
        for i in range(len(task.modes)):
            f = np.asarray(task.velocity(streams.x, th, i), dtype=np.float64)
            bad |= ~np.isfinite(f).all(axis=1) | (np.abs(f) > 1e3).any(axis=1)
    if not bad.any():
        return streams
    extras = dict(streams.extras)
    if bad.all() or bad.sum() > limits.fill * streams.n:
        del extras["theta"]
        warns.append(f"the logged Theta(t) makes the task's DS non-finite at {int(bad.sum())} "
                     f"of {streams.n} samples; not used (Theta_r from the replay)")
    else:
        extras["theta"] = hold_rows(th, bad)
        warns.append(f"the logged Theta(t) makes the task's DS non-finite at {int(bad.sum())} "
                     "samples; the previous value is held there")
    return replace(streams, extras=extras)


def _truth_ok(truth: Any, p: int) -> bool:
    def num(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)

    segs = truth.get("segments", []) if isinstance(truth, dict) else None
    return isinstance(segs, list) and all(
        isinstance(ts, dict) and num(ts.get("t_start")) and num(ts.get("t_end"))
        and isinstance(ts.get("theta_star"), list) and len(ts["theta_star"]) == p
        and all(num(v) for v in ts["theta_star"]) for ts in segs)


def fit_streams(streams: Streams, config: FitConfig, *, load_info: dict[str, Any] | None = None,
                truth: dict[str, Any] | None = None, command: list[str] | None = None,
                progress: Progress | None = None, load_report: Any = None,
                embedded: Mapping[str, Any] | None = None, warmup: Any = None) -> FitResult:
    """Velocity, replay and analysis over streams already loaded.

    ``embedded``: the config the log embeds, to warn about hyper-parameters far from it.
    ``warmup``: a :class:`~dsreplay.fitting.warmup.Warmup` preparing the stages' imports;
    each stage waits for its own. ``timings`` (results' ``timing_s``): ``prepare`` (the
    streams validated), ``velocity``, ``replay``, ``analysis`` (with the diagnostics and the
    results dictionary), each with the imports it waited for."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    streams, truth = _guard_inputs(streams, config, load_info, truth)  # H6
    timings["prepare"] = time.perf_counter() - t0
    if progress:
        progress("velocity", 0.0)
    t0 = time.perf_counter()
    if warmup is not None:
        warmup.ready("velocity")
    streams = fill_velocity(streams, config.velocity)
    filtered = streams.extras.get("velocity_filtered")
    if filtered is not None and streams.info.get("velocity_estimation", {}).get(
            "source") == "measured":
        streams = replace(streams, velocity=np.asarray(filtered, dtype=np.float64))
    timings["velocity"] = time.perf_counter() - t0
    if streams.velocity is None or not np.isfinite(streams.velocity).all():  # H6: guard
        raise DataError("the velocity estimate is not finite (the filter diverged); try "
                        "velocity.method = \"filter\" or a larger velocity.measurement_std")
    task = config.build_task(tuple(streams.axes))
    if tuple(streams.axes) != task.axes:
        raise ConfigError("streams.axes", f"the streams use {list(streams.axes)}, the task "
                          f"{list(task.axes)}")
    if progress:
        progress("replay", 0.3)
    t0 = time.perf_counter()
    if warmup is not None:
        warmup.ready("replay")
    result = replay(task, streams, config.hyper, task.parameters)
    timings["replay"] = time.perf_counter() - t0
    if progress:
        progress("analysis", 0.6)
    t0 = time.perf_counter()
    if warmup is not None:
        warmup.before_analysis(streams.n)
    analysis = analyze(task, streams, result, config.analysis)
    results = build_results(config, task, streams, result, analysis, load_info or {}, truth,
                            command)
    results["timing_s"] = timings
    loaded = list(streams.info.get("warnings", []))
    results["warnings"] = [*loaded, *diagnose(
        task, streams, analysis, config.hyper, embedded=embedded, existing=loaded,
        bias_key="streams.wrench_bias" if hasattr(config.streams, "wrench_bias") else None)]
    timings["analysis"] = time.perf_counter() - t0
    if progress:
        progress("done", 1.0)
    return FitResult(config, task, streams, result, analysis, results, load_report, truth,
                     timings, warmup)


@dataclass
class _Opened:
    """A log opened once by :func:`fit`, its sha256 computed in a thread meanwhile (H7)."""

    log: Any
    digest: Any

    def load(self, config: Any, *, limits: Any = None) -> tuple[Streams, Any]:
        from dsreplay.streams.load import prepare_streams, read_streams

        try:  # load_log's two stages, the digest awaited only once the streams are ready
            read = read_streams(self.log, config)
            streams, report = prepare_streams(self.log, config, read, limits=limits)
            return streams, replace(report, sha256=self.digest.result())
        finally:
            self.log.close()


def _open_once(path: str | Path) -> _Opened:
    from concurrent.futures import ThreadPoolExecutor

    from dsreplay.readers import open_log
    from dsreplay.streams.load import sha256_of

    pool = ThreadPoolExecutor(1)  # hashlib releases the GIL: hashing overlaps the reading
    digest = pool.submit(sha256_of, path)
    pool.shutdown(wait=False)
    return _Opened(open_log(path), digest)



def stream_config(cfg: Any, embedded: Mapping[str, Any] | None) -> Any:
    """The :class:`~dsreplay.streams.load.StreamConfig` a fit loads with, from the resolved
    ``cfg``; a log that embeds dsreplay's configuration has its Θ/mode/ẋ_d topics read too."""
    from dsreplay.streams.load import StreamConfig

    s = cfg.streams
    extras = {k: v for k, v in (("theta", s.theta), ("mode", s.mode), ("xdot_d", s.xdot_d))
              if v}
    if not extras and embedded:
        extras = {"theta": "/dsreplay/theta", "mode": "/dsreplay/mode",
                  "xdot_d": "/dsreplay/xdot_d"}
    return StreamConfig(pose=s.pose, twist=s.twist, wrench=s.wrench,
                        axes=tuple(s.axes or ("x", "y")), time_source=s.time_source,
                        child_frame=s.child_frame, pose_field=s.pose_field,
                        twist_field=s.twist_field, wrench_field=s.wrench_field,
                        extras=extras, pose_frame=s.pose_frame, base_frame=s.base_frame,
                        wrench_frame=s.wrench_frame, wrench_bias=s.wrench_bias,
                        tool_mass=s.tool_mass, tool_com=s.tool_com,
                        force_threshold=cfg.hyper.force_threshold)


def fit(path: str | Path, *, config_layers: Iterable[Mapping[str, Any]] = (),
        task: str | None = None, sets: Mapping[str, Any] | None = None,
        command: list[str] | None = None, progress: Progress | None = None,
        warm: bool = False, views: bool = True) -> FitResult:
    """Load the log at ``path``, resolve the configuration, replay and analyse.

    ``warm``: prepare the later stages' imports in a background thread while the log is read
    (:mod:`dsreplay.fitting.warmup`; ``views``: rerun's too); the result's ``warmup`` is to be
    joined before the outputs. ``timings["read"]`` covers opening the log, its embedded
    configuration resolved and the streams loaded."""
    t0 = time.perf_counter()  # read: with the stream stage's imports (numba, its kernels)
    read_step = None
    if warm:  # numba and the stream stage's kernels, beside the open and the read
        from dsreplay.fitting.warmup import start_read_step

        read_step = start_read_step()
    opened = _open_once(path)  # H7: one open for the metadata and the streams
    meta = opened.log.metadata
    embedded = _record_json(meta, CONFIG_RECORD) or {}
    truth = _record_json(meta, TRUTH_RECORD)
    cfg = resolve([embedded, *config_layers], task, sets)
    if cfg.task_section.get("mode", "online") != "online":  # [task] mode = "demonstration"
        from dsreplay.fitting.demonstration import fit_demonstrations

        return fit_demonstrations([path], config_layers=config_layers, task=task, sets=sets,
                                  command=command, progress=progress, demonstration=False)
    s = cfg.streams
    if progress:
        progress("reading", 0.0)
    warmup = None
    if warm:
        from dsreplay.fitting.warmup import AFTER_READ, Warmup, logs_a_twist

        warmup = Warmup(cfg, functools.partial(cfg.build_task, tuple(s.axes or ("x", "y"))),
                        views=views, after_read=opened.log.message_count >= AFTER_READ,
                        measured=bool(s.twist) or logs_a_twist(opened.log),
                        read_step=read_step)
    stream_cfg = stream_config(cfg, embedded)
    try:
        streams, report = opened.load(stream_cfg, limits=cfg.streams.limits)
        if warmup is not None:
            warmup.read_done()
        load_info = report.to_dict()
        load_info.pop("metadata", None)  # config and truth are reported on their own
        read_s = time.perf_counter() - t0
        fr = fit_streams(streams, cfg, load_info=load_info, truth=truth, command=command,
                         progress=progress, load_report=report, embedded=embedded,
                         warmup=warmup)
    except BaseException:
        if warmup is not None:  # no thread left importing while the error is reported
            warmup.cancel()
        raise
    timings = {"read": read_s, **{k: v for k, v in fr.timings.items() if k != "read"}}
    fr.timings.clear()
    fr.timings.update(timings)
    fr.results["timing_s"] = fr.timings
    return fr
