"""What the simulated human really demonstrated, shared by the physics and kinematic engines.

Two rules keep a simulator's ground truth true:

- **Engage in time** (:func:`can_engage`). A human who means to correct a target of a
  switching task (pick-and-place) takes hold only while the robot still heads for that
  target, far enough from it that the robot cannot reach it (and switch to the next DS, the
  paper's post-condition ||x - xbar|| < radius with ||F_ext|| below the gate) before the
  human's force has ramped up past the gate. Once the force is above the gate it blocks the
  switch, so the human holds the robot in the mode they correct.
- **Record what happened** (:func:`expressed_parameters`). Per truth segment, the parameters
  the human expressed are those of the DS that was active while the human was engaged in that
  interval *and* the measured force was above the gate, for at least
  :data:`EXPRESSED_MIN_TIME`; for an attractor, only the target coordinates along the axes
  the human guides (a human who presses down does not demonstrate the target's height). A
  segment with nothing expressed (the gate never opened, the robot had already switched away,
  a human holding still) claims no intent to compare with.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from dsreplay.ds.base import Task

FloatArray = NDArray[np.float64]

#: Gate-on time in the interaction's DS [s] for its parameters to count as expressed.
EXPRESSED_MIN_TIME = 1.0


def can_engage(task: Task, mode: int, x: FloatArray, theta: FloatArray | None,
               lead: float) -> bool:
    """Whether a human who corrects DS ``mode`` may take hold now.

    ``x`` is the robot's position on the DS axes, ``theta`` the robot's Theta(t) and
    ``lead`` the time the human's force needs to pass the gate [s]. Tasks that do not switch
    by reaching a target: always. Attractors: only while the robot is farther from its target
    than the switch radius plus the way it covers in ``lead`` at its velocity limit.
    """
    if task.switching != "attractor" or len(task.cycle) < 2 or theta is None:
        return True
    spec = task.modes[mode]
    target = np.asarray(theta, dtype=np.float64)[list(spec.index)]
    if target.shape != np.shape(x):
        return True
    limit = float(spec.ds.constants().get("velocity_limit", np.inf))
    if not np.isfinite(limit):
        return True
    dist = float(np.linalg.norm(np.asarray(x, dtype=np.float64) - target))
    return dist > task.switch_radius + limit * lead


def guided_axes(axis_index: Sequence[int], press_direction: Sequence[float] | None,
                press: float) -> list[bool]:
    """Per DS axis: does the human's guidance act along it? (Not along the press direction.)"""
    d = np.asarray(press_direction if press_direction is not None else (0.0, 0.0, 0.0),
                   dtype=np.float64)
    n = float(np.linalg.norm(d))
    if press <= 0 or n == 0:
        return [True] * len(axis_index)
    u = d / n
    out = []
    for a in axis_index:
        e = np.zeros(3)
        e[a] = 1.0
        out.append(bool(np.linalg.norm(e - u * float(u @ e)) > 0.5))
    return out


def expressed_parameters(task: Task, t: FloatArray, gate: NDArray[np.bool_],
                         mode: NDArray[np.int64], engaged: NDArray[np.int64], index: int,
                         guided: Sequence[bool] | None = None,
                         min_time: float = EXPRESSED_MIN_TIME
                         ) -> tuple[list[str], dict[str, float]]:
    """The parameter names interaction ``index`` expressed, and its gate-on time per DS [s].

    ``t``, ``gate`` (measured ||F_ext|| above the threshold), ``mode`` (the robot's active DS)
    and ``engaged`` (the interaction the human was engaged in, -1 for none) are per sample.
    """
    if t.size < 2:
        return [], {}
    dt = float(np.median(np.diff(t)))
    mine = (engaged == index) & gate
    names: list[str] = []
    times: dict[str, float] = {}
    attractor = task.settings.get("ds") == "attractor"
    for mi, spec in enumerate(task.modes):
        seconds = float(np.count_nonzero(mine & (mode == mi))) * dt
        if seconds <= 0:
            continue
        times[spec.name] = seconds
        if seconds < min_time:
            continue
        for j, col in enumerate(spec.index):
            if attractor and guided is not None and len(spec.index) == len(guided) \
                    and not guided[j]:
                continue
            name = task.param_names[col]
            if name not in names:
                names.append(name)
    return names, times
