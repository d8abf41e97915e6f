"""``dsreplay simulate``: one entry point over the physics and the kinematic simulators."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np

from dsreplay.sim.kinematic import Interaction as KinInteraction
from dsreplay.sim.kinematic import KinematicConfig, simulate_kinematic
from dsreplay.sim.logfile import write_streams_log
from dsreplay.sim.physics import SimConfig, default_human, interactions, simulate, write_sim_log
from dsreplay.sim.presets import parse_intent, parse_intervals
from dsreplay.writers.log import LogFormat

Engine = Literal["physics", "kinematic"]


def sim_config(task: str = "polishing", duration: float = 60.0, robot: str = "LWR4",
               intent: str | None = None, intervals: str | None = None, seed: int = 0,
               adapt: bool = True, extra: dict[str, Any] | None = None) -> SimConfig:
    """A :class:`SimConfig` from the CLI's options (``--intent``, ``--interactions``, ...).

    Pick-and-place intervals alternate between the pick and the place target (the human
    engages when the robot runs that DS, as in the paper's Fig. 5).
    """
    base = SimConfig.from_dict({"task": task, "duration": duration, "robot": robot,
                                "seed": seed, "adapt": adapt, **(extra or {})})
    cfg = base.resolved()
    assert cfg.params is not None and cfg.human is not None
    t = cfg.make_task()
    human = cfg.human if intent or intervals else default_human(t, cfg.params, duration)
    if intent or intervals:
        default_star = (np.asarray(human.interactions[0].theta_star)
                        if human.interactions else cfg.params.init)
        star = parse_intent(t, intent, default_star)
        if intervals:
            spans = parse_intervals(intervals, duration)
        else:
            spans = [(it.t_start, it.t_end) for it in human.interactions] or [
                (0.1 * duration, 0.9 * duration)]
        its: tuple[Any, ...] = ()
        for i, span in enumerate(spans):
            mode = ("pick", "place")[i % 2] if t.kind == "pickplace" else None
            its += interactions([span], tuple(star), mode=mode)
        human = dataclasses.replace(human, interactions=its)
    return dataclasses.replace(cfg, human=human)


def run_simulation(cfg: SimConfig, out: str | Path, *, engine: Engine = "physics",
                   format: LogFormat = "mcap",
                   progress: Callable[[float], None] | None = None) -> Path:
    """Simulate with ``engine`` and write the log to ``out``."""
    if engine == "physics":
        result = simulate(cfg, progress=progress)
        return write_sim_log(result, out, format=format)
    cfg = cfg.resolved()
    assert cfg.params is not None and cfg.hyper is not None and cfg.human is not None
    task = cfg.make_task()
    kin = KinematicConfig(
        duration=cfg.duration, rate=cfg.log_rate, hyper=cfg.hyper, params=cfg.params,
        adapt=cfg.adapt, seed=cfg.seed,
        interactions=tuple(KinInteraction(it.t_start, it.t_end, tuple(it.theta_star),
                                          mode=it.mode) for it in cfg.human.interactions))
    log = simulate_kinematic(task, kin, progress=progress)
    return write_streams_log(out, task, cfg.hyper, log.streams, log.truth, format=format)
