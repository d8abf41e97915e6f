"""An independent generator of polishing logs with a known intent (the tests' truth).

Nothing here comes from ``dsreplay.ds``, ``dsreplay.adaptation`` or ``dsreplay.analysis``:
the polishing DS (Eq. 3 on the polar limit cycle), the human of Eq. 8 and the law (Eqs. 4-7)
are written again in plain numpy from the paper and dsreplay's documented conventions
(README "The method, as implemented"): the K window samples span ``window`` seconds, the cost
is per sample, the step is taken in normalised u = (theta - min) / (max - min), clamped to
[0, 1], and multiplied by dt. Only :mod:`dsreplay.writers` is used, to write the log.

The robot runs the law online on what it measures; the human of Eq. 8 pushes during the
interaction intervals with a force above the gate:

    xdot = (1 - alpha) f(x; Theta_r(t)) + alpha f(x; Theta*) + eta,

optionally through a first-order lag (xdot + tau xddot = the same right-hand side, the
impedance controller's response). During a *hold* the human clamps the robot in place
(xdot = 0) while still pressing.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.writers import TopicData, write_log

FloatArray = NDArray[np.float64]

NAMES = ("cx", "cy", "a", "b", "phi")
#: the polishing constants (dsreplay's defaults: omega, convergence_rate, radius, velocity_limit)
OMEGA, RATE, RADIUS, VLIM = 1.5, 2.0, 1.0, 0.2
THETA0 = np.array([-0.5, 0.0, 0.10, 0.10, 0.0])
LOWER = np.array([-0.7, -0.2, 0.04, 0.04, -np.pi / 2])
UPPER = np.array([-0.3, 0.2, 0.20, 0.20, np.pi / 2])
FORCE_THRESHOLD = 10.0
T0 = 1000.0  # log start time [s]

POSE, TWIST, WRENCH = "/lwr/ee_pose", "/lwr/ee_twist", "/lwr/ft_sensor"
THETA_T, MODE_T, XDOT_D_T = "/dsreplay/theta", "/dsreplay/mode", "/dsreplay/xdot_d"


def field_polishing(x: FloatArray, theta: FloatArray) -> FloatArray:
    """Eq. 3 on the limit cycle r' = -RATE (r - RADIUS), angle' = OMEGA, norm-clipped.

    ``x`` (..., 2), ``theta`` (..., 5), broadcast."""
    cx, cy, a, b, phi = (theta[..., i] for i in range(5))
    c, s = np.cos(phi), np.sin(phi)
    dx, dy = x[..., 0] - cx, x[..., 1] - cy
    # z = diag(1/a, 1/b) R(phi)^T (x - c)
    z1 = (c * dx + s * dy) / a
    z2 = (-s * dx + c * dy) / b
    r = np.maximum(np.hypot(z1, z2), 1e-12)
    # zdot in polar form: rdot = -RATE (r - RADIUS), angular rate OMEGA
    g = -RATE * (r - RADIUS) / r
    w1 = g * z1 - OMEGA * z2
    w2 = g * z2 + OMEGA * z1
    # f = R(phi) diag(a, b) zdot
    v1, v2 = a * w1, b * w2
    f = np.stack((c * v1 - s * v2, s * v1 + c * v2), axis=-1)
    n = np.linalg.norm(f, axis=-1, keepdims=True)
    return np.asarray(np.where(n > VLIM, f * (VLIM / np.maximum(n, 1e-300)), f))


@dataclass(frozen=True)
class Case:
    """A generated log in memory, with everything the generator knows.

    Attributes:
        t: (N,) sample times [s from the start]; x, xdot: (N, 2) logged position/velocity.
        force: (N, 3) the logged force [N].
        theta: (N, 5) the robot's Theta at each sample (the one its DS used).
        t_updates, theta_updates: the law's update times [s] and Theta after each update;
            gate: (U,) whether the force gate was on at each update; cost: (U,) J.
        intent: Theta* (5,); theta0: Theta(0); lower, upper: bounds.
        interactions, holds: the human's intervals [s] (pushing toward the intent / holding
            the robot still).
        hyper: the law's settings (dsreplay's ``[adaptation]`` keys).
        truth: the ``dsreplay.ground_truth`` record.
    """

    t: FloatArray
    x: FloatArray
    xdot: FloatArray
    force: FloatArray
    theta: FloatArray
    t_updates: FloatArray
    theta_updates: FloatArray
    gate: NDArray[np.bool_]
    cost: FloatArray
    intent: FloatArray
    theta0: FloatArray
    lower: FloatArray
    upper: FloatArray
    interactions: tuple[tuple[float, float], ...]
    holds: tuple[tuple[float, float], ...]
    alpha: float
    hyper: dict[str, Any]
    truth: dict[str, Any] = field(default_factory=dict)

    def theta_at(self, t: float) -> FloatArray:
        """Theta in force at time ``t`` (after the updates up to ``t``)."""
        i = int(np.searchsorted(self.t_updates, t + 1e-9, side="right")) - 1
        return (self.theta0 if i < 0 else self.theta_updates[i]).copy()

    def config(self) -> dict[str, Any]:
        """The ``dsreplay.config`` record: the robot's own task and law."""
        return {
            "streams": {"pose": POSE, "twist": TWIST, "wrench": WRENCH, "axes": ["x", "y"],
                        "theta": THETA_T, "mode": MODE_T, "xdot_d": XDOT_D_T},
            "task": {"kind": "polishing",
                     "ds": {"omega": OMEGA, "convergence_rate": RATE, "radius": RADIUS,
                            "velocity_limit": VLIM},
                     "params": {n: {"init": float(self.theta0[i]), "min": float(self.lower[i]),
                                    "max": float(self.upper[i]), "adapt": True}
                                for i, n in enumerate(NAMES)}},
            "adaptation": dict(self.hyper),
        }


class _Law:
    """Eqs. 4-7 online: every dt, K samples spanning ``window`` (linear interpolation of the
    measured history, clamped to its first sample), per-sample cost, central differences in
    normalised u, the step epsilon * grad * dt in u, clamped to [0, 1]."""

    def __init__(self, theta0: FloatArray, lower: FloatArray, upper: FloatArray,
                 hyper: Mapping[str, Any]) -> None:
        self.theta = theta0.astype(np.float64).copy()
        self.lo, self.span = lower, upper - lower
        self.eps, self.h = float(hyper["epsilon"]), float(hyper["h"])
        self.dt, self.K = float(hyper["dt"]), int(hyper["samples"])
        self.offsets = -(float(hyper["window"]) / self.K if self.K > 1 else 0.0) * np.arange(
            self.K)
        self.thr = float(hyper["force_threshold"])

    def update(self, tq: float, ts: FloatArray, xs: FloatArray, vs: FloatArray,
               force_norm: float) -> tuple[bool, float]:
        times = np.maximum(tq + self.offsets, ts[0])
        xk = np.stack([np.interp(times, ts, xs[:, j]) for j in range(2)], axis=-1)  # (K, 2)
        vk = np.stack([np.interp(times, ts, vs[:, j]) for j in range(2)], axis=-1)
        e = field_polishing(xk, self.theta[None, :]) - vk  # Eq. 4: e_k
        cost = 0.5 * float(np.sum(e * e)) / self.K  # J = mean_k 1/2 |e_k|^2
        grad = np.zeros(5)
        for i in range(5):  # Eq. 6 in u: perturb theta_i by +-h (max_i - min_i)
            tp, tm = self.theta.copy(), self.theta.copy()
            tp[i] += self.h * self.span[i]
            tm[i] -= self.h * self.span[i]
            d = (field_polishing(xk, tp[None, :]) - field_polishing(xk, tm[None, :])) / (
                2 * self.h)
            grad[i] = float(np.sum(e * d)) / self.K  # Eq. 5, per sample
        gate = force_norm > self.thr
        if gate:  # Eq. 7 in u, clamped to [0, 1]
            u = (self.theta - self.lo) / self.span - self.eps * grad * self.dt
            self.theta = self.lo + np.clip(u, 0.0, 1.0) * self.span
        return gate, cost


def _inside(t: float, spans: Sequence[tuple[float, float]]) -> bool:
    return any(a <= t <= b for a, b in spans)


def expressed_names(intent: FloatArray, theta0: FloatArray) -> list[str]:
    """What a moving human demonstrates on the polishing ellipse: every parameter, except
    phi when the intended ellipse is a circle (phi is then not identifiable)."""
    out = list(NAMES)
    if abs(intent[2] - intent[3]) < 1e-3 * max(intent[2], intent[3]):
        out.remove("phi")
    return out


def polishing_case(*, intent: Mapping[str, float] | Sequence[float],
                   theta0: Mapping[str, float] | Sequence[float] | None = None,
                   duration: float, rate: float = 100.0,
                   interactions: Sequence[tuple[float, float]],
                   epsilon: float, h: float = 0.01, window: float, samples: int,
                   dt: float, alpha: float = 0.6, noise_std: float = 0.0,
                   lag_tau: float = 0.0, force: float = 15.0, adapt: bool = True,
                   seed: int = 0, holds: Sequence[tuple[float, float]] = (),
                   lower: Sequence[float] | None = None,
                   upper: Sequence[float] | None = None, k_h: float = 150.0) -> Case:
    """Simulate a polishing robot adapting online while a human of Eq. 8 pushes.

    ``intent`` / ``theta0``: name -> value over the defaults (or 5 values). During
    ``interactions`` the human blends ``alpha`` of the intended field into the motion and
    presses with ``force`` N (above the gate of 10 N); during ``holds`` (which may lie inside
    an interaction) the robot is held still. ``noise_std`` [m/s]: white eta of Eq. 8;
    ``lag_tau`` [s]: first-order lag of the velocity. ``adapt = False``: the robot's law never
    steps (but the log still embeds it, so a replay adapts). ``k_h`` [N s/m]: the in-plane
    force per unit of velocity the human imposes (0: the human only presses down).
    """
    th0 = _theta(theta0, THETA0)
    star = _theta(intent, th0)
    lo = np.asarray(lower if lower is not None else LOWER, dtype=np.float64)
    hi = np.asarray(upper if upper is not None else UPPER, dtype=np.float64)
    hyper = {"epsilon": float(epsilon), "h": float(h), "window": float(window),
             "samples": int(samples), "dt": float(dt), "force_threshold": FORCE_THRESHOLD,
             "normalize": True, "cost": "per-sample"}
    rng = np.random.default_rng(seed)
    n = round(duration * rate) + 1
    step = 1.0 / rate
    t = np.arange(n) * step
    law = _Law(th0, lo, hi, hyper)
    x = np.array([th0[0] + RADIUS * th0[2] * np.cos(th0[4]),
                  th0[1] + RADIUS * th0[2] * np.sin(th0[4])])
    v = np.zeros(2)
    X, V = np.empty((n, 2)), np.empty((n, 2))
    F = np.zeros((n, 3))
    TH = np.empty((n, 5))
    tu: list[float] = []
    thu: list[FloatArray] = []
    gates: list[bool] = []
    costs: list[float] = []
    eta = rng.normal(0.0, noise_std, (n, 2)) if noise_std > 0 else np.zeros((n, 2))
    f_noise = rng.normal(0.0, 0.2, (n, 3))
    n_up = 0
    for i in range(n):
        ti = float(t[i])
        f_r = field_polishing(x, law.theta)
        pushing = _inside(ti, interactions)
        holding = _inside(ti, holds)
        if holding:
            target = np.zeros(2)
        elif pushing:
            target = (1 - alpha) * f_r + alpha * field_polishing(x, star)  # Eq. 8
        else:
            target = f_r
        if lag_tau > 0 and not holding:
            v = v + (target - v) * min(1.0, step / lag_tau)
        else:
            v = target.copy()
        vi = v + eta[i] if not holding else v
        X[i], V[i], TH[i] = x, vi, law.theta
        if pushing or holding:
            push = np.zeros(3)
            push[:2] = k_h * (vi - f_r)
            push[2] = -force
            norm = float(np.linalg.norm(push))
            F[i] = push * (max(norm, force) / norm)
        F[i] += f_noise[i]
        t_next = (n_up + 1) * law.dt
        if ti >= t_next - 1e-9:
            n_up += 1
            if adapt:
                g, c = law.update(t_next, t[: i + 1], X[: i + 1], V[: i + 1],
                                  float(np.linalg.norm(F[i])))
            else:
                g, c = False, float("nan")
            tu.append(t_next)
            thu.append(law.theta.copy())
            gates.append(g)
            costs.append(c)
        x = x + vi * step
    truth = {
        "param_names": list(NAMES),
        "segments": [{"t_start": float(a), "t_end": float(b), "theta_star": star.tolist(),
                      "alpha": float(alpha),
                      "hold_still": any(ha <= a and b <= hb for ha, hb in holds),
                      "expressed": expressed_names(star, th0), "mode": None}
                     for a, b in interactions],
        "theta0": th0.tolist(),
        "simulator": "tests/truthgen.py",
        "rate": float(rate), "seed": int(seed), "lag_tau": float(lag_tau),
        "noise_std": float(noise_std),
    }
    return Case(t, X, V, F, TH, np.asarray(tu), np.asarray(thu).reshape(-1, 5),
                np.asarray(gates, dtype=bool), np.asarray(costs), star, th0, lo, hi,
                tuple((float(a), float(b)) for a, b in interactions),
                tuple((float(a), float(b)) for a, b in holds), float(alpha), hyper, truth)


def _theta(values: Mapping[str, float] | Sequence[float] | None, base: FloatArray
           ) -> FloatArray:
    out = base.astype(np.float64).copy()
    if values is None:
        return out
    if isinstance(values, Mapping):
        for k, val in values.items():
            out[NAMES.index(k)] = float(val)
        return out
    return np.asarray(values, dtype=np.float64).reshape(5).copy()


def write_case(case: Case, path: str | Path, fmt: str = "mcap", *,
               embed_config: bool = True) -> Path:
    """Write ``case`` as a log (dsreplay.writers) with the config and truth records."""
    t = case.t + T0
    n = t.size
    pos = np.zeros((n, 3))
    pos[:, :2] = case.x
    pos[:, 2] = 0.10
    vel = np.zeros((n, 3))
    vel[:, :2] = case.xdot
    xd = np.zeros((n, 3))
    xd[:, :2] = field_polishing(case.x, case.theta)
    topics = [
        TopicData(POSE, "geometry_msgs/msg/PoseStamped", t, {"position": pos}, "lwr_base"),
        TopicData(TWIST, "geometry_msgs/msg/TwistStamped", t, {"linear": vel}, "lwr_base"),
        TopicData(WRENCH, "geometry_msgs/msg/WrenchStamped", t, {"force": case.force},
                  "lwr_base"),
        TopicData(THETA_T, "std_msgs/msg/Float64MultiArray", t,
                  {"data": case.theta, "label": ",".join(NAMES)}),
        TopicData(MODE_T, "std_msgs/msg/Int32", t, {"data": np.zeros(n, dtype=np.int64)}),
        TopicData(XDOT_D_T, "geometry_msgs/msg/TwistStamped", t, {"linear": xd}, "lwr_base"),
    ]
    meta = {"dsreplay.ground_truth": {"json": json.dumps(case.truth)}}
    if embed_config:
        meta["dsreplay.config"] = {"json": json.dumps(case.config())}
    return write_log(path, topics, format=fmt, metadata=meta)  # type: ignore[arg-type]
