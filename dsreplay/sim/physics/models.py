"""robosuite models of the simulated world: the KUKA LWR 4+, the polishing tool, the table env.

Importing this module imports robosuite (quietly) and registers, through robosuite's own
registries:

* ``LWR4`` -- a :class:`~robosuite.models.robots.ManipulatorModel` built from
  ``assets/lwr4plus/robot.xml`` (published LWR 4+ kinematics, literature masses, capsule
  inertias), registered as a fixed-base robot (``ROBOT_CLASS_MAPPING``) so that any robosuite
  environment accepts ``robots="LWR4"``;
* ``DsreplayPolishingTool`` -- a gripper model with a 6-axis F/T sensor and a compliant pad;
* ``DsreplayTable`` -- a manipulation environment: a table and one arm whose base sits at a
  chosen world pose. dsreplay only lets robosuite build this world; it then steps MuJoCo
  directly (see :mod:`dsreplay.sim.physics.world`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from dsreplay.sim.physics._quiet import import_robosuite

import_robosuite()

from robosuite.environments.manipulation.manipulation_env import (  # noqa: E402
    ManipulationEnv,
)
from robosuite.models.arenas import TableArena  # noqa: E402
from robosuite.models.grippers import register_gripper  # noqa: E402
from robosuite.models.grippers.gripper_model import GripperModel  # noqa: E402
from robosuite.models.robots.manipulators.manipulator_model import (  # noqa: E402
    ManipulatorModel,
)
from robosuite.models.tasks import ManipulationTask  # noqa: E402
from robosuite.robots import register_robot_class  # noqa: E402

ASSETS = Path(__file__).resolve().parent / "assets"

TOOL_NAME = "DsreplayPolishingTool"
LWR_NAME = "LWR4"

#: A comfortable LWR 4+ posture with the tool pointing down at x ~ -0.5 m of the base frame
#: (q2 > 0 leans towards -x with the KUKA axis signs). The simulator refines it by IK.
LWR_INIT_QPOS = np.array([0.0, 0.75, 0.0, -1.55, 0.0, 0.85, 0.0])


@register_robot_class("FixedBaseRobot")
class LWR4(ManipulatorModel):  # type: ignore[misc]
    """KUKA LWR 4+: 7 revolute joints, 0.31/0.40/0.39/0.078 m, torque-controlled (Sec. III)."""

    arms: ClassVar[list[str]] = ["right"]

    def __init__(self, idn: int | str = 0) -> None:
        super().__init__(str(ASSETS / "lwr4plus" / "robot.xml"), idn=idn)

    @property
    def default_base(self) -> str:
        return "NullMount"

    @property
    def default_gripper(self) -> dict[str, str]:
        return {"right": TOOL_NAME}

    @property
    def default_controller_config(self) -> dict[str, str]:
        return {"right": "default_iiwa"}

    @property
    def init_qpos(self) -> NDArray[np.float64]:
        return LWR_INIT_QPOS.copy()

    @property
    def base_xpos_offset(self) -> dict[str, Any]:
        return {
            "bins": (-0.5, -0.1, 0),
            "empty": (-0.6, 0, 0),
            "table": lambda table_length: (-0.16 - table_length / 2, 0, 0),
        }

    @property
    def top_offset(self) -> NDArray[np.float64]:
        return np.array((0.0, 0.0, 1.0))

    @property
    def _horizontal_radius(self) -> float:
        return 0.5

    @property
    def arm_type(self) -> str:
        return "single"


@register_gripper
class DsreplayPolishingTool(GripperModel):  # type: ignore[misc]
    """Polishing tool: F/T sensor at the flange, rod, sprung spherical pad (no actuators)."""

    def __init__(self, idn: int | str = 0) -> None:
        super().__init__(str(ASSETS / "tools" / "polishing_tool.xml"), idn=idn)

    def format_action(self, action: Any) -> Any:
        return action

    @property
    def init_qpos(self) -> NDArray[np.float64]:
        return np.zeros(1)  # the pad's slide joint, uncompressed

    @property
    def _important_geoms(self) -> dict[str, list[str]]:
        return {"left_finger": [], "right_finger": [], "left_fingerpad": [],
                "right_fingerpad": [], "pad": ["pad"]}


class DsreplayTable(ManipulationEnv):  # type: ignore[misc]
    """A table and one arm: the world of ``dsreplay simulate``.

    Args:
        robots: robosuite robot name (``"LWR4"``, ``"IIWA"``, ``"Panda"``, ...).
        base_pos: world position of the robot's base body.
        base_yaw: rotation of the robot base about the world z axis [rad].
        table_full_size: (L, W, H) of the table [m].
        table_offset: world position of the table top centre.
        table_friction: (sliding, torsional, rolling) friction of the table top.
        **kwargs: passed to :class:`ManipulationEnv`.
    """

    def __init__(self, robots: str, base_pos: tuple[float, float, float],
                 base_yaw: float = 0.0,
                 table_full_size: tuple[float, float, float] = (0.8, 1.0, 0.05),
                 table_offset: tuple[float, float, float] = (0.0, 0.0, 0.8),
                 table_friction: tuple[float, float, float] = (0.1, 0.005, 0.0001),
                 **kwargs: Any) -> None:
        self.base_pos = np.asarray(base_pos, dtype=float)
        self.base_yaw = float(base_yaw)
        self.table_full_size = table_full_size
        self.table_offset = np.asarray(table_offset, dtype=float)
        self.table_friction = table_friction
        super().__init__(robots=robots, **kwargs)

    def reward(self, action: Any = None) -> float:
        return 0.0

    def _load_model(self) -> None:
        super()._load_model()
        robot_model = self.robots[0].robot_model
        robot_model.set_base_xpos(self.base_pos)
        robot_model.set_base_ori(np.array([0.0, 0.0, self.base_yaw]))
        arena = TableArena(table_full_size=self.table_full_size,
                           table_friction=self.table_friction,
                           table_offset=tuple(self.table_offset), has_legs=True)
        arena.set_origin([0, 0, 0])
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[robot_model])
