"""Validated settings of the velocity layer."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from numbers import Real
from typing import Any, Literal

from dsreplay.validation import (
    Boolean,
    Interval,
    NoneValue,
    Options,
    Table,
    check,
    check_keys,
)

ModelName = Literal["cv", "ca"]
MethodName = Literal["smoother", "filter"]
MeasuredModelName = Literal["rw", "cv"]
NoiseEstimatorName = Literal["auto", "spectrum", "likelihood"]

#: Default process_std per model (see :class:`VelocityConfig`).
DEFAULT_PROCESS_STD: dict[str, float] = {"cv": 1.5, "ca": 50.0}
#: Default measured_process_std per measured_model (see :class:`VelocityConfig`).
DEFAULT_MEASURED_PROCESS_STD: dict[str, float] = {"rw": 1.0, "cv": 50.0}

_PREFIX = "velocity"

_POSITIVE = [Interval(Real, 0, None, closed="neither")]
#: Declared constraints of ``[velocity]`` (checked by :func:`dsreplay.validation.check`).
CONSTRAINTS: Table = {
    "model": [Options({"cv", "ca"})],
    "method": [Options({"smoother", "filter"})],
    "measurement_std": _POSITIVE,  # sigma_m [m]
    "process_std": [NoneValue(), *_POSITIVE],  # sigma_w; None: DEFAULT_PROCESS_STD
    "estimate_noise": [Boolean()],
    "noise_estimator": [Options({"auto", "spectrum", "likelihood"})],
    "fast": [Boolean()],
    "regular_tol": [Interval(Real, 0, 0.1)],
    "replace_measured": [Boolean()],
    "filter_measured": [Boolean()],
    "measured_model": [Options({"rw", "cv"})],
    "measured_std": _POSITIVE,  # [m/s]
    "measured_process_std": [NoneValue(), *_POSITIVE],
}


@dataclass(frozen=True)
class VelocityConfig:
    """How the velocity xdot_r is estimated from the position x_r (or a measured one filtered).

    Estimation from the position, per axis, independent filters (the axes of a Cartesian
    end-effector trajectory are treated as uncorrelated, which is exact for the model since F,
    Q, H, R are block diagonal by axis):

    Attributes:
        model: ``"cv"`` constant velocity, state ``x = [p, v]``, white acceleration; or
            ``"ca"`` constant acceleration, ``x = [p, v, a]``, white jerk (also returns a).
        method: ``"smoother"`` (offline RTS, default) or ``"filter"`` (causal, what an online
            controller could have had; lags the motion).
        measurement_std: sigma_m, std of the position noise [m]; R = sigma_m^2.
        process_std: sigma_w, std of the white driving noise over one nominal sample interval,
            [m/s^2] for CV, [m/s^3] for CA; ``None`` = :data:`DEFAULT_PROCESS_STD`
            (CV 1.5 m/s^2, CA 50 m/s^3). The spectral density is ``q = sigma_w^2 dt_nom``.
        estimate_noise: estimate sigma_m and sigma_w from the data, per axis, instead of the
            two values above (see :mod:`dsreplay.velocity.noise`).
        noise_estimator: how sigma_w is estimated: ``"spectrum"`` (spectral crossover, the
            smoother's rule), ``"likelihood"`` (maximum likelihood, the filter's rule) or
            ``"auto"`` (spectrum for the smoother, likelihood for the filter). sigma_m always
            comes from the robust scale of 3rd differences.
        fast: use the steady-state path (DARE + linear recursive filters) when sampling is
            regular and the exact compiled loop when it is not; ``False`` forces filterpy.
        regular_tol: sampling counts as regular when every ``|dt_k / dt_mean - 1|`` is at most
            this; the steady-state path then uses dt_mean. Dropped samples make a log irregular.
        replace_measured: in :func:`fill_velocity`, replace a measured velocity with the
            estimate from the position (the measured one is kept in ``extras["velocity_raw"]``).
        filter_measured: in :func:`fill_velocity`, also store a filtered measured velocity in
            ``extras["velocity_filtered"]`` (see :func:`filter_velocity`).
        measured_model: model of a measured velocity: ``"rw"`` random walk ``x = [v]``
            (white acceleration) or ``"cv"`` ``x = [v, a]`` (white jerk).
        measured_std: std of a measured velocity's noise [m/s].
        measured_process_std: sigma_w of the measured-velocity model, [m/s^2] for rw,
            [m/s^3] for cv; ``None`` = :data:`DEFAULT_MEASURED_PROCESS_STD`.

    Invalid values raise :class:`~dsreplay.errors.ConfigError` naming the field, e.g.
    ``"velocity.measurement_std"``.
    """

    model: ModelName = "cv"
    method: MethodName = "smoother"
    measurement_std: float = 5e-4
    process_std: float | None = None
    estimate_noise: bool = False
    noise_estimator: NoiseEstimatorName = "auto"
    fast: bool = True
    regular_tol: float = 1e-3
    replace_measured: bool = False
    filter_measured: bool = False
    measured_model: MeasuredModelName = "cv"
    measured_std: float = 5e-3
    measured_process_std: float | None = None

    def __post_init__(self) -> None:
        check(_PREFIX, CONSTRAINTS, self)

    @property
    def process_std_value(self) -> float:
        """sigma_w actually used for the position model (default resolved)."""
        if self.process_std is not None:
            return float(self.process_std)
        return DEFAULT_PROCESS_STD[self.model]

    @property
    def measured_process_std_value(self) -> float:
        """sigma_w actually used for the measured-velocity model (default resolved)."""
        if self.measured_process_std is not None:
            return float(self.measured_process_std)
        return DEFAULT_MEASURED_PROCESS_STD[self.measured_model]

    @property
    def noise_estimator_value(self) -> str:
        """The sigma_w estimator actually used (``"auto"`` resolved by the method)."""
        if self.noise_estimator != "auto":
            return str(self.noise_estimator)
        return "spectrum" if self.method == "smoother" else "likelihood"

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> VelocityConfig:
        """Build from a ``[velocity]`` config table; unknown keys raise ConfigError."""
        check_keys(_PREFIX, (f.name for f in fields(cls)), mapping)
        values = dict(mapping)
        for key in ("measurement_std", "process_std", "regular_tol", "measured_std",
                    "measured_process_std"):
            v = values.get(key)
            if isinstance(v, int) and not isinstance(v, bool):
                values[key] = float(v)
        return cls(**values)

