"""Simulated streams to a log file: the topics a robot records, plus truth and config.

Topics (ROS 2 types): ``/lwr/ee_pose`` PoseStamped, ``/lwr/ee_twist`` TwistStamped,
``/lwr/ft_sensor`` WrenchStamped, ``/dsreplay/xdot_d`` TwistStamped (the DS's desired
velocity), ``/dsreplay/theta`` Float64MultiArray (the robot's online Theta(t)),
``/dsreplay/mode`` Int32 (the active DS). Metadata records ``dsreplay.ground_truth`` and
``dsreplay.config`` (JSON under the key ``json``) make ``dsreplay fit LOG`` need no config.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.ds.base import Task
from dsreplay.streams.series import Streams
from dsreplay.writers import TopicData, write_log
from dsreplay.writers.log import LogFormat

POSE_TOPIC = "/lwr/ee_pose"
TWIST_TOPIC = "/lwr/ee_twist"
WRENCH_TOPIC = "/lwr/ft_sensor"
THETA_TOPIC = "/dsreplay/theta"
MODE_TOPIC = "/dsreplay/mode"
XDOT_D_TOPIC = "/dsreplay/xdot_d"


def embedded_config(task: Task, hyper: Hyperparameters) -> dict[str, Any]:
    """The config a fit of this log should use: the robot's own task and law."""
    constants = task.modes[0].ds.constants()
    if task.kind == "pickplace":
        constants = {**constants, "switch_radius": task.switch_radius}
    return {
        "streams": {"pose": POSE_TOPIC, "twist": TWIST_TOPIC, "wrench": WRENCH_TOPIC,
                    "axes": list(task.axes), "theta": THETA_TOPIC, "mode": MODE_TOPIC,
                    "xdot_d": XDOT_D_TOPIC},
        "task": {"kind": task.kind, "ds": constants, "params": task.parameters.as_dict()},
        "adaptation": hyper.as_dict(),
    }


def write_streams_log(path: str | Path, task: Task, hyper: Hyperparameters, streams: Streams,
                      truth: dict[str, Any], *, format: LogFormat = "mcap",
                      t0: float = 1_700_000_000.0, frame_id: str = "lwr_base") -> Path:
    """Write simulated ``streams`` (with extras ``theta`` and ``mode``) to ``path``."""
    t = streams.t - streams.t[0] + t0
    axis = streams.axis_index
    topics = [
        TopicData(POSE_TOPIC, "geometry_msgs/msg/PoseStamped", t,
                  {"position": streams.position,
                   **({"orientation": streams.orientation}
                      if streams.orientation is not None else {})}, frame_id),
        TopicData(WRENCH_TOPIC, "geometry_msgs/msg/WrenchStamped", t,
                  {"force": streams.wrench[:, :3], "torque": np.nan_to_num(streams.wrench[:, 3:])},
                  frame_id),
    ]
    if streams.velocity is not None:
        topics.append(TopicData(TWIST_TOPIC, "geometry_msgs/msg/TwistStamped", t,
                                {"linear": streams.velocity}, frame_id))
    theta = streams.extras.get("theta")
    mode = streams.extras.get("mode")
    if theta is not None:
        topics.append(TopicData(THETA_TOPIC, "std_msgs/msg/Float64MultiArray", t,
                                {"data": np.asarray(theta, dtype=np.float64),
                                 "label": ",".join(task.param_names)}))
        modes = (np.asarray(mode, dtype=np.int64) if mode is not None
                 else np.zeros(t.size, dtype=np.int64))
        xd = np.zeros((t.size, 3))
        xd[:, axis] = task.velocity_modes(streams.x, np.asarray(theta), modes)
        topics.append(TopicData(XDOT_D_TOPIC, "geometry_msgs/msg/TwistStamped", t,
                                {"linear": xd}, frame_id))
    if mode is not None:
        topics.append(TopicData(MODE_TOPIC, "std_msgs/msg/Int32", t,
                                {"data": np.asarray(mode, dtype=np.int64)}))
    metadata = {
        "dsreplay.ground_truth": {"json": json.dumps(truth)},
        "dsreplay.config": {"json": json.dumps(embedded_config(task, hyper))},
    }
    return write_log(path, topics, format=format, metadata=metadata)
