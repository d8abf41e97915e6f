"""Demonstration mode: fit a DS to demonstrations where nothing adapts online.

Kinesthetic teaching or recorded hand motion (the LASA handwriting demos): a person moves the
robot, or a hand, along the motion they want; the robot's DS does not adapt during the
recording. There is no force gate and no force stream is needed. Each demonstration is one
interval of samples: a contiguous recording, or, within one log, a run of samples without a
gap longer than ``analysis.merge_gap`` (seconds). Theta* is fitted per demonstration with
Eq. 8 at alpha = 1 (xdot_r = f(x; Theta*) + eta: the motion fully expresses the intent), and
once jointly over all demonstrations of all the logs given.

``dsreplay fit A B C --demonstration`` (or ``[task] mode = "demonstration"``).
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.adaptation.replay import replay
from dsreplay.analysis.analyze import analyze
from dsreplay.analysis.diagnostics import poor_fit, workspace
from dsreplay.analysis.estimate import BatchEstimate, estimate_theta_star
from dsreplay.analysis.segments import Segment
from dsreplay.ds.base import Task
from dsreplay.ds.params import format_theta
from dsreplay.errors import ConfigError, DataError
from dsreplay.fitting.config import FitConfig, merge, resolve
from dsreplay.fitting.pipeline import (
    CONFIG_RECORD,
    FitResult,
    _record_json,
    build_results,
)
from dsreplay.readers import ReadRequest, open_log
from dsreplay.streams.align import AlignInput, align
from dsreplay.streams.load import StreamConfig, load_streams, peek_metadata
from dsreplay.streams.select import AmbiguousStreamsError
from dsreplay.streams.series import Streams
from dsreplay.streams.validate import Limits, validate_streams
from dsreplay.velocity.api import fill_velocity

FloatArray = NDArray[np.float64]
Progress = Callable[[str, float], None]

MODES = ("online", "demonstration")

#: Time left between two logs when their demonstrations are put on one clock [s].
LOG_SPACING = 1.0

WRENCH_COLUMNS = ("fx", "fy", "fz", "tx", "ty", "tz")


def task_mode(config: FitConfig) -> str:
    """``[task] mode``: ``"online"`` (default: the robot adapted; force-gate segments) or
    ``"demonstration"``."""
    mode = config.task_section.get("mode", "online")
    if mode not in MODES:
        raise ConfigError("task.mode", f"must be 'online' or 'demonstration', got {mode!r}")
    return str(mode)


def split_demonstrations(t: FloatArray, max_gap: float, min_duration: float = 0.0,
                         min_samples: int = 10) -> list[Segment]:
    """Runs of samples with no gap over ``max_gap`` [s]; shorter runs are dropped."""
    t = np.asarray(t, dtype=np.float64)
    if t.size == 0:
        return []
    cuts = np.flatnonzero(np.diff(t) > max_gap) + 1
    bounds = np.concatenate([[0], cuts, [t.size]])
    out = []
    for a, b in itertools.pairwise(bounds):
        if b - a >= min_samples and t[b - 1] - t[a] >= min_duration:
            out.append(Segment(float(t[a]), float(t[b - 1])))
    return out


def _pose_only(path: Path, cfg: StreamConfig, err: AmbiguousStreamsError, limits: Limits
               ) -> tuple[Streams, dict[str, Any]]:
    """Read a log that has a pose (and maybe a twist) but no wrench stream."""
    poses = cfg.pose or (err.candidates.get("pose") or [("", "")])[0][0]
    twists = [t for t, _ in err.candidates.get("twist", [])]
    twist = cfg.twist or (twists[0] if len(twists) == 1 else None)
    if not poses:
        raise err
    if cfg.pose_frame:
        raise DataError(f"{path}: no wrench topic, and a pose composed from the tf tree "
                        "(--pose-frame) is read only together with a wrench (--wrench-topic)"
                        "; give a pose topic (--pose-topic) instead")
    with open_log(path) as log:
        reqs = [ReadRequest(poses, "pose", cfg.time_source, cfg.child_frame, cfg.pose_field)]
        if twist and cfg.use_twist:
            reqs.append(ReadRequest(twist, "twist", cfg.time_source, None, cfg.twist_field))
        series = log.read_many(reqs)
        pose = series[0]
        none = dataclasses.replace(pose, values=np.full((pose.t.size, 6), np.nan),
                                   columns=WRENCH_COLUMNS, topic="(none)", msgtype="",
                                   kind="wrench")
        streams, warnings = align(AlignInput(pose=pose, wrench=none,
                                             twist=series[1] if len(series) > 1 else None,
                                             axes=tuple(cfg.axes), log_span=log.duration))
        warnings = [w for w in warnings if not w.startswith("wrench (none)")]
        streams, checked = validate_streams(streams, limits)  # values checked on entry
        warnings += checked
        info = {**streams.info, "format": log.format, "path": str(log.path),
                "warnings": [*log.warnings, *warnings],
                "streams": {"pose": {"topic": poses, "type": pose.msgtype},
                            "twist": ({"topic": twist, "type": series[1].msgtype}
                                      if len(series) > 1 else None),
                            "wrench": None}}
        load_info = {"path": str(log.path), "format": log.format, "warnings": info["warnings"],
                     "streams": info["streams"], "duration": streams.duration,
                     "samples": streams.n}
    return dataclasses.replace(streams, info=info), load_info


def load_demonstration(path: str | Path, cfg: StreamConfig, limits: Limits | None = None
                       ) -> tuple[Streams, dict[str, Any]]:
    """The streams of one demonstration log; a log without a wrench stream is fine."""
    lim = limits or Limits()
    try:
        streams, report = load_streams(path, cfg, limits=lim)
    except AmbiguousStreamsError as err:
        if set(err.problems) != {"wrench"} or err.candidates.get("wrench"):
            raise
        return _pose_only(Path(path), cfg, err, lim)
    info = report.to_dict()
    info.pop("metadata", None)
    return streams, info


def concatenate(parts: Sequence[Streams], spacing: float) -> tuple[Streams, list[float]]:
    """Streams of several logs on one clock, each after the previous plus ``spacing`` [s];
    returns the streams and each part's time offset."""
    offsets, t, start = [], [], 0.0
    for s in parts:
        rel = s.t - s.t[0]
        offsets.append(start)
        t.append(rel + start)
        start += float(rel[-1]) + spacing
    first = parts[0]
    keys = [k for k in first.extras
            if all(k in p.extras and np.shape(p.extras[k])[1:] == np.shape(first.extras[k])[1:]
                   and np.shape(p.extras[k])[:1] == (p.n,) for p in parts)]
    vel = ([p.velocity for p in parts] if all(p.velocity is not None for p in parts)
           else None)
    orient = ([p.orientation for p in parts] if all(p.orientation is not None for p in parts)
              else None)
    info = dict(first.info)
    streams = Streams(
        t=np.concatenate(t), position=np.concatenate([p.position for p in parts]),
        wrench=np.concatenate([p.wrench for p in parts]),
        velocity=None if vel is None else np.concatenate(vel),  # type: ignore[arg-type]
        axes=first.axes, t0=first.t0,
        orientation=None if orient is None else np.concatenate(orient),  # type: ignore[arg-type]
        extras={k: np.concatenate([np.asarray(p.extras[k]) for p in parts]) for k in keys},
        info=info)
    return streams, offsets


def _slice(s: Streams, sel: NDArray[np.bool_]) -> Streams:
    """The samples ``sel`` of ``s`` as streams of their own (clock from their first)."""
    t = s.t[sel]
    n = s.n
    return Streams(
        t=t - t[0], position=s.position[sel], wrench=s.wrench[sel],
        velocity=None if s.velocity is None else s.velocity[sel], axes=s.axes,
        t0=s.t0 + float(t[0]),
        orientation=None if s.orientation is None else s.orientation[sel],
        extras={k: np.asarray(v)[sel] for k, v in s.extras.items() if np.shape(v)[:1] == (n,)},
        info=dict(s.info))


def _demo_config(cfg: FitConfig) -> FitConfig:
    """alpha = 1 and a robot that keeps Theta_0 (nothing adapted online)."""
    analysis = dataclasses.replace(cfg.analysis, alpha=1.0, robot_theta="fixed")
    return dataclasses.replace(cfg, analysis=analysis)


def _estimate_dict(names: list[str], est: BatchEstimate) -> dict[str, Any]:
    return {"theta_star": est.theta_star.tolist(),
            "theta_star_ci": [None if not np.isfinite(v) else float(v)
                              for v in est.theta_star_ci],
            "fitted": [n for n, f in zip(names, est.fitted, strict=True) if f],
            **est.as_dict()}


def fit_demonstrations(paths: Sequence[str | Path], *,
                       config_layers: Iterable[Mapping[str, Any]] = (),
                       task: str | None = None, sets: Mapping[str, Any] | None = None,
                       command: list[str] | None = None, progress: Progress | None = None,
                       demonstration: bool = True) -> FitResult:
    """Fit Theta* to each demonstration of the logs at ``paths`` and jointly to all.

    ``timings``: ``read`` (the first log's metadata, the configuration, every log loaded and
    each demonstration's velocity), ``replay``, ``analysis`` (with the joint estimate, the
    results and the warnings)."""
    t_read = time.perf_counter()
    if not paths:
        raise ConfigError("LOG", "no log given")
    files = [Path(p) for p in paths]
    embedded = _record_json(peek_metadata(paths[0]), CONFIG_RECORD) or {}
    top = merge(dict(sets or {}), {"task": {"mode": "demonstration"}}) if demonstration \
        else dict(sets or {})
    cfg = resolve([embedded, *config_layers], task, top)
    if task_mode(cfg) != "demonstration":
        raise ConfigError("--demonstration", "several logs are fitted together only as "
                          "demonstrations: add --demonstration (or [task] mode = "
                          "\"demonstration\")")
    cfg = _demo_config(cfg)
    s = cfg.streams
    stream_cfg = StreamConfig(pose=s.pose, twist=s.twist, wrench=s.wrench,
                              axes=tuple(s.axes or ("x", "y")), time_source=s.time_source,
                              child_frame=s.child_frame, pose_field=s.pose_field,
                              twist_field=s.twist_field, wrench_field=s.wrench_field,
                              extras={}, pose_frame=s.pose_frame, base_frame=s.base_frame,
                              wrench_frame=s.wrench_frame, wrench_bias=s.wrench_bias,
                              tool_mass=s.tool_mass, tool_com=s.tool_com,
                              force_threshold=cfg.hyper.force_threshold)
    timings: dict[str, float] = {}
    gap = cfg.analysis.merge_gap
    parts, owners, infos = [], [], []
    for i, path in enumerate(files):
        if progress:
            progress(f"reading {path.name}", 0.3 * i / len(files))
        streams_i, info_i = load_demonstration(path, stream_cfg, cfg.streams.limits)
        infos.append(info_i)
        rel = streams_i.t - streams_i.t[0]
        found = split_demonstrations(rel, gap, cfg.analysis.min_duration)
        if not found:
            raise DataError(f"{path}: no demonstration of at least 10 samples and "
                            f"{cfg.analysis.min_duration} s (analysis.min_duration)")
        for seg in found:  # the velocity of each demonstration on its own
            parts.append(fill_velocity(_slice(streams_i, seg.contains(rel)), cfg.velocity))
            owners.append((i, seg))
    timings["read"] = time.perf_counter() - t_read
    streams, offsets = concatenate(parts, max(LOG_SPACING, 2.0 * gap))
    filtered = streams.extras.get("velocity_filtered")
    if filtered is not None and streams.info.get("velocity_estimation", {}).get(
            "source") == "measured":
        streams = dataclasses.replace(streams, velocity=np.asarray(filtered, dtype=np.float64))
    the_task: Task = cfg.build_task(tuple(streams.axes))
    segments = [Segment(off, off + float(p.t[-1] - p.t[0]))
                for p, off in zip(parts, offsets, strict=True)]
    if progress:
        progress("replay", 0.4)
    t0 = time.perf_counter()
    quiet = dataclasses.replace(streams, wrench=np.full_like(streams.wrench, np.nan))
    result = replay(the_task, quiet, cfg.hyper, the_task.parameters)  # no gate: Theta_0
    timings["replay"] = time.perf_counter() - t0
    if progress:
        progress("analysis", 0.6)
    t0 = time.perf_counter()
    analysis = analyze(the_task, streams, result, cfg.analysis, segments=segments)
    ts = streams.t - streams.t[0]
    sel = np.zeros(streams.n, dtype=bool)
    for seg in segments:
        sel |= seg.contains(ts)
    params = the_task.parameters
    joint = estimate_theta_star(the_task, params, streams.x[sel], streams.xdot[sel],
                                np.tile(params.init, (int(sel.sum()), 1)),
                                np.zeros(int(sel.sum()), dtype=np.int64), params.init,
                                alpha=1.0, max_samples=20000)
    load_info = dict(infos[0]) if len(infos) == 1 else {
        "path": ", ".join(str(p) for p in paths), "format": infos[0].get("format"),
        "logs": infos, "warnings": [w for inf in infos for w in inf.get("warnings", [])]}
    results = build_results(cfg, the_task, streams, result, analysis, load_info, None,
                            command)
    names = list(the_task.param_names)
    demos = []
    for k, (i, seg) in enumerate(owners):
        part = parts[k]
        demo = {"index": k, "log": str(paths[i]), "t_start": seg.t_start,
                "t_end": seg.t_end, "samples": part.n,
                "start_point": part.x[0].tolist(), "end_point": part.x[-1].tolist()}
        results["segments"][k]["demonstration"] = demo
        demos.append({**demo, "theta_star": results["segments"][k]["theta_star"],
                      "theta_star_ci": results["segments"][k]["theta_star_ci"]})
    results["mode"] = "demonstration"
    results["demonstrations"] = demos
    results["joint"] = {"logs": [str(p) for p in paths], "demonstrations": len(demos),
                        **_estimate_dict(names, joint)}
    results["timing_s"] = timings
    load_warnings = [w for inf in infos for w in inf.get("warnings", [])]
    results["warnings"] = list(dict.fromkeys(
        [*load_warnings, *workspace(the_task, streams.x), *poor_fit(analysis, streams)]))
    timings["analysis"] = time.perf_counter() - t0
    if progress:
        progress("done", 1.0)
    return FitResult(cfg, the_task, streams, result, analysis, results, None, None, timings)


def summary_lines(results: Mapping[str, Any]) -> list[str]:
    """The demonstration part of ``dsreplay fit``'s summary."""
    names = results["param_names"]

    def vec(values: Sequence[float] | None, ci: Sequence[Any] | None) -> str:
        return format_theta(names, values, ci)

    lines = [f"{len(results['demonstrations'])} demonstration(s), task "
             f"{results['task']['kind']}, alpha = 1 (nothing adapted online)"]
    for d in results["demonstrations"]:
        lines.append(f"  [{d['index']}] {Path(d['log']).name} {d['t_start']:.2f}-"
                     f"{d['t_end']:.2f} s, {d['samples']} samples, ends at "
                     + ", ".join(f"{v:.4f}" for v in d["end_point"]))
        lines.append(f"      theta* {vec(d['theta_star'], d['theta_star_ci'])}")
    j = results["joint"]
    lines.append(f"joint theta* over {j['demonstrations']} demonstration(s): "
                 f"{vec(j['theta_star'], j['theta_star_ci'])} (rms residual "
                 f"{j['rms_residual']:.4g} m/s)")
    lines += [f"warning: {w}" for w in results.get("warnings", [])]
    return lines


__all__ = ["concatenate", "fit_demonstrations", "load_demonstration", "split_demonstrations",
           "summary_lines", "task_mode"]
