"""The adaptation law, Eqs. 4-7, one update at a time (the reference implementation).

At an update time t the law looks at K samples x_k = x_r(t - k * window / K) and
v_k = xdot_r(t - k * window / K), k = 0..K-1, and the active mode's parameters Theta:

- Eq. 4: e_k = f(x_k; Theta) - v_k, e = mean_k e_k.
- Eq. 6: df_k/dtheta_i ~ (f(x_k; theta_i + h) - f(x_k; theta_i - h)) / 2h, for every adapted
  parameter, all 2q+1 parameter sets at all K points in one vectorised DS call.
- Eq. 5: dJ/dtheta_i = e^T mean_k df_k/dtheta_i (``mean-error``) or
  mean_k e_k^T df_k/dtheta_i (``per-sample``).
- Eq. 7: theta_i <- theta_i - epsilon * dJ/dtheta_i * dt, only while the force gate is on
  (``step = "per-update"``: without the factor dt, as the authors' implementation).

With ``normalize`` the derivative and the step are taken in u = (theta - min) / (max - min):
the perturbation is theta_i +- h (max_i - min_i), and the step in theta is scaled back by
(max_i - min_i); theta is clamped to its bounds (u to [0, 1]) in either case.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.ds.base import Task
from dsreplay.ds.params import Parameters

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StepResult:
    """One update of the law.

    Attributes:
        theta: Theta after the update (p,).
        error: e of Eq. 4 (m,).
        cost: J (in the chosen cost form).
        grad: dJ/dTheta in the step's coordinates (p,); zero for parameters not adapted.
        S: Eq. 11 with alpha = 1: mean_k df_k/dTheta (m, p), in the step's coordinates.
        info: the cost's Gauss-Newton matrix (p, p): S^T S for ``mean-error``,
            mean_k (df_k/dTheta)^T (df_k/dTheta) for ``per-sample`` (Eq. 12's S^T S).
    """

    theta: FloatArray
    error: FloatArray
    cost: float
    grad: FloatArray
    S: FloatArray
    info: FloatArray


def coordinate_scale(params: Parameters, hyper: Hyperparameters) -> FloatArray:
    """d theta / d (step coordinate): max - min when normalising, 1 in raw units."""
    if hyper.normalize:
        return params.span.copy()
    return np.ones(params.p)


def sample_offsets(hyper: Hyperparameters) -> FloatArray:
    """Eq. 4: the K sample times relative to t, -k * window / K (k = 0..K-1)."""
    return -hyper.spacing * np.arange(hyper.samples, dtype=np.float64)


def window_gradient(task: Task, theta: FloatArray, mode: int, xk: FloatArray, vk: FloatArray,
                    params: Parameters, hyper: Hyperparameters,
                    scale: FloatArray) -> StepResult:
    """Eqs. 4-6 at one update: error, cost, gradient, S and the information matrix.

    ``xk`` and ``vk`` are (K, m) window samples; ``theta`` is the whole Theta (p,).
    The returned ``theta`` is the input (no step taken).
    """
    m_spec = task.modes[mode]
    idx = np.asarray(m_spec.index)
    local = np.flatnonzero(params.adapt[idx])  # adapted parameters, in mode-local positions
    q = local.size
    th_m = theta[idx]
    sets = np.tile(th_m, (2 * q + 1, 1))
    steps = hyper.h * scale[idx[local]]
    rows = np.arange(q)
    sets[1 + 2 * rows, local] += steps
    sets[2 + 2 * rows, local] -= steps
    F = m_spec.ds(xk[:, None, :], sets[None, :, :])  # (K, 2q+1, m): one vectorised call
    E = F[:, 0, :] - vk  # Eq. 4: e_k
    D = (F[:, 1::2, :] - F[:, 2::2, :]) / (2.0 * hyper.h)  # Eq. 6: (K, q, m)
    e = E.mean(axis=0)
    K = xk.shape[0]
    if hyper.cost == "mean-error":
        cost = 0.5 * float(e @ e)
        g = np.einsum("m,kqm->q", e, D) / K  # Eq. 5
    else:
        cost = 0.5 * float(np.einsum("km,km->", E, E)) / K
        g = np.einsum("km,kqm->q", E, D) / K
    p = params.p
    cols = idx[local]
    grad = np.zeros(p)
    grad[cols] = g
    S = np.zeros((task.dim, p))
    S[:, cols] = D.mean(axis=0).T  # Eq. 11 (alpha = 1)
    info = np.zeros((p, p))
    if hyper.cost == "mean-error":
        sub = S[:, cols]
        info[np.ix_(cols, cols)] = sub.T @ sub
    else:
        info[np.ix_(cols, cols)] = np.einsum("kqm,krm->qr", D, D) / K
    return StepResult(theta.copy(), e, cost, grad, S, info)


def apply_step(theta: FloatArray, grad: FloatArray, params: Parameters,
               hyper: Hyperparameters, scale: FloatArray) -> FloatArray:
    """Eq. 7: theta <- theta - epsilon * dJ/dtheta * dt (in u when normalising), clamped;
    ``step = "per-update"`` drops the factor dt."""
    new = theta - hyper.epsilon * grad * hyper.step_factor * scale
    return np.asarray(np.clip(new, params.lower, params.upper), dtype=np.float64)


def law_step(task: Task, theta: FloatArray, mode: int, xk: FloatArray, vk: FloatArray,
             gate: bool, params: Parameters, hyper: Hyperparameters,
             scale: FloatArray) -> StepResult:
    """One full update (Eqs. 4-7): the step is taken only while the gate is on."""
    r = window_gradient(task, theta, mode, xk, vk, params, hyper, scale)
    if not gate:
        return r
    new = apply_step(theta, r.grad, params, hyper, scale)
    return StepResult(new, r.error, r.cost, r.grad, r.S, r.info)
