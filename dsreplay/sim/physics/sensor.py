"""The 6-axis force/torque sensor at the flange, as a real one reports it.

MuJoCo's ``force``/``torque`` sensors on the ``ft_frame`` site give the wrench the robot exerts
on everything below the sensor (tool weight and inertia included). A tool-load-compensated
sensor driver reports the *external* wrench acting on the tool instead:

    F_ext = -f_raw - R_s^T m g,      T_ext = -t_raw - c x (R_s^T m g)

(R_s the sensor orientation, m the tool mass, c its centre of mass in the sensor frame), i.e.
the human's force plus the table's contact force (plus the tool's small inertial force m a),
the F_ext of Eq. 1 whose norm gates the adaptation (Sec. III). The reading adds white noise,
passes a first-order low-pass filter (the sensor's internal filter), adds a constant bias
(drawn once per run, as an un-tared sensor) and is expressed in the sensor frame or rotated
into base_link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from dsreplay.sim.physics.world import World
from dsreplay.validation import Interval, Options, Table, check

FloatArray = NDArray[np.float64]

Frame = Literal["base", "sensor"]

#: ROS frame ids of the two choices.
FRAME_IDS: dict[str, str] = {"base": "base_link", "sensor": "ft_sensor_link"}
_NONNEG = [Interval(Real, 0, None)]
#: Declared constraints of ``[sim.sensor]`` (checked by dsreplay.validation.check).
CONSTRAINTS: Table = {
    "frame": [Options(FRAME_IDS)],
    **{k: _NONNEG for k in ("force_noise", "torque_noise", "force_bias", "torque_bias",
                            "cutoff", "twist_noise", "angular_noise",
                            "joint_velocity_noise")},
}


@dataclass(frozen=True)
class SensorConfig:
    """Noise model of the logged signals.

    Attributes:
        frame: ``"base"`` (wrench rotated into base_link) or ``"sensor"`` (sensor frame).
        force_noise, torque_noise: white-noise std before filtering [N], [N m].
        force_bias, torque_bias: std of the per-run constant bias [N], [N m].
        cutoff: low-pass cut-off of the F/T sensor [Hz] (0 disables the filter).
        twist_noise: std of the logged TCP linear velocity noise [m/s];
        angular_noise: of the angular velocity [rad/s].
        joint_velocity_noise: std of the logged joint velocity noise [rad/s].
    """

    frame: Frame = "base"
    force_noise: float = 0.4
    torque_noise: float = 0.02
    force_bias: float = 0.5
    torque_bias: float = 0.02
    cutoff: float = 100.0
    twist_noise: float = 0.002
    angular_noise: float = 0.005
    joint_velocity_noise: float = 0.001

    def validate(self) -> None:
        check("sim.sensor", CONSTRAINTS, self)

    @property
    def frame_id(self) -> str:
        return FRAME_IDS[self.frame]


class ForceTorqueSensor:
    """Reads the MuJoCo F/T sensor after ``mj_step2`` and models the real sensor's output."""

    def __init__(self, cfg: SensorConfig, world: World, rng: np.random.Generator,
                 dt: float) -> None:
        self.cfg = cfg
        self.world = world
        self.rng = rng
        m, d = world.model, world.data
        self.mass = float(m.body_subtreemass[world.tool_body])
        rs = d.site_xmat[world.ft_site].reshape(3, 3)
        self.com = np.asarray(rs.T @ (d.subtree_com[world.tool_body] - d.site_xpos[world.ft_site]),
                              dtype=np.float64)
        self.gravity = np.asarray(m.opt.gravity, dtype=np.float64).copy()
        self.bias = np.concatenate((rng.normal(0.0, cfg.force_bias, 3),
                                    rng.normal(0.0, cfg.torque_bias, 3)))
        self._noise_sigma = np.array([cfg.force_noise] * 3 + [cfg.torque_noise] * 3)
        self._noise = np.empty((0, 6))
        self._i = 0
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * cfg.cutoff * dt) if cfg.cutoff > 0 else 1.0
        self._state: FloatArray | None = None
        self.to_base = cfg.frame == "base"

    def true_wrench(self) -> tuple[FloatArray, FloatArray]:
        """External wrench on the tool in the sensor frame (6,) and the sensor rotation."""
        w = self.world
        d = w.data
        raw_f = d.sensordata[w.force_adr:w.force_adr + 3]
        raw_t = d.sensordata[w.torque_adr:w.torque_adr + 3]
        rs = d.site_xmat[w.ft_site].reshape(3, 3)
        g_s = rs.T @ (self.mass * self.gravity)
        c = self.com
        out = np.empty(6)
        out[:3] = -raw_f - g_s
        # -raw_t - c x g_s, written out (np.cross is slow on 3-vectors)
        out[3] = -raw_t[0] - (c[1] * g_s[2] - c[2] * g_s[1])
        out[4] = -raw_t[1] - (c[2] * g_s[0] - c[0] * g_s[2])
        out[5] = -raw_t[2] - (c[0] * g_s[1] - c[1] * g_s[0])
        return out, np.asarray(rs, dtype=np.float64)

    def read(self) -> tuple[FloatArray, FloatArray]:
        """(reading in the configured frame, true external wrench in base_link)."""
        true_s, rs = self.true_wrench()
        if self._i >= self._noise.shape[0]:
            self._noise = self.rng.standard_normal((4096, 6)) * self._noise_sigma
            self._i = 0
        noisy = true_s + self._noise[self._i]
        self._i += 1
        if self._state is None:
            self._state = noisy.copy()
        else:
            self._state += self.alpha * (noisy - self._state)
        reading = self._state + self.bias
        r = self.world.base_rot.T @ rs  # sensor -> base_link
        true_b = np.empty(6)
        true_b[:3] = r @ true_s[:3]
        true_b[3:] = r @ true_s[3:]
        if self.to_base:
            out = np.empty(6)
            out[:3] = r @ reading[:3]
            out[3:] = r @ reading[3:]
            return out, true_b
        return reading.copy(), true_b


def contact_force(world: World, out6: FloatArray | None = None) -> FloatArray:
    """Total contact force the table exerts on the pad, in base_link (3,)."""
    import mujoco

    m, d = world.model, world.data
    total = np.zeros(3)
    if d.ncon == 0:
        return total
    buf = np.zeros(6) if out6 is None else out6
    con = d.contact
    g1 = con.geom1
    g2 = con.geom2
    pad = world.pad_geom
    for i in np.flatnonzero((g1 == pad) | (g2 == pad)).tolist():
        mujoco.mj_contactForce(m, d, i, buf)
        f = con.frame[i].reshape(3, 3).T @ buf[:3]  # force of geom1 on geom2, world frame
        total += f if g2[i] == pad else -f
    return np.asarray(world.base_rot.T @ total, dtype=np.float64)
