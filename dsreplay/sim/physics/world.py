"""The simulated world: robosuite builds it, dsreplay steps MuJoCo directly.

robosuite composes the arena (a table), the arm (LWR 4+ by default, any single-arm fixed-base
robosuite robot otherwise) and the polishing tool with its F/T sensor into one MJCF model.
``env.step`` would then run robosuite's own controllers at 0.5-1.6 ms a call; the simulator
instead keeps only the compiled ``mujoco.MjModel`` / ``MjData`` and runs its own control loop
over ``mj_step1`` / ``mj_step2`` at 500 Hz (see :mod:`dsreplay.sim.physics.simulate`).

Frames: every logged quantity is expressed in the *base frame* ``base_link``: origin at the
robot's base body, axes aligned with the table (x pointing away from the table, so the
workspace lies at x < 0 as in the default task parameters; z up). For the LWR 4+ this is its
own base frame; other robosuite arms face their +x axis, so they are mounted turned by 180 deg
about z and ``base_link`` is their base frame turned back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from dsreplay.errors import ConfigError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int_]

#: Friendly names accepted for ``--robot`` (case-insensitive), besides robosuite's own.
ROBOT_ALIASES = {
    "lwr": "LWR4", "lwr4": "LWR4", "lwr4+": "LWR4", "lwr4plus": "LWR4", "kuka_lwr": "LWR4",
    "lwr_4+": "LWR4", "kuka": "LWR4",
}

#: Nominal world position of the robot base (the table top goes ``surface_z`` below it).
_BASE_WORLD = np.array([0.0, 0.0, 1.0])


def available_robots() -> list[str]:
    """robosuite robots usable by the simulator: single-arm, fixed-base manipulators."""
    from robosuite.models.robots.robot_model import REGISTERED_ROBOTS
    from robosuite.robots import ROBOT_CLASS_MAPPING, FixedBaseRobot

    from dsreplay.sim.physics import models  # noqa: F401  (registers LWR4)

    out = []
    for name, cls in REGISTERED_ROBOTS.items():
        kind = ROBOT_CLASS_MAPPING.get(name)
        if kind is None or not issubclass(kind, FixedBaseRobot):
            continue
        if list(getattr(cls, "arms", [])) != ["right"]:
            continue
        out.append(name)
    return sorted(out)


def resolve_robot(name: str) -> str:
    """robosuite's class name for ``name`` (``"lwr"`` -> ``"LWR4"``, ``"iiwa"`` -> ``"IIWA"``)."""
    robots = available_robots()
    key = ROBOT_ALIASES.get(name.lower(), name)
    for r in robots:
        if r.lower() == key.lower():
            return r
    raise ConfigError("sim.robot", f"unknown robot {name!r}; available: {', '.join(robots)} "
                      f"(aliases: lwr, lwr4)")


@dataclass
class World:
    """Handles into the compiled model: indices of the arm, tool, sensor and table.

    Attributes:
        env: the robosuite environment that built the model (kept alive, never stepped).
        model, data: the MuJoCo model and data stepped by the simulator.
        robot: robosuite robot name.
        joint_names: the arm's joint names (without robosuite's prefix).
        qpos_idx, dof_idx, act_idx: the arm's entries in qpos, qvel and ctrl.
        tcp_site: tool centre point (the pad's bottom).
        ft_site: the F/T sensor frame at the flange.
        tool_body: body below the sensor; the human's force acts on it.
        pad_geom, table_geom: the two geoms that may touch.
        force_adr, torque_adr: sensordata addresses of the F/T sensor.
        base_pos: world position of ``base_link``; ``base_rot`` its orientation (identity).
        surface_z: table top height in ``base_link`` [m].
        torque_limit: (n,) actuator limits [N m].
    """

    env: Any
    model: Any
    data: Any
    robot: str
    joint_names: tuple[str, ...]
    qpos_idx: IntArray
    dof_idx: IntArray
    act_idx: IntArray
    tcp_site: int
    ft_site: int
    tool_body: int
    pad_geom: int
    table_geom: int
    force_adr: int
    torque_adr: int
    base_pos: FloatArray
    base_rot: FloatArray
    surface_z: float
    torque_limit: FloatArray
    tool_mass: float = 0.0
    _scratch: Any = field(default=None, repr=False)

    @property
    def n(self) -> int:
        """Number of arm joints."""
        return int(self.dof_idx.shape[0])

    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    def to_base(self, p_world: FloatArray) -> FloatArray:
        """World point -> base_link."""
        return np.asarray(self.base_rot.T @ (p_world - self.base_pos), dtype=np.float64)

    def to_world(self, p_base: FloatArray) -> FloatArray:
        return np.asarray(self.base_rot @ p_base + self.base_pos, dtype=np.float64)

    def tcp_position(self, data: Any = None) -> FloatArray:
        d = self.data if data is None else data
        return self.to_base(np.asarray(d.site_xpos[self.tcp_site], dtype=np.float64))

    def tcp_rotation(self, data: Any = None) -> FloatArray:
        """TCP orientation (3x3, columns = tool axes) in base_link."""
        d = self.data if data is None else data
        r = np.asarray(d.site_xmat[self.tcp_site], dtype=np.float64).reshape(3, 3)
        return np.asarray(self.base_rot.T @ r, dtype=np.float64)

    def set_arm_qpos(self, q: FloatArray) -> None:
        """Put the arm at ``q`` at rest and recompute everything (mj_forward)."""
        self.data.qpos[self.qpos_idx] = q
        self.data.qvel[:] = 0.0
        self.data.qacc_warmstart[:] = 0.0
        self.data.xfrc_applied[:] = 0.0
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def solve_ik(self, position: FloatArray, rotation: FloatArray, q_seed: FloatArray,
                 iters: int = 400, tol: float = 1e-5) -> FloatArray:
        """Damped least-squares IK of the TCP pose (base_link) with a posture null-space term.

        Returns the joint vector; raises :class:`ConfigError` if the pose is out of reach.
        """
        m = self.model
        if self._scratch is None:
            self._scratch = mujoco.MjData(m)
        d = self._scratch
        d.qpos[:] = self.data.qpos
        q = np.asarray(q_seed, dtype=np.float64).copy()
        lo = m.jnt_range[m.dof_jntid[self.dof_idx], 0]
        hi = m.jnt_range[m.dof_jntid[self.dof_idx], 1]
        jacp = np.zeros((3, m.nv))
        jacr = np.zeros((3, m.nv))
        target_w = self.to_world(np.asarray(position, dtype=np.float64))
        rot_w = self.base_rot @ np.asarray(rotation, dtype=np.float64)
        err = np.inf
        for _ in range(iters):
            d.qpos[self.qpos_idx] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            dp = target_w - d.site_xpos[self.tcp_site]
            r = d.site_xmat[self.tcp_site].reshape(3, 3)
            dr = orientation_error(rot_w, r)
            e = np.concatenate((dp, dr))
            err = float(np.linalg.norm(dp)) + 0.1 * float(np.linalg.norm(dr))
            if err < tol:
                break
            mujoco.mj_jacSite(m, d, jacp, jacr, self.tcp_site)
            j = np.vstack((jacp[:, self.dof_idx], jacr[:, self.dof_idx]))
            lam = 1e-4
            jjt = j @ j.T + lam * np.eye(6)
            dq = j.T @ np.linalg.solve(jjt, e)
            null = np.eye(self.n) - j.T @ np.linalg.solve(jjt, j)
            dq += null @ (0.05 * (q_seed - q))
            step = np.linalg.norm(dq)
            if step > 0.2:
                dq *= 0.2 / step
            q = np.clip(q + dq, lo + 1e-3, hi - 1e-3)
        if err > 1e-3:
            raise ConfigError("sim.start", f"the robot cannot reach the start pose "
                              f"{np.round(position, 3).tolist()} (IK error {err:.3g})")
        return q


def orientation_error(desired: FloatArray, current: FloatArray) -> FloatArray:
    """Rotation vector (small-angle) taking ``current`` to ``desired`` (both 3x3, same frame).

    0.5 * sum_i c_i x d_i over the columns, computed as vee(D C^T - C D^T) / 2 (np.cross is
    slow on 3-vectors).
    """
    s = desired @ current.T
    return np.array([s[1, 2] - s[2, 1], s[2, 0] - s[0, 2], s[0, 1] - s[1, 0]]) * -0.5


def tool_down_rotation(seed: FloatArray) -> FloatArray:
    """A TCP orientation with the tool axis pointing down, x axis as close to ``seed``'s."""
    z = np.array([0.0, 0.0, -1.0])
    x = np.asarray(seed, dtype=np.float64)[:, 0].copy()
    x -= z * float(x @ z)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack((x, y, z), axis=1)


def build_world(robot: str = "LWR4", *, surface_z: float = -0.17,
                table_center: tuple[float, float] = (-0.5, 0.0),
                table_size: tuple[float, float] = (0.7, 0.9),
                table_friction: float = 0.05, timestep: float = 0.002,
                pad_stiffness: float = 800.0, pad_damping: float = 8.0,
                table: bool = True) -> World:
    """Let robosuite build table + arm + tool, then prepare the raw MuJoCo model.

    Args:
        robot: robosuite robot name or alias (see :func:`resolve_robot`).
        surface_z: height of the table top in base_link [m].
        table_center: (x, y) of the table centre in base_link [m].
        table_size: (L, W) of the table [m].
        table_friction: sliding friction of pad/table (MuJoCo takes the max of the two).
        timestep: physics (and control) step [s]; 0.002 = 500 Hz.
        pad_stiffness, pad_damping: spring [N/m] and damper [N s/m] of the sprung pad.
        table: if False, the table is moved out of reach (free-space tasks).
    """
    from dsreplay.sim.physics import models

    name = resolve_robot(robot)
    yaw = 0.0 if name == models.LWR_NAME else np.pi
    base_world = _BASE_WORLD.copy()
    table_top = base_world + np.array([table_center[0], table_center[1], surface_z])
    try:
        env = models.DsreplayTable(
            robots=name, base_pos=tuple(base_world), base_yaw=yaw,
            table_full_size=(table_size[0], table_size[1], 0.05),
            table_offset=tuple(table_top), table_friction=(table_friction, 0.005, 0.0001),
            gripper_types=models.TOOL_NAME, has_renderer=False, has_offscreen_renderer=False,
            use_camera_obs=False, ignore_done=True, hard_reset=False, horizon=10**9,
            control_freq=20, initialization_noise=None,
        )
        env.reset()
    except Exception as err:  # robosuite/MuJoCo refusing a model (e.g. a mesh it cannot load)
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ConfigError("sim.robot", f"robosuite cannot build robot {name!r} with mujoco "
                          f"{mujoco.__version__}: {first}") from err
    m = env.sim.model._model
    d = env.sim.data._data
    robot_obj = env.robots[0]
    prefix = robot_obj.robot_model.naming_prefix
    gprefix = robot_obj.gripper["right"].naming_prefix

    def oid(kind: Any, nm: str) -> int:
        i = int(mujoco.mj_name2id(m, kind, nm))
        if i < 0:
            raise RuntimeError(f"model has no {kind} named {nm!r}")
        return i

    joints = list(robot_obj.robot_model.arm_joints)
    jids = [oid(mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints]
    qpos_idx = np.array([m.jnt_qposadr[j] for j in jids], dtype=np.int_)
    dof_idx = np.array([m.jnt_dofadr[j] for j in jids], dtype=np.int_)
    act_idx = np.full(len(jids), -1, dtype=np.int_)
    for a in range(m.nu):
        if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_trnid[a, 0] in jids:
            act_idx[jids.index(int(m.actuator_trnid[a, 0]))] = a
    if np.any(act_idx < 0):
        raise ConfigError("sim.robot", f"robot {name!r} lacks a torque actuator per arm joint")
    # Torque control: make every arm actuator a plain motor with gain 1 (robosuite arms are).
    lim = np.abs(m.actuator_ctrlrange[act_idx]).max(axis=1)
    lim = np.where(lim > 0, lim, 100.0)

    tcp_site = oid(mujoco.mjtObj.mjOBJ_SITE, f"{gprefix}grip_site")
    ft_site = oid(mujoco.mjtObj.mjOBJ_SITE, f"{gprefix}ft_frame")
    tool_body = int(m.site_bodyid[ft_site])
    pad_geom = oid(mujoco.mjtObj.mjOBJ_GEOM, f"{gprefix}pad")
    table_geom = oid(mujoco.mjtObj.mjOBJ_GEOM, "table_collision")
    fsens = oid(mujoco.mjtObj.mjOBJ_SENSOR, f"{gprefix}force_ee")
    tsens = oid(mujoco.mjtObj.mjOBJ_SENSOR, f"{gprefix}torque_ee")

    # Only pad and table touch: robot links, mount and floor never collide (speed, and no
    # spurious contacts with robosuite's mesh geoms of other arms).
    for g in range(m.ngeom):
        if g not in (pad_geom, table_geom):
            m.geom_contype[g] = 0
            m.geom_conaffinity[g] = 0
    m.geom_contype[pad_geom] = m.geom_conaffinity[pad_geom] = 1
    m.geom_contype[table_geom] = m.geom_conaffinity[table_geom] = 1
    m.geom_friction[pad_geom, 0] = table_friction
    pad_joint = oid(mujoco.mjtObj.mjOBJ_JOINT, f"{gprefix}pad_joint")
    m.jnt_stiffness[pad_joint] = pad_stiffness
    m.dof_damping[m.jnt_dofadr[pad_joint]] = pad_damping
    m.opt.timestep = timestep
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)

    mujoco.mj_forward(m, d)
    base_id = oid(mujoco.mjtObj.mjOBJ_BODY, f"{prefix}base")
    base_pos = np.asarray(d.xpos[base_id], dtype=np.float64).copy()
    # A mount lifts the base: keep the table top at surface_z below the actual base.
    tbody = int(m.geom_bodyid[table_geom])
    m.body_pos[tbody] += base_pos - base_world
    if not table:
        m.body_pos[tbody, 2] -= 5.0
    mujoco.mj_forward(m, d)
    tool_mass = float(m.body_subtreemass[tool_body])

    world = World(
        env=env, model=m, data=d, robot=name,
        joint_names=tuple(j[len(prefix):] if j.startswith(prefix) else j for j in joints),
        qpos_idx=qpos_idx, dof_idx=dof_idx, act_idx=act_idx, tcp_site=tcp_site,
        ft_site=ft_site, tool_body=tool_body, pad_geom=pad_geom, table_geom=table_geom,
        force_adr=int(m.sensor_adr[fsens]), torque_adr=int(m.sensor_adr[tsens]),
        base_pos=base_pos, base_rot=np.eye(3), surface_z=float(surface_z),
        torque_limit=np.asarray(lim, dtype=np.float64), tool_mass=tool_mass,
    )
    world.set_arm_qpos(np.asarray(d.qpos[qpos_idx], dtype=np.float64))
    return world
