"""Helpers shared by the reader/writer/stream tests (a plain module, imported explicitly)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dsreplay.writers import TopicData, write_log

EXTERNAL = Path(__file__).resolve().parent.parent.parent / "shared" / "external"
HAVE_EXTERNAL = (EXTERNAL / "INVENTORY.json").exists()
needs_external = pytest.mark.skipif(not HAVE_EXTERNAL, reason="../shared/external not present")

FORMATS = ("mcap", "ros2-mcap", "ros2-sqlite3", "ros1")
T0 = 1_700_000_000.0


def inventory() -> list[dict[str, Any]]:
    """INVENTORY.json of the external files ([] when absent)."""
    if not HAVE_EXTERNAL:
        return []
    data: list[dict[str, Any]] = json.loads((EXTERNAL / "INVENTORY.json").read_text())
    return data


def log_path(tmp: Path, fmt: str, name: str = "log") -> Path:
    """Where a log of ``fmt`` goes: a file for mcap/ros1, a folder for ROS 2 bags."""
    return tmp / {"mcap": f"{name}.mcap", "ros1": f"{name}.bag"}.get(fmt, f"{name}_{fmt}")


def robot_topics(n: int = 400, rate: float = 500.0, *, seed: int = 0, t0: float = T0,
                 wrench_offset: float = 0.0003, frame: str = "base_link",
                 twist: bool = True, extras: bool = True) -> list[TopicData]:
    """A small robot log: pose, wrench, twist and the dsreplay extras, known values."""
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(n) / rate
    pos = np.column_stack([0.1 * np.sin(t - t0), 0.2 * np.cos(t - t0), 0.05 * (t - t0)])
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    out = [
        TopicData("/robot/ee_pose", "geometry_msgs/msg/PoseStamped", t,
                  {"position": pos, "orientation": q}, frame),
        TopicData("/robot/ft", "geometry_msgs/msg/WrenchStamped", t + wrench_offset,
                  {"force": rng.normal(size=(n, 3)), "torque": rng.normal(size=(n, 3))},
                  "ft_sensor"),
    ]
    if twist:
        out.append(TopicData("/robot/ee_twist", "geometry_msgs/msg/TwistStamped", t,
                             {"linear": rng.normal(size=(n, 3)),
                              "angular": rng.normal(size=(n, 3))}, frame))
    if extras:
        out += [
            TopicData("/dsreplay/theta", "std_msgs/msg/Float64MultiArray", t[::10],
                      {"data": rng.normal(size=(len(t[::10]), 3)), "label": "a,b,c"}),
            TopicData("/dsreplay/mode", "std_msgs/msg/Int32", t[::50],
                      {"data": np.arange(len(t[::50])) % 2}),
            TopicData("/dsreplay/xdot_d", "geometry_msgs/msg/TwistStamped", t,
                      {"linear": rng.normal(size=(n, 3))}, frame),
        ]
    return out


def write_robot_log(tmp: Path, fmt: str = "mcap", name: str = "log", **kw: Any) -> Path:
    """Write :func:`robot_topics` (with metadata) and return the path."""
    md = {"dsreplay.test": {"seed": str(kw.get("seed", 0)), "note": "é"}}
    return write_log(log_path(tmp, fmt, name), robot_topics(**kw), format=fmt,  # type: ignore[arg-type]
                     metadata=md)
