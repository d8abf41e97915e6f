"""``fit``: a log in, the replay, its analysis and the results dictionary out."""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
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
from dsreplay.errors import ConfigError
from dsreplay.fitting.config import FitConfig, resolve
from dsreplay.streams.series import Streams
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
    """Errors of ``theta`` against the truth: ellipse metrics for polishing, else per target."""
    if task.settings.get("ds") == "polishing":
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
                seg["error_vs_truth"] = {
                    "truth_segment": [ts["t_start"], ts["t_end"]],
                    "theta_end": truth_errors(task, rep.theta_end, star, cols),
                    "theta_star": (truth_errors(task, rep.estimate.theta_star, star, cols)
                                   if rep.estimate is not None else None),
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
        "segments": segments,
        "config": fr_config.as_dict(),
        "provenance": {"command": command or [], "versions": package_versions()},
    }
    if truth is not None:
        out["ground_truth"] = truth
    return out


def fit_streams(streams: Streams, config: FitConfig, *, load_info: dict[str, Any] | None = None,
                truth: dict[str, Any] | None = None, command: list[str] | None = None,
                progress: Progress | None = None, load_report: Any = None,
                embedded: Mapping[str, Any] | None = None) -> FitResult:
    """Velocity, replay and analysis over streams already loaded.

    ``embedded``: the config the log embeds, to warn about hyper-parameters far from it."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if progress:
        progress("velocity", 0.0)
    streams = fill_velocity(streams, config.velocity)
    filtered = streams.extras.get("velocity_filtered")
    if filtered is not None and streams.info.get("velocity_estimation", {}).get(
            "source") == "measured":
        streams = replace(streams, velocity=np.asarray(filtered, dtype=np.float64))
    timings["velocity"] = time.perf_counter() - t0
    task = config.build_task(tuple(streams.axes))
    if tuple(streams.axes) != task.axes:
        raise ConfigError("streams.axes", f"the streams use {list(streams.axes)}, the task "
                          f"{list(task.axes)}")
    if progress:
        progress("replay", 0.3)
    t0 = time.perf_counter()
    result = replay(task, streams, config.hyper, task.parameters)
    timings["replay"] = time.perf_counter() - t0
    if progress:
        progress("analysis", 0.6)
    t0 = time.perf_counter()
    analysis = analyze(task, streams, result, config.analysis)
    timings["analysis"] = time.perf_counter() - t0
    results = build_results(config, task, streams, result, analysis, load_info or {}, truth,
                            command)
    results["timing_s"] = timings
    results["warnings"] = [*streams.info.get("warnings", []), *diagnose(
        task, streams, analysis, config.hyper, embedded=embedded,
        bias_key="streams.wrench_bias" if hasattr(config.streams, "wrench_bias") else None)]
    if progress:
        progress("done", 1.0)
    return FitResult(config, task, streams, result, analysis, results, load_report, truth,
                     timings)


def fit(path: str | Path, *, config_layers: Iterable[Mapping[str, Any]] = (),
        task: str | None = None, sets: Mapping[str, Any] | None = None,
        command: list[str] | None = None, progress: Progress | None = None) -> FitResult:
    """Load the log at ``path``, resolve the configuration, replay and analyse."""
    from dsreplay.streams.load import StreamConfig, load_streams, peek_metadata

    meta = peek_metadata(path)
    embedded = _record_json(meta, CONFIG_RECORD) or {}
    truth = _record_json(meta, TRUTH_RECORD)
    cfg = resolve([embedded, *config_layers], task, sets)
    if cfg.task_section.get("mode", "online") != "online":  # [task] mode = "demonstration"
        from dsreplay.fitting.demonstration import fit_demonstrations

        return fit_demonstrations([path], config_layers=config_layers, task=task, sets=sets,
                                  command=command, progress=progress, demonstration=False)
    s = cfg.streams
    extras = {k: v for k, v in (("theta", s.theta), ("mode", s.mode), ("xdot_d", s.xdot_d))
              if v}
    if not extras and embedded:
        extras = {"theta": "/dsreplay/theta", "mode": "/dsreplay/mode",
                  "xdot_d": "/dsreplay/xdot_d"}
    t0 = time.perf_counter()
    if progress:
        progress("reading", 0.0)
    stream_cfg = StreamConfig(pose=s.pose, twist=s.twist, wrench=s.wrench,
                              axes=tuple(s.axes or ("x", "y")), time_source=s.time_source,
                              child_frame=s.child_frame, pose_field=s.pose_field,
                              twist_field=s.twist_field, wrench_field=s.wrench_field,
                              extras=extras)
    streams, report = load_streams(path, stream_cfg)
    read_s = time.perf_counter() - t0
    load_info = report.to_dict()
    load_info.pop("metadata", None)  # config and truth are reported on their own
    fr = fit_streams(streams, cfg, load_info=load_info, truth=truth, command=command,
                     progress=progress, load_report=report, embedded=embedded)
    fr.timings["read"] = read_s
    fr.results["timing_s"] = fr.timings
    return fr
