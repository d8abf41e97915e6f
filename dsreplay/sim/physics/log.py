"""``write_sim_log``: a :class:`SimResult` as a robot log (MCAP, ROS 2 bag or ROS 1 bag).

Topics (all stamped in ``base_link`` unless noted, one message per logged sample):

========================  =================================  ===================================
topic                     type                               content
========================  =================================  ===================================
``/lwr/ee_pose``          geometry_msgs/msg/PoseStamped      TCP pose x_r (forward kinematics)
``/lwr/ee_twist``         geometry_msgs/msg/TwistStamped     TCP twist xdot_r (J qdot + noise)
``/lwr/ft_sensor``        geometry_msgs/msg/WrenchStamped    F/T reading F_ext (frame_id: the
                                                             sensor's or ``base_link``)
``/lwr/joint_states``     sensor_msgs/msg/JointState         q, qdot, commanded torque
``/dsreplay/xdot_d``      geometry_msgs/msg/TwistStamped     xdot_d = f(x_r; Theta(t)) (Eq. 3)
``/dsreplay/theta``       std_msgs/msg/Float64MultiArray     the robot's online Theta(t); the
                                                             layout label lists param names
``/dsreplay/mode``        std_msgs/msg/Int32                 active DS (index in task.modes)
========================  =================================  ===================================

Metadata records (JSON under the key ``"json"``): ``dsreplay.config`` -- the sections
``streams``, ``task`` and ``adaptation`` of a ``dsreplay fit`` config, so that ``dsreplay fit
LOG`` needs no config -- and ``dsreplay.ground_truth`` -- Theta* per interval (times in
seconds from the first sample), the human model, noise, seed, robot and the whole simulator
configuration (``"sim"``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from dsreplay.sim.physics.loop import SimResult
from dsreplay.writers import LogFormat, TopicData, write_log

POSE_TOPIC = "/lwr/ee_pose"
TWIST_TOPIC = "/lwr/ee_twist"
WRENCH_TOPIC = "/lwr/ft_sensor"
JOINTS_TOPIC = "/lwr/joint_states"
XDOT_D_TOPIC = "/dsreplay/xdot_d"
THETA_TOPIC = "/dsreplay/theta"
MODE_TOPIC = "/dsreplay/mode"
BASE_FRAME = "base_link"

CONFIG_RECORD = "dsreplay.config"
TRUTH_RECORD = "dsreplay.ground_truth"

#: Default stamp of the first sample [s since the epoch] (a plausible recording date; any
#: value >= 0 works, ROS 1 needs < 2^32).
DEFAULT_START = 1_700_000_000.0


def _finite(x: Any) -> Any:
    """JSON-safe: +-inf bounds become None."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def fit_config(result: SimResult) -> dict[str, Any]:
    """The ``dsreplay.config`` record: what ``dsreplay fit`` needs to replay this log."""
    cfg = result.config
    params = {name: {k: v for k, v in spec.items()
                     if not (isinstance(v, float) and not math.isfinite(v))}
              for name, spec in result.params.as_dict().items()}
    constants = dict(result.task.modes[0].ds.constants())
    if result.task.switching == "attractor":
        constants["switch_radius"] = result.task.switch_radius
    constants.update({k: float(v) for k, v in cfg.constants.items()})
    task: dict[str, Any] = {"kind": cfg.task, "ds": constants, "params": params}
    return _finite({  # type: ignore[no-any-return]
        "streams": {
            "pose": POSE_TOPIC, "twist": TWIST_TOPIC, "wrench": WRENCH_TOPIC,
            "axes": list(result.task.axes), "theta": THETA_TOPIC, "mode": MODE_TOPIC,
            "xdot_d": XDOT_D_TOPIC,
        },
        "task": task,
        "adaptation": result.hyper.as_dict(),
    })


def metadata(result: SimResult) -> dict[str, dict[str, str]]:
    """Both metadata records, JSON-encoded."""
    truth = dict(result.truth)
    truth["sim"] = result.config.to_dict()
    return {
        CONFIG_RECORD: {"json": json.dumps(fit_config(result), sort_keys=True)},
        TRUTH_RECORD: {"json": json.dumps(_finite(truth), sort_keys=True)},
    }


def topics(result: SimResult, start_time: float = DEFAULT_START) -> list[TopicData]:
    """The robot's topics as :class:`~dsreplay.writers.TopicData`."""
    t = np.asarray(result.t, dtype=np.float64) + float(start_time)
    n = t.shape[0]
    zeros = np.zeros((n, 3))
    return [
        TopicData(POSE_TOPIC, "geometry_msgs/msg/PoseStamped", t,
                  {"position": result.position, "orientation": result.orientation},
                  BASE_FRAME),
        TopicData(TWIST_TOPIC, "geometry_msgs/msg/TwistStamped", t,
                  {"linear": result.linear, "angular": result.angular}, BASE_FRAME),
        TopicData(WRENCH_TOPIC, "geometry_msgs/msg/WrenchStamped", t,
                  {"force": result.wrench[:, :3], "torque": result.wrench[:, 3:]},
                  result.wrench_frame),
        TopicData(JOINTS_TOPIC, "sensor_msgs/msg/JointState", t,
                  {"name": [f"lwr_{j}" if result.robot == "LWR4" else j
                            for j in result.joint_names],
                   "position": result.q, "velocity": result.qd, "effort": result.effort},
                  BASE_FRAME),
        TopicData(XDOT_D_TOPIC, "geometry_msgs/msg/TwistStamped", t,
                  {"linear": result.xdot_d, "angular": zeros}, BASE_FRAME),
        TopicData(THETA_TOPIC, "std_msgs/msg/Float64MultiArray", t,
                  {"data": result.theta, "label": ",".join(result.params.names)}),
        TopicData(MODE_TOPIC, "std_msgs/msg/Int32", t,
                  {"data": np.asarray(result.mode, dtype=np.int32)}),
    ]


def write_sim_log(result: SimResult, path: str | Path, format: LogFormat = "mcap", *,
                  start_time: float = DEFAULT_START) -> Path:
    """Write ``result`` as a log at ``path``; returns the path written.

    ``format``: ``"mcap"`` (one file, default), ``"ros1"`` (a .bag), ``"ros2-sqlite3"`` or
    ``"ros2-mcap"`` (ROS 2 bag folders). ``start_time`` stamps the first sample [s].
    Raises :class:`~dsreplay.readers.errors.LogWriteError` on I/O problems.
    """
    return write_log(path, topics(result, start_time), format=format,
                     metadata=metadata(result))
