"""Physics simulator behind ``dsreplay simulate``: robosuite/MuJoCo, KUKA LWR 4+, a human.

robosuite builds the world (a table, the arm -- the KUKA LWR 4+ of the paper by default, any
single-arm robosuite robot otherwise -- and a polishing tool with a 6-axis F/T sensor); dsreplay
then steps MuJoCo directly at 500 Hz with the DS-based impedance controller of Eq. 2, a
simulated human that pushes toward their intended DS f(x; Theta*) (Eq. 8) and the online
adaptation law (Eqs. 4-7) in the loop::

    from dsreplay.sim.physics import SimConfig, simulate, write_sim_log

    result = simulate(SimConfig(task="polishing", duration=60.0), progress=print)
    write_sim_log(result, "polish.mcap")          # or format="ros1" / "ros2-sqlite3" / ...

The log carries the robot's topics (``/lwr/ee_pose``, ``/lwr/ee_twist``, ``/lwr/ft_sensor``,
``/lwr/joint_states``, ``/dsreplay/xdot_d``, ``/dsreplay/theta``, ``/dsreplay/mode``) and two
metadata records, ``dsreplay.ground_truth`` and ``dsreplay.config``.
"""

from dsreplay.sim.physics.config import (
    SimConfig,
    default_gains,
    default_human,
    default_hyper,
    default_parameters,
)
from dsreplay.sim.physics.controller import ControllerGains
from dsreplay.sim.physics.human import HumanConfig, Interaction, interactions
from dsreplay.sim.physics.log import write_sim_log
from dsreplay.sim.physics.loop import SimResult, simulate
from dsreplay.sim.physics.sensor import SensorConfig
from dsreplay.sim.physics.world import available_robots, resolve_robot

__all__ = [
    "ControllerGains",
    "HumanConfig",
    "Interaction",
    "SensorConfig",
    "SimConfig",
    "SimResult",
    "available_robots",
    "default_gains",
    "default_human",
    "default_hyper",
    "default_parameters",
    "interactions",
    "resolve_robot",
    "simulate",
    "write_sim_log",
]
