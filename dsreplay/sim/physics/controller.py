"""DS-based impedance controller (Eq. 2) mapped to joint torques.

Eq. 2: F_c = -D (xdot_r - xdot_d) + G(q). The paper's controller is a velocity-damping law: the
DS f(x; Theta) gives xdot_d and D (diagonal, positive) pulls the robot's velocity towards it,
which keeps the robot compliant to the human (Eq. 8's alpha is K_h / (K_h + D) for a human of
gain K_h). On a torque-controlled arm it becomes

    tau = J_p^T F_c + J_r^T M_c + N^T tau_0 + b(q, qdot)

with J_p, J_r the TCP's linear and angular Jacobians (``mj_jacSite``), b = ``qfrc_bias``
(gravity G(q) plus Coriolis/centrifugal terms, i.e. the G(q) of Eq. 2 and the compensated part of
C of Eq. 1), M_c an orientation hold (rotational stiffness and damping: the DS only sets the
position), and tau_0 a joint-posture term projected into the dynamically consistent null space
N = I - J^T Jbar^T, Jbar = M^-1 J^T (J M^-1 J^T)^-1 of the 6-D task.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Real

import mujoco
import numpy as np
from numpy.typing import NDArray

from dsreplay.sim.physics.world import World, orientation_error
from dsreplay.validation import Interval, NoneValue, Table, check

FloatArray = NDArray[np.float64]


_POSITIVE = [Interval(Real, 0, None, closed="neither")]
_NONNEG = [Interval(Real, 0, None)]
#: Declared constraints of ``[sim.gains]`` (checked by dsreplay.validation.check).
CONSTRAINTS: Table = {
    "damping": _POSITIVE,  # D of Eq. 2; 150 N s/m
    "damping_z": [NoneValue(), *_POSITIVE],  # [N s/m]
    "hold_damping": _NONNEG, "hold_rate": _NONNEG,
    "rot_stiffness": _NONNEG, "rot_damping": _NONNEG,
    "null_stiffness": _NONNEG, "null_damping": _NONNEG,
}


@dataclass(frozen=True)
class ControllerGains:
    """Gains of the impedance controller.

    Attributes:
        damping: D of Eq. 2 on the DS axes [N s/m].
        damping_z: D on z when z is a DS axis (pick-and-place), if different [N s/m]; a
            stiffer vertical axis keeps the human's downward press from sinking the tool.
        hold_damping: D on the axes the DS does not drive (z when polishing) [N s/m].
        hold_rate: those axes follow xdot_d = -hold_rate (x - x_hold) [1/s]; the resulting
            stiffness is hold_damping * hold_rate [N/m].
        rot_stiffness, rot_damping: orientation hold [N m/rad], [N m s/rad].
        null_stiffness, null_damping: joint posture in the null space [N m/rad], [N m s/rad].
    """

    damping: float = 150.0
    damping_z: float | None = None
    hold_damping: float = 200.0
    hold_rate: float = 15.0
    rot_stiffness: float = 40.0
    rot_damping: float = 2.5
    null_stiffness: float = 8.0
    null_damping: float = 1.5

    def __post_init__(self) -> None:
        check("sim.gains", CONSTRAINTS, self)

    def as_dict(self) -> dict[str, float | None]:
        return {k: (None if getattr(self, k) is None else float(getattr(self, k)))
                for k in self.__dataclass_fields__}


@dataclass
class RobotState:
    """What the controller reads each tick (base_link frame for Cartesian quantities)."""

    q: FloatArray
    qd: FloatArray
    x: FloatArray
    v: FloatArray
    rot: FloatArray
    omega: FloatArray
    jac: FloatArray


class ImpedanceController:
    """Eq. 2 on a MuJoCo arm: call :meth:`read` after ``mj_step1``, then :meth:`torques`."""

    def __init__(self, world: World, gains: ControllerGains, ds_axes: tuple[int, ...],
                 hold_target: FloatArray, rot_target: FloatArray, q_rest: FloatArray) -> None:
        self.world = world
        self.gains = gains
        self.ds_axes = tuple(ds_axes)
        self.hold_axes = tuple(i for i in range(3) if i not in self.ds_axes)
        self.hold_target = np.asarray(hold_target, dtype=np.float64).copy()
        self.rot_target = np.asarray(rot_target, dtype=np.float64).copy()
        self.q_rest = np.asarray(q_rest, dtype=np.float64).copy()
        d = np.full(3, gains.hold_damping)
        d[list(self.ds_axes)] = gains.damping
        if 2 in self.ds_axes and gains.damping_z is not None:
            d[2] = gains.damping_z
        self.d_lin = d
        m = world.model
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._rhs = np.zeros((7, m.nv))
        self._sol = np.zeros((7, m.nv))
        self._b = np.zeros(6)
        self._rot = world.base_rot
        self._identity_base = bool(np.allclose(world.base_rot, np.eye(3)))
        idx = world.dof_idx
        contiguous = bool(np.all(np.diff(idx) == 1))
        self._dofs: slice | NDArray[np.int_] = (
            slice(int(idx[0]), int(idx[-1]) + 1) if contiguous else idx)
        qidx = world.qpos_idx
        self._qpos: slice | NDArray[np.int_] = (
            slice(int(qidx[0]), int(qidx[-1]) + 1) if bool(np.all(np.diff(qidx) == 1))
            else qidx)
        self._ds_idx = list(self.ds_axes)
        self._lim = world.torque_limit

    def read(self) -> RobotState:
        """Joint and TCP state from the current MjData (needs kinematics: after mj_step1)."""
        w = self.world
        m, d = w.model, w.data
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, w.tcp_site)
        dofs = self._dofs
        jac = np.empty((6, w.n))
        jac[:3] = self._jacp[:, dofs]
        jac[3:] = self._jacr[:, dofs]
        x = d.site_xpos[w.tcp_site] - w.base_pos
        rot = d.site_xmat[w.tcp_site].reshape(3, 3).copy()
        if not self._identity_base:
            r = self._rot
            jac[:3] = r.T @ jac[:3]
            jac[3:] = r.T @ jac[3:]
            x = r.T @ x
            rot = r.T @ rot
        qd = d.qvel[dofs].copy()
        twist = jac @ qd
        return RobotState(q=d.qpos[self._qpos].copy(), qd=qd, x=x, v=twist[:3], rot=rot,
                          omega=twist[3:], jac=jac)

    def desired_velocity(self, s: RobotState, ds_velocity: FloatArray) -> FloatArray:
        """xdot_d in 3-D: the DS on its axes, a first-order hold on the others."""
        v = np.zeros(3)
        v[self._ds_idx] = ds_velocity
        for i in self.hold_axes:
            v[i] = -self.gains.hold_rate * (s.x[i] - self.hold_target[i])
        return v

    def torques(self, s: RobotState, xdot_d: FloatArray) -> FloatArray:
        """Joint torques for the desired TCP velocity ``xdot_d`` (Eq. 2 + bias compensation)."""
        w = self.world
        m, d = w.model, w.data
        g = self.gains
        wrench = np.empty(6)
        wrench[:3] = -self.d_lin * (s.v - xdot_d)  # Eq. 2 (G(q) is in the bias term below)
        wrench[3:] = (g.rot_stiffness * orientation_error(self.rot_target, s.rot)
                      - g.rot_damping * s.omega)
        tau = s.jac.T @ wrench
        if w.n > 6:
            # Null-space posture, dynamically consistent with the 6-D task:
            # tau_null = (I - J^T Jbar^T) tau_0, Jbar^T = Lambda J M^-1, Lambda^-1 = J M^-1 J^T.
            tau0 = g.null_stiffness * (self.q_rest - s.q) - g.null_damping * s.qd
            rhs = self._rhs
            rhs[:6, self._dofs] = s.jac
            rhs[6, self._dofs] = tau0
            mujoco.mj_solveM(m, d, self._sol, rhs)  # rows of M^-1 [J^T tau_0]^T
            sol = self._sol[:, self._dofs]
            prod = sol @ s.jac.T  # (7, 6): [J M^-1 J^T ; tau_0^T M^-1 J^T]
            lam_inv = prod[:6].copy()
            lam_inv[np.diag_indices(6)] += 1e-6
            mujoco.mju_cholFactor(lam_inv, 1e-10)
            mujoco.mju_cholSolve(self._b, lam_inv, prod[6].copy())
            tau += tau0 - s.jac.T @ self._b
        tau += d.qfrc_bias[self._dofs]  # G(q) of Eq. 2 (+ Coriolis): gravity/bias compensation
        return np.minimum(np.maximum(tau, -self._lim), self._lim)

    def apply(self, tau: FloatArray) -> None:
        self.world.data.ctrl[self.world.act_idx] = tau
