"""Hyper-parameters of the adaptation law (Sec. II-C, Sec. IV), validated, with units."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from numbers import Integral, Real
from typing import Any, Literal

from dsreplay.errors import ConfigError
from dsreplay.validation import Boolean, Interval, Options, Table, check, check_keys

CostForm = Literal["per-sample", "mean-error"]
StepConvention = Literal["per-second", "per-update"]

UNITS = {
    "epsilon": "1 (adaptation rate)",
    "h": "normalised units (raw units when normalize = false)",
    "window": "s",
    "samples": "count",
    "dt": "s",
    "force_threshold": "N",
    "normalize": "bool",
    "cost": "per-sample | mean-error",
    "step": "per-second (epsilon in 1/s) | per-update (epsilon per update)",
}

#: Declared constraints of ``[adaptation]`` (defaults: the paper's polishing settings, Sec. III-A).
CONSTRAINTS: Table = {
    "epsilon": [Interval(Real, 0, None, closed="neither")],  # Eq. 7's rate; 0.1 (Sec. III-A)
    "h": [Interval(Real, 0, None, closed="neither")],  # Eq. 6's step; 0.01 (Sec. III-A)
    "window": [Interval(Real, 0, None, closed="left")],  # Delta t_s of Eq. 4; 5 s (Sec. III-A)
    "samples": [Interval(Integral, 1, None)],  # K of Eq. 4; 10 (Sec. III-A)
    "dt": [Interval(Real, 0, None, closed="neither")],  # Delta t of Eq. 7; 0.05 s (Sec. III-A)
    "force_threshold": [Interval(Real, 0, None)],  # the force gate; 10 N (Sec. III)
    "normalize": [Boolean()],
    "cost": [Options({"per-sample", "mean-error"})],  # Eqs. 4-5
    "step": [Options({"per-second", "per-update"})],  # Eq. 7
}


@dataclass(frozen=True)
class Hyperparameters:
    """The law's settings. Defaults are the paper's polishing settings (Sec. III-A).

    Attributes:
        epsilon: adaptation rate epsilon of Eq. 7.
        h: finite-difference step of Eq. 6, in normalised units u when ``normalize``.
        window: the time span Delta t_s [s] covered by the K samples of Eq. 4. The samples
            lie at t - k * window / K, k = 0..K-1. (Eq. 4 as printed spaces them by Delta t_s;
            the paper's settings, Sec. IV and the authors' implementation treat Delta t_s as
            the span, and so does dsreplay.)
        samples: K, the number of samples of Eq. 4 (K = 1: the instantaneous error).
        dt: update period Delta t of Eq. 7 [s].
        force_threshold: adapt only while ||F_ext|| exceeds it [N] (Sec. III).
        normalize: take the step in u = (theta - min) / (max - min), clamped to [0, 1] (the
            authors' implementation); ``False`` works in raw units (clamped to the bounds).
        cost: ``"per-sample"``: J = mean_k 1/2 ||e_k||^2 (what the authors' implementation
            differentiates); ``"mean-error"``: J = 1/2 ||mean_k e_k||^2 (Eqs. 4-5 as printed).
        step: the step convention of Eq. 7. ``"per-second"`` (default): theta <- theta -
            epsilon * dJ/dtheta * dt, Eq. 7 as printed, so epsilon is a rate per second and the
            speed does not depend on dt. ``"per-update"``: theta <- theta - epsilon * dJ/dtheta,
            no dt factor (the authors' implementation), so epsilon is a step per update;
            per-update with epsilon equals per-second with epsilon / dt.
    """

    epsilon: float = 0.1
    h: float = 0.01
    window: float = 5.0
    samples: int = 10
    dt: float = 0.05
    force_threshold: float = 10.0
    normalize: bool = True
    cost: CostForm = "per-sample"
    step: StepConvention = "per-second"

    def __post_init__(self) -> None:
        check("adaptation", CONSTRAINTS, self)
        if self.samples > 1 and self.window == 0:
            raise ConfigError("adaptation.window", "must be > 0 with K > 1 (the K samples "
                              "would all coincide)")

    @property
    def step_factor(self) -> float:
        """The factor of epsilon * dJ/dtheta in Eq. 7's step: dt (per-second) or 1 (per-update)."""
        return self.dt if self.step == "per-second" else 1.0

    @property
    def rate(self) -> float:
        """epsilon as a rate per second [1/s]: epsilon (per-second) or epsilon / dt
        (per-update); Eq. 12's rates are rate * alpha * eigenvalue."""
        return self.epsilon * self.step_factor / self.dt

    @property
    def spacing(self) -> float:
        """Time between consecutive window samples, window / K [s]."""
        return self.window / self.samples if self.samples > 1 else 0.0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any], prefix: str = "adaptation") -> Hyperparameters:
        check_keys(prefix, (f.name for f in fields(cls)), values)
        vals = dict(values)
        if isinstance(vals.get("samples"), float) and float(vals["samples"]).is_integer():
            vals["samples"] = int(vals["samples"])
        return cls(**vals)

    def replace(self, **changes: Any) -> Hyperparameters:
        return Hyperparameters.from_dict({**self.as_dict(), **changes})
