"""Velocity layer: xdot_r from the position x_r (or a measured xdot_r filtered).

Between "streams" and "dynamical systems". A constant-velocity (``x = [p, v]``) or
constant-acceleration (``x = [p, v, a]``) Kalman filter per axis, observed on the position,
with filterpy as the model and the reference (:mod:`.kalman`), a steady-state fast path for
regular sampling (DARE + linear recursive filters, :mod:`.steady`), an exact compiled loop for
irregular sampling (:mod:`._loops`), the RTS smoother offline, and noise estimation from the
data (:mod:`.noise`).

Public API::

    estimate_velocity(t, position, config=VelocityConfig()) -> VelocityEstimate
    filter_velocity(t, velocity, config=VelocityConfig(), *, model=None, measurement_std=None,
                    process_std=None) -> VelocityEstimate
    fill_velocity(streams, config=VelocityConfig()) -> Streams
"""

from dsreplay.velocity.api import (
    VelocityEstimate,
    estimate_velocity,
    fill_velocity,
    filter_velocity,
)
from dsreplay.velocity.config import (
    DEFAULT_MEASURED_PROCESS_STD,
    DEFAULT_PROCESS_STD,
    VelocityConfig,
)
from dsreplay.velocity.noise import NoiseEstimate, estimate_noise, measurement_std_from_differences

__all__ = [
    "DEFAULT_MEASURED_PROCESS_STD",
    "DEFAULT_PROCESS_STD",
    "NoiseEstimate",
    "VelocityConfig",
    "VelocityEstimate",
    "estimate_noise",
    "estimate_velocity",
    "fill_velocity",
    "filter_velocity",
    "measurement_std_from_differences",
]
