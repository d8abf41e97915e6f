"""Exact time-varying Kalman filter and RTS smoother, compiled with numba.

The same recursions as filterpy's ``KalmanFilter.predict``/``update`` (Joseph form) and
``KalmanFilter.rts_smoother``, specialised to a scalar measurement ``H = [1, 0, ..., 0]`` and
an n-integrator chain (n <= 4) whose F(dt) and Q(dt) are rebuilt from every dt (see
:mod:`dsreplay.velocity._model`). A NaN measurement is a missing sample: predict only.

Also :func:`lfilter_iir`, scipy's ``lfilter`` loop for the steady-state path (without
importing scipy.signal).

Used for irregular sampling, for the exact head of the steady-state path (until the Riccati
recursion has converged to the DARE solution) and for the likelihood in noise estimation.
``tests/test_velocity.py`` checks it against filterpy.

Callers pass time in units of the nominal sample interval (see ``_model.scaling``), which is
the same model in better-conditioned units.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dsreplay.aot import Kernels

KERNELS = Kernels(__name__)
njit = KERNELS.jit  # numba.njit, or the kernels compiled ahead of time (dsreplay.aot)

_FACT = np.array([1.0, 1.0, 2.0, 6.0, 24.0, 120.0, 720.0, 5040.0])


@njit(cache=True, nogil=True)  # type: ignore[misc]
def _fill_fq(F: Any, Q: Any, n: int, dt: float, q: float) -> None:
    for i in range(n):
        for j in range(n):
            F[i, j] = dt ** (j - i) / _FACT[j - i] if j >= i else 0.0
            p = 2 * n - 1 - i - j
            Q[i, j] = q * dt**p / (_FACT[n - 1 - i] * _FACT[n - 1 - j] * p)


@njit(cache=True, nogil=True)  # type: ignore[misc]
def _fill_f(F: Any, n: int, dt: float) -> None:
    """F(dt) alone, entry for entry as :func:`_fill_fq` computes it."""
    for i in range(n):
        for j in range(n):
            F[i, j] = dt ** (j - i) / _FACT[j - i] if j >= i else 0.0


@njit(cache=True, nogil=True)  # type: ignore[misc]
def _solve_into(A: Any, B: Any, X: Any, n: int, M: Any, R: Any) -> None:
    """X = A^-1 B (n x n), Gaussian elimination with partial pivoting on copies of A and B in
    the work arrays M and R (n x n, allocated once by the caller)."""
    for i in range(n):
        for j in range(n):
            M[i, j] = A[i, j]
            R[i, j] = B[i, j]
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[piv, c]):
                piv = r
        if piv != c:
            for j in range(n):
                M[c, j], M[piv, j] = M[piv, j], M[c, j]
                R[c, j], R[piv, j] = R[piv, j], R[c, j]
        for r in range(c + 1, n):
            f = M[r, c] / M[c, c]
            for j in range(c, n):
                M[r, j] -= f * M[c, j]
            for j in range(n):
                R[r, j] -= f * R[c, j]
    for c in range(n - 1, -1, -1):
        for j in range(n):
            s = R[c, j]
            for k in range(c + 1, n):
                s -= M[c, k] * X[k, j]
            X[c, j] = s / M[c, c]


@njit(cache=True, nogil=True)  # type: ignore[misc]
def kf_forward(dt: Any, z: Any, n: int, q: float, r: float, x0: Any, P0: Any,
               want_gain: bool) -> Any:
    """Time-varying Kalman filter over z (N,), predict -> update at every sample.

    Step 0 has no prediction (x0, P0 is the prior at the first sample); step k >= 1 predicts
    with F(dt[k]), Q(dt[k]). Returns ``(xf (N, n), G (N, n, n), loglik, P_last)`` where xf are
    the posterior means, ``G[k] = P_k|k F_{k+1}^T (P_{k+1|k})^-1`` the RTS gains
    (only if ``want_gain``; G[N-1] = 0), loglik the Gaussian log-likelihood of the innovations
    and P_last the final posterior covariance.
    """
    N = z.shape[0]
    xf = np.empty((N, n))
    G = np.zeros((N if want_gain else 1, n, n))
    x = x0.copy()
    P = P0.copy()
    F = np.empty((n, n))
    Q = np.empty((n, n))
    FP = np.empty((n, n))
    Pn = np.empty((n, n))
    X = np.empty((n, n))
    Mw = np.empty((n, n))
    Rw = np.empty((n, n))
    xn = np.empty(n)
    K = np.empty(n)
    p0 = np.empty(n)
    loglik = 0.0
    for k in range(N):
        if k > 0:
            _fill_fq(F, Q, n, dt[k], q)
            for i in range(n):
                s = 0.0
                for j in range(n):
                    s += F[i, j] * x[j]
                xn[i] = s
                for j in range(n):
                    s = 0.0
                    for m in range(n):
                        s += F[i, m] * P[m, j]
                    FP[i, j] = s
            for i in range(n):
                for j in range(n):
                    s = Q[i, j]
                    for m in range(n):
                        s += FP[i, m] * F[j, m]
                    Pn[i, j] = s
            for i in range(n):
                for j in range(i):
                    a = 0.5 * (Pn[i, j] + Pn[j, i])
                    Pn[i, j] = a
                    Pn[j, i] = a
            if want_gain:
                # G_{k-1}^T = (P_{k|k-1})^-1 F P_{k-1|k-1}
                _solve_into(Pn, FP, X, n, Mw, Rw)
                for i in range(n):
                    for j in range(n):
                        G[k - 1, i, j] = X[j, i]
            for i in range(n):
                x[i] = xn[i]
                for j in range(n):
                    P[i, j] = Pn[i, j]
        zk = z[k]
        if np.isfinite(zk):
            y = zk - x[0]
            S = P[0, 0] + r
            for i in range(n):
                p0[i] = P[i, 0]
                K[i] = p0[i] / S
            for i in range(n):
                x[i] += K[i] * y
            # Joseph form (I-KH) P (I-KH)^T + K R K^T for H = e_0
            for i in range(n):
                for j in range(n):
                    P[i, j] = P[i, j] - K[i] * p0[j] - p0[i] * K[j] + K[i] * K[j] * S
            loglik += -0.5 * (np.log(2.0 * np.pi * S) + y * y / S)
        for i in range(n):
            xf[k, i] = x[i]
    return xf, G, loglik, P


@njit(cache=True, nogil=True)  # type: ignore[misc]
def rts_backward(dt: Any, xf: Any, G: Any, n: int, x_end: Any,
                 stop: int) -> Any:
    """RTS backward pass ``xs_k = xf_k + G_k (xs_{k+1} - F(dt[k+1]) xf_k)``.

    Runs for k = stop-1 .. 0 with ``xs[stop] = x_end`` (stop = N-1 and x_end = xf[N-1] for a
    plain smoother). Returns xs (stop + 1, n).
    """
    xs = np.empty((stop + 1, n))
    for i in range(n):
        xs[stop, i] = x_end[i]
    F = np.empty((n, n))
    d = np.empty(n)
    for k in range(stop - 1, -1, -1):
        _fill_f(F, n, dt[k + 1])
        for i in range(n):
            s = xs[k + 1, i]
            for j in range(n):
                s -= F[i, j] * xf[k, j]
            d[i] = s
        for i in range(n):
            s = xf[k, i]
            for j in range(n):
                s += G[k, i, j] * d[j]
            xs[k, i] = s
    return xs


@njit(cache=True, nogil=True)  # type: ignore[misc]
def riccati_settle(dt: float, n: int, q: float, r: float, P0: Any,
                   P_ss: Any, tol: float, max_steps: int) -> int:
    """Steps of the (data-free) covariance recursion until the prior equals the DARE solution.

    Returns the first k with ``|P_k|k-1 - P_ss|_ij <= tol sqrt(P_ss,ii P_ss,jj)`` for all i, j
    (k = 0 is the prior P0), or ``max_steps`` if that does not happen before.
    """
    P = P0.copy()
    F = np.empty((n, n))
    Q = np.empty((n, n))
    FP = np.empty((n, n))
    _fill_fq(F, Q, n, dt, q)
    for k in range(max_steps):
        ok = True
        for i in range(n):
            for j in range(n):
                if abs(P[i, j] - P_ss[i, j]) > tol * np.sqrt(P_ss[i, i] * P_ss[j, j]):
                    ok = False
        if ok:
            return k
        S = P[0, 0] + r
        # posterior (Joseph-equivalent for H = e_0): P - P[:,0] P[0,:] / S
        col = P[:, 0].copy()
        for i in range(n):
            for j in range(n):
                P[i, j] = P[i, j] - col[i] * col[j] / S
        for i in range(n):
            for j in range(n):
                s = 0.0
                for m in range(n):
                    s += F[i, m] * P[m, j]
                FP[i, j] = s
        for i in range(n):
            for j in range(n):
                s = Q[i, j]
                for m in range(n):
                    s += FP[i, m] * F[j, m]
                P[i, j] = s
        # keep P exactly symmetric: with the Jordan-block F an antisymmetric rounding error is
        # not damped by the recursion and would accumulate
        for i in range(n):
            for j in range(i):
                a = 0.5 * (P[i, j] + P[j, i])
                P[i, j] = a
                P[j, i] = a
    return max_steps


@njit(cache=True, nogil=True)  # type: ignore[misc]
def lfilter_iir(b: Any, a: Any, x: Any, zi: Any) -> Any:
    """``scipy.signal.lfilter(b, a, x, zi=zi)[0]`` for float64 (N,) x: scipy's direct form II
    transposed (``DOUBLE_filt``), the same operations in the same order, so bit-equal.

    b and a are zero-padded to one length nb and divided by a[0]; zi (nb - 1,) is the initial
    state d; per sample ``y = d_0 + b_0 x``, ``d_i = d_(i+1) + x b_(i+1) - y a_(i+1)``,
    ``d_(nb-2) = x b_(nb-1) - y a_(nb-1)``.
    """
    nb = max(a.shape[0], b.shape[0])
    bb = np.zeros(nb)
    aa = np.zeros(nb)
    bb[: b.shape[0]] = b
    aa[: a.shape[0]] = a
    a0 = aa[0]
    for i in range(nb):
        bb[i] /= a0
        aa[i] /= a0
    d = zi.copy()
    N = x.shape[0]
    y = np.empty(N)
    if nb == 3:  # the CV model's filters: the state in registers, the same operations
        b0, b1, b2, a1, a2 = bb[0], bb[1], bb[2], aa[1], aa[2]
        d0, d1 = d[0], d[1]
        for k in range(N):
            xn = x[k]
            yn = d0 + b0 * xn
            d0 = d1 + xn * b1 - yn * a1
            d1 = xn * b2 - yn * a2
            y[k] = yn
        return y
    if nb == 4:  # the CA model's
        b0, b1, b2, b3, a1, a2, a3 = bb[0], bb[1], bb[2], bb[3], aa[1], aa[2], aa[3]
        d0, d1, d2 = d[0], d[1], d[2]
        for k in range(N):
            xn = x[k]
            yn = d0 + b0 * xn
            d0 = d1 + xn * b1 - yn * a1
            d1 = d2 + xn * b2 - yn * a2
            d2 = xn * b3 - yn * a3
            y[k] = yn
        return y
    for k in range(N):
        xn = x[k]
        if nb > 1:
            yn = d[0] + bb[0] * xn
            for i in range(nb - 2):
                d[i] = d[i + 1] + xn * bb[i + 1] - yn * aa[i + 1]
            d[nb - 2] = xn * bb[nb - 1] - yn * aa[nb - 1]
        else:
            yn = xn * bb[0]
        y[k] = yn
    return y


@njit(cache=True, nogil=True)  # type: ignore[misc]
def observe_states(z: Any, y: Any, one_minus_k0: float, c: Any, O_inv: Any, xs: Any,
                   Lm: int) -> None:
    """States from measurements and innovations (:func:`~dsreplay.velocity.steady.
    steady_filter`, step 2), one pass: ``m_0 = z_k - (1 - K_0) y_k``, ``m_j = z_(k+j) -
    y_(k+j) - sum_(i=1)^(j-1) c_(j-i) y_(k+i)``, ``xs[i, k] = O_inv[i, 0] m_0 + sum_j
    O_inv[i, j] m_j`` (zero terms skipped) for k < Lm: numpy's operations, in its order."""
    n = xs.shape[0]
    m = np.empty(n)
    for k in range(Lm):
        m[0] = z[k] - one_minus_k0 * y[k]
        for j in range(1, n):
            mj = z[j + k] - y[j + k]
            for i in range(1, j):
                mj -= c[j - i] * y[i + k]
            m[j] = mj
        for i in range(n):
            r = m[0] * O_inv[i, 0]
            for j in range(1, n):
                if O_inv[i, j] != 0.0:
                    r += O_inv[i, j] * m[j]
            xs[i, k] = r


@njit(cache=True, nogil=True)  # type: ignore[misc]
def steady_velocity(z: Any, start: int, c: float, y: Any, a: Any, zi: Any,
                    one_minus_k0: float, cj: Any, O_inv: Any, out: Any, Lm: int,
                    xf_ends: Any, state: int) -> None:
    """The steady-state path's smoothed velocity in one compiled pass per direction: the
    operations of :func:`~dsreplay.velocity.steady.steady_filter` (innovations as the n-th
    difference of ``z[start:] - c`` through the all-pole :func:`lfilter_iir` from state
    ``zi``; the states by :func:`observe_states`) and of
    :func:`~dsreplay.velocity.steady.steady_smoother` (one SISO :func:`lfilter_iir` of the
    reversed innovations per state, :func:`steady_velocity_back`), each in numpy's order,
    without their (n, L) arrays.

    ``y`` (L,): its first n innovations given, the rest written. ``out`` (L,): the filtered
    ``state`` (per-step units; the velocity: 1 of a position model, 0 of a measured
    velocity's) for k < Lm. ``xf_ends`` (n, 2): the filtered states at k = 0 and Lm - 1."""
    n = a.shape[0] - 1
    L = y.shape[0]
    # forward: d = (n-th difference), y[n:] = lfilter([1], a, d, zi), as lfilter_iir does it
    nb = a.shape[0]
    bb = np.zeros(nb)
    bb[0] = 1.0
    aa = np.empty(nb)
    a0 = a[0]
    for i in range(nb):
        bb[i] /= a0
        aa[i] = a[i] / a0
    d = zi.copy()
    if n == 2:  # the CV model: the same operations, the state in registers
        b0, b1, b2, a1, a2 = bb[0], bb[1], bb[2], aa[1], aa[2]
        d0, d1 = d[0], d[1]
        z0 = z[start] - c
        z1 = z[start + 1] - c
        for k in range(L - 2):
            z2 = z[start + k + 2] - c
            xn = (z2 - z1) - (z1 - z0)
            yn = d0 + b0 * xn
            d0 = d1 + xn * b1 - yn * a1
            d1 = xn * b2 - yn * a2
            y[2 + k] = yn
            z0 = z1
            z1 = z2
        o10, o11 = O_inv[state, 0], O_inv[state, 1]
        zk = z[start] - c
        for k in range(Lm):
            zn = z[start + k + 1] - c
            m0 = zk - one_minus_k0 * y[k]
            m1 = zn - y[k + 1]
            if k == 0 or k == Lm - 1:
                for i in range(2):
                    r = m0 * O_inv[i, 0]
                    if O_inv[i, 1] != 0.0:
                        r += O_inv[i, 1] * m1
                    xf_ends[i, 0 if k == 0 else 1] = r
            r = m0 * o10
            if o11 != 0.0:
                r += o11 * m1
            out[k] = r
            zk = zn
        return
    w = np.empty(n + 1)
    for k in range(L - n):
        for i in range(n + 1):
            w[i] = z[start + k + i] - c
        for lev in range(n):  # np.diff applied n times
            for i in range(n - lev):
                w[i] = w[i + 1] - w[i]
        xn = w[0]
        yn = d[0] + bb[0] * xn
        for i in range(nb - 2):
            d[i] = d[i + 1] + xn * bb[i + 1] - yn * aa[i + 1]
        d[nb - 2] = xn * bb[nb - 1] - yn * aa[nb - 1]
        y[n + k] = yn
    # the states (observe_states), velocity row kept, both rows at k = 0 and Lm - 1
    m = np.empty(n)
    for k in range(Lm):
        m[0] = (z[start + k] - c) - one_minus_k0 * y[k]
        for j in range(1, n):
            mj = (z[start + j + k] - c) - y[j + k]
            for i in range(1, j):
                mj -= cj[j - i] * y[i + k]
            m[j] = mj
        if k == 0 or k == Lm - 1:
            for i in range(n):
                r = m[0] * O_inv[i, 0]
                for j in range(1, n):
                    if O_inv[i, j] != 0.0:
                        r += O_inv[i, j] * m[j]
                xf_ends[i, 0 if k == 0 else 1] = r
        r = m[0] * O_inv[state, 0]
        for j in range(1, n):
            if O_inv[state, j] != 0.0:
                r += O_inv[state, j] * m[j]
        out[k] = r


@njit(cache=True, nogil=True)  # type: ignore[misc]
def steady_velocity_back(y: Any, num: Any, at: Any, out: Any, xf_first: Any,
                         xs_first: Any, scale: float, state: int, shift: float) -> None:
    """The backward half of :func:`steady_velocity`: ``out[k] = (out[k] - lfilter(num[s],
    at, r)[L-1-k]) / scale`` for k >= 1 and s = ``state`` (``out[0]`` is left to the caller),
    with ``r = [0, y[L-1], ..., y[1]]``, ``shift`` added before the division for state 0
    (run_axis's offset c, added to state 0 alone); ``xs_first[i] = xf_first[i] -`` the last
    output of state i's filter (every state's filter runs, as steady_smoother's)."""
    n = num.shape[0]
    L = y.shape[0]
    nb = max(at.shape[0], num.shape[1])
    bb = np.zeros((n, nb))
    aa = np.zeros(nb)
    aa[: at.shape[0]] = at
    a0 = aa[0]
    for s in range(n):
        for i in range(num.shape[1]):
            bb[s, i] = num[s, i]
        for i in range(nb):
            bb[s, i] /= a0
    for i in range(nb):
        aa[i] /= a0
    if n == 2 and nb == 3:  # the CV model: both states' filters in registers
        p0, p1, p2 = bb[0, 0], bb[0, 1], bb[0, 2]
        q0, q1, q2 = bb[1, 0], bb[1, 1], bb[1, 2]
        a1, a2 = aa[1], aa[2]
        e0 = e1 = f0 = f1 = 0.0
        u = v = 0.0
        for jr in range(L):
            xn = 0.0 if jr == 0 else y[L - jr]
            u = e0 + p0 * xn
            e0 = e1 + xn * p1 - u * a1
            e1 = xn * p2 - u * a2
            v = f0 + q0 * xn
            f0 = f1 + xn * q1 - v * a1
            f1 = xn * q2 - v * a2
            k = L - 1 - jr
            if k > 0:
                if state == 0:
                    out[k] = ((out[k] - u) + shift) / scale
                else:
                    out[k] = (out[k] - v) / scale
        xs_first[0] = xf_first[0] - u
        xs_first[1] = xf_first[1] - v
        return
    d = np.zeros((n, nb - 1))
    last = np.empty(n)
    for jr in range(L):
        xn = 0.0 if jr == 0 else y[L - jr]
        for s in range(n):
            yn = d[s, 0] + bb[s, 0] * xn
            for i in range(nb - 2):
                d[s, i] = d[s, i + 1] + xn * bb[s, i + 1] - yn * aa[i + 1]
            d[s, nb - 2] = xn * bb[s, nb - 1] - yn * aa[nb - 1]
            last[s] = yn
        k = L - 1 - jr
        if k > 0:
            if state == 0:
                out[k] = ((out[k] - last[0]) + shift) / scale
            else:
                out[k] = (out[k] - last[state]) / scale
    for s in range(n):
        xs_first[s] = xf_first[s] - last[s]
