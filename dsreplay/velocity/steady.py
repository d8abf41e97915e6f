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

Both run as ``scipy.signal.lfilter`` passes (compiled loops instead of a Python loop per
sample; :func:`lfilter` is scipy's direct form II transposed, operation for operation, so that
the fit does not import scipy.signal: tests/test_velocity.py holds it bit-equal to scipy's), in
innovations form, which is exact algebra and keeps double precision when the poles
of A are close to 1 (heavy smoothing at 1 kHz), where a direct-form realisation of the state
transfer functions loses digits:

* forward (:func:`steady_filter`): the innovations ``y_k = z_k - H F x_{k-1}`` obey
  ``a(z^-1) y = (1 - z^-1)^n z`` (matrix determinant lemma; ``a`` = characteristic polynomial
  of A), one all-pole lfilter on the n-th difference of z; the states follow from z and y
  through the observability matrix, without a recursion;
* backward (:func:`steady_smoother`): the modified Bryson-Frazier form of the same RTS
  smoother, ``lambda_{k-1} = A^T lambda_k - F^T H^T S^-1 y_k``, ``xs_k = x_k - P+ lambda_k``,
  driven by the scalar innovation: one SISO lfilter per state.

The RTS form with G runs as a vector recursion ``s_k = M s_{k-1} + u_k`` with
``(I - M z^-1)^-1 = N(z^-1) / a(z^-1)`` (characteristic polynomial and adjugate from the
Faddeev-LeVerrier recursion) in :func:`steady_smoother_rts`; the tests check the two forms
agree.

Everything here is in per-step units (dt = 1, states ``[s, s' dt, s'' dt^2]``, see
``_model.scaling``), where F has entries ``1/(j-i)!`` and the DARE is well conditioned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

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
    from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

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


def siso_numerators(M: FloatArray, b: FloatArray, out: FloatArray | None = None) -> FloatArray:
    """Numerators of ``s_k = M s_{k-1} + b u_k`` from a scalar input u: row i holds the taps of
    ``s_i = (sum_m (O B_m b)_i z^-m) / a(z^-1) u`` with O = ``out`` (identity by default)."""
    _, taps = transfer_polynomials(M)
    O = np.eye(M.shape[0]) if out is None else out
    return np.stack([O @ B @ b for B in taps], axis=1)


def lfilter(b: FloatArray, a: FloatArray, x: FloatArray,
            zi: FloatArray | None = None) -> FloatArray:
    """``scipy.signal.lfilter(b, a, x, zi=zi)[0]`` (or without ``zi``) for a 1-D float64 x.

    FIR (``len(a) == 1``) as scipy does it, ``np.convolve``; IIR in scipy's direct form II
    transposed (:func:`~dsreplay.velocity._loops.lfilter_iir`, compiled)."""
    bb = np.asarray(b, dtype=np.float64)
    aa = np.asarray(a, dtype=np.float64)
    xx = np.asarray(x, dtype=np.float64)
    if aa.shape[0] == 1:
        out = np.convolve(bb / aa[0], xx)
        if zi is not None:
            out[: zi.shape[0]] += zi
        return out[: xx.shape[0]]
    from dsreplay.velocity import _loops

    nz = max(aa.shape[0], bb.shape[0]) - 1
    z0 = np.zeros(nz) if zi is None else np.asarray(zi, dtype=np.float64)
    if z0.shape != (nz,):
        raise ValueError(f"zi must have shape ({nz},), got {z0.shape}")
    return np.asarray(_loops.lfilter_iir(bb, aa, np.ascontiguousarray(xx), z0))


def lfiltic(b: FloatArray, a: FloatArray, y: FloatArray) -> FloatArray:
    """``scipy.signal.lfiltic(b, a, y)`` (no past inputs): the initial state of
    :func:`lfilter` that reproduces the past outputs ``y`` (most recent first)."""
    N, M = a.shape[0] - 1, b.shape[0] - 1
    yy = np.zeros(max(N, y.shape[0]))
    yy[: y.shape[0]] = y
    xx = np.zeros(M)
    zi = np.zeros(max(M, N))
    for m in range(M):
        zi[m] = np.sum(b[m + 1:] * xx[: M - m], axis=0)
    for m in range(N):
        zi[m] -= np.sum(a[m + 1:] * yy[: N - m], axis=0)
    if a[0] != 1.0:
        zi /= a[0]
    return zi




def linear_recursion(M: FloatArray, U: FloatArray) -> FloatArray:
    """``s_k = M s_{k-1} + U_k`` for k = 0 .. L-1 with ``s_{-1} = 0``; U and s are rows (n, L).

    The matrix FIR ``sum_m B_m U_{k-m}`` runs as n^2 scalar FIR lfilters, then one all-pole
    lfilter ``1/a`` per row. A nonzero start ``s_{-1}`` is folded in as ``U_0 += M s_{-1}``.
    """
    a, taps = transfer_polynomials(M)
    n = M.shape[0]
    v = np.zeros_like(U)
    for i in range(n):
        for j in range(n):
            tij = np.array([B[i, j] for B in taps])
            if np.any(tij != 0.0):
                v[i] += lfilter(tij, np.ones(1), U[j])
    return np.stack([lfilter(np.ones(1), a, row) for row in v])


def steady_filter(ss: SteadyState, z: FloatArray, x_prev: FloatArray,
                  out: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Posterior means ``x_k = A x_{k-1} + K z_k`` (rows (n, L)) and innovations y (L,).

    Computed in innovations form, which keeps full precision with poles close to 1:

    1. Innovations ``y_k = z_k - H F x_{k-1}``. By the matrix determinant lemma
       ``1 - z^-1 H F (I - A z^-1)^-1 K = det(I - F z^-1) / det(I - A z^-1)``, so
       ``a(z^-1) y = (1 - z^-1)^n z`` with ``a`` the characteristic polynomial of A: the n-th
       difference of z (exact integer taps, small numbers) through one all-pole ``lfilter``.
       The first n innovations come from the recursion itself (started from
       ``x_{-1} = x_prev``) and set the filter's initial conditions (``lfiltic``).
    2. States from z and y, without recursion: ``H x_k = z_k - (1 - K_0) y_k`` and, for j >= 1,
       ``H F^j x_k = z_{k+j} - y_{k+j} - sum_{i=1}^{j-1} (H F^(j-i) K) y_{k+i}``, so
       ``x_k = O^-1 [H F^j x_k]_j`` with the observability matrix ``O = [H F^j]_j``; the last
       n - 1 samples by ``x_k = F x_{k-1} + K y_k``.

    ``out`` (n, L), if given, receives the states.
    """
    n = ss.A.shape[0]
    L = z.shape[0]
    HF = ss.F[0]
    y = np.empty(L)
    xs = np.empty((n, L)) if out is None else out
    head = L if 2 * n >= L else n
    x = np.array(x_prev, dtype=np.float64)
    for k in range(head):
        y[k] = z[k] - HF @ x
        x = ss.F @ x + ss.K * y[k]
        xs[:, k] = x
    if head == L:
        return xs, y
    a, _ = transfer_polynomials(ss.A)
    # n-th difference first (small numbers), then the all-pole part 1/a
    zi = lfiltic(np.ones(1), a, y[n - 1::-1])
    y[n:] = lfilter(np.ones(1), a, np.diff(z, n=n), zi)
    # m[j][k] = H F^j x_k for k = 0 .. L-n
    Lm = L - n + 1
    powers = [np.linalg.matrix_power(ss.F, j) for j in range(n)]
    c = [float(Fj[0] @ ss.K) for Fj in powers]
    O_inv = np.linalg.inv(np.stack([Fj[0] for Fj in powers]))
    from dsreplay.velocity import _loops

    # m[j][k] = z, y combined as above, then x_k = O^-1 m[:, k] (one compiled pass)
    _loops.observe_states(np.ascontiguousarray(z), y, float(1.0 - ss.K[0]),
                          np.array(c, dtype=np.float64), np.ascontiguousarray(O_inv), xs, Lm)
    x = xs[:, Lm - 1].copy()
    for k in range(Lm, L):
        x = ss.F @ x + ss.K * y[k]
        xs[:, k] = x
    return xs, y


def steady_smoother(ss: SteadyState, xf: FloatArray, y: FloatArray,
                    out: FloatArray | None = None) -> FloatArray:
    """RTS-smoothed means (rows (n, L)) from filtered rows xf and innovations y (L,).

    Implemented in the equivalent innovations form (modified Bryson-Frazier, Bierman 1973):
    with ``lambda_{L-1} = 0`` and, for k = L-1 .. 1,

        lambda_{k-1} = A^T lambda_k - F^T H^T S^-1 y_k,        xs_k = x_k - P+ lambda_k

    which gives the same means as the RTS recursion ``xs_k = x_k + G (xs_{k+1} - F x_k)`` (see
    :func:`steady_smoother_rts`) but is driven by the scalar innovation, so each state's
    correction ``(P+ lambda)_i`` is one SISO lfilter over the reversed innovations. ``out``
    (n, L), if given, receives the result (it may be ``xf`` itself).
    """
    n, L = xf.shape
    a, _ = transfer_polynomials(ss.A.T)
    b = -ss.F[0] / ss.S
    num = siso_numerators(ss.A.T, b, out=ss.P_post)
    r = np.empty(L)
    r[0] = 0.0
    r[1:] = y[:0:-1]
    res = np.empty_like(xf) if out is None else out
    for i in range(n):
        np.subtract(xf[i], lfilter(num[i], a, r)[::-1], out=res[i])
    return res


def steady_smoother_rts(ss: SteadyState, xf: FloatArray) -> FloatArray:
    """RTS form ``xs_k = G xs_{k+1} + (I - G F) x_k``, ``xs_{L-1} = x_{L-1}``, rows (n, L).

    The vector recursion in reversed time (:func:`linear_recursion`); slower than
    :func:`steady_smoother` (n^2 FIR filters), kept as its cross-check.
    """
    n = xf.shape[0]
    W = np.eye(n) - ss.G @ ss.F
    rev = np.ascontiguousarray(xf[:, ::-1])
    U = np.zeros_like(rev)
    for i in range(n):
        for j in range(n):
            U[i] += W[i, j] * rev[j]
    U[:, 0] = xf[:, -1]
    return np.ascontiguousarray(linear_recursion(ss.G, U)[:, ::-1])
