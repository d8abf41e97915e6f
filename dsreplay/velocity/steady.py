"""Steady-state Kalman filter and RTS smoother as linear recursive filters (the fast path).

With regular sampling (constant dt) the covariance recursion of the Kalman filter converges
to the stabilising solution of the discrete algebraic Riccati equation (DARE) for the prior
covariance ``P = P_k|k-1``::

    P = F P F^T - F P H^T (H P H^T + R)^-1 H P F^T + Q

solved with ``scipy.linalg.solve_discrete_are(F^T, H^T, Q, R)``. From it::

    S   = H P H^T + R                      innovation variance
    K   = P H^T S^-1                       steady-state Kalman gain
    P+  = (I - K H) P (I - K H)^T + K R K^T    posterior covariance P_k|k
    A   = (I - K H) F                      closed-loop filter matrix
    G   = P+ F^T P^-1                      steady-state RTS smoother gain
    Ps  = G Ps G^T + P+ - G P G^T          smoothed covariance (discrete Lyapunov equation)

(``G`` is filterpy's ``rts_smoother`` gain ``K[k] = P[k] F^T inv(Pp[k])`` with
``P[k] = P+`` and ``Pp[k] = F P[k] F^T + Q = P``.) The filter and the smoother are then the
linear time-invariant recursions::

    forward   x_k = A x_{k-1} + K z_k                         (k = 0 .. N-1)
    backward  xs_k = G xs_{k+1} + (I - G F) x_k,  xs_{N-1} = x_{N-1}   (k = N-2 .. 0)

Each is a vector recursion ``s_k = M s_{k-1} + u_k`` whose transfer function is
``(I - M z^-1)^-1 = N(z^-1) / a(z^-1)`` with ``a`` the characteristic polynomial of M and
``N(z^-1) = sum_m B_m z^-m`` its adjugate, both from the Faddeev-LeVerrier recursion. It runs
as a short matrix FIR (``B_m``) followed by one all-pole ``scipy.signal.lfilter(1, a)`` per
state -- vectorised C loops instead of a Python loop per sample.

Everything here is in per-step units (dt = 1, states ``[s, s' dt, s'' dt^2]``, see
``_model.scaling``), where F has entries ``1/(j-i)!`` and the DARE is well conditioned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov
from scipy.signal import lfilter

from dsreplay.velocity._model import measurement_matrix, process_noise, transition_matrix

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SteadyState:
    """Steady-state matrices of the n-integrator model at dt = 1 (see the module docstring).

    Attributes:
        F, Q: transition and process noise at dt = 1.
        P_prior: DARE solution P_k|k-1.
        P_post: posterior covariance P_k|k.
        P_smooth: smoothed covariance (far from both ends of the record).
        K: (n,) Kalman gain; A: closed-loop matrix (I - K H) F; G: RTS gain.
        S: innovation variance H P H^T + R.
    """

    F: FloatArray
    Q: FloatArray
    P_prior: FloatArray
    P_post: FloatArray
    P_smooth: FloatArray
    K: FloatArray
    A: FloatArray
    G: FloatArray
    S: float


def steady_state(n: int, q: float, r: float) -> SteadyState:
    """Solve the DARE for the n-integrator chain with spectral density q (per-step units), R = r.

    The DARE is solved for ``P / r`` (so ``R = 1`` and ``Q / r`` is the squared tracking index
    times a constant matrix), then rescaled.
    """
    F = transition_matrix(n, 1.0)
    Q = process_noise(n, 1.0, q)
    H = measurement_matrix(n)
    P = r * solve_discrete_are(F.T, H.T, Q / r, np.ones((1, 1)))
    P = 0.5 * (P + P.T)
    S = float(P[0, 0] + r)
    K = P[:, 0] / S
    I_KH = np.eye(n) - np.outer(K, H[0])
    P_post = I_KH @ P @ I_KH.T + r * np.outer(K, K)
    A = I_KH @ F
    G = np.linalg.solve(P, F @ P_post).T
    P_smooth = solve_discrete_lyapunov(G, P_post - G @ P @ G.T)
    return SteadyState(F=F, Q=Q, P_prior=P, P_post=P_post, P_smooth=0.5 * (P_smooth + P_smooth.T),
                       K=K, A=A, G=G, S=S)


def transfer_polynomials(M: FloatArray) -> tuple[FloatArray, list[FloatArray]]:
    """``(I - M z^-1)^-1 = (sum_m B_m z^-m) / a(z^-1)`` by Faddeev-LeVerrier.

    Returns ``a = [1, c_1, ..., c_n]`` (characteristic polynomial of M) and the n matrix taps
    ``B_0 = I``, ``B_m = M B_{m-1} + c_m I``.
    """
    n = M.shape[0]
    I = np.eye(n)
    a = np.ones(n + 1)
    taps = [I]
    B = I
    for k in range(1, n + 1):
        a[k] = -np.trace(M @ B) / k
        if k < n:
            B = M @ B + a[k] * I
            taps.append(B)
    return a, taps


def linear_recursion(M: FloatArray, U: FloatArray) -> FloatArray:
    """``s_k = M s_{k-1} + U_k`` for k = 0 .. L-1 with ``s_{-1} = 0`` (U is (L, n)).

    A nonzero start ``s_{-1}`` is folded in by the caller as ``U_0 += M s_{-1}``.
    """
    a, taps = transfer_polynomials(M)
    v = U @ taps[0].T
    for m in range(1, len(taps)):
        v[m:] += U[:-m] @ taps[m].T
    out = lfilter(np.ones(1), a, np.ascontiguousarray(v.T), axis=-1)
    return np.ascontiguousarray(np.asarray(out, dtype=np.float64).T)


def steady_filter(ss: SteadyState, z: FloatArray, x_prev: FloatArray) -> FloatArray:
    """Posterior means ``x_k = A x_{k-1} + K z_k`` for z (L,), from ``x_{-1} = x_prev``."""
    U = np.outer(z, ss.K)
    U[0] += ss.A @ x_prev
    return linear_recursion(ss.A, U)


def steady_smoother(ss: SteadyState, xf: FloatArray) -> FloatArray:
    """Smoothed means ``xs_k = G xs_{k+1} + (I - G F) x_k`` from filtered means xf (L, n).

    ``xs_{L-1} = x_{L-1}`` (the smoother starts from the last filtered estimate).
    """
    n = xf.shape[1]
    W = np.eye(n) - ss.G @ ss.F
    U = xf[::-1] @ W.T
    U[0] = xf[-1]
    return np.ascontiguousarray(linear_recursion(ss.G, U)[::-1])
