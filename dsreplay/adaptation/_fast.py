"""Compiled replay of the built-in tasks (numba): the same law as :mod:`law`, fused.

The reference path (:func:`dsreplay.adaptation.law.law_step`, vectorised numpy per update) is
kept as the model; tests check that both agree to 1e-10. The DS formulas themselves are
:mod:`dsreplay.ds._kernels`' (one definition, compiled here); kinds (``Task.kernel``):
POLISHING (constants omega, convergence_rate, radius, velocity_limit), ATTRACTOR (constants
kp, velocity_limit).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dsreplay.aot import Kernels
from dsreplay.ds._kernels import (
    ATTRACTOR,
    FASTMATH,
    POLISHING,
    attractor,
    eq3,
    register_jitables,
    speed_scale,
    switches,
)

#: numba.njit, the DS formulas registered first (before the kernels below are compiled or loaded
#: from numba's cache), or the kernels compiled ahead of time (dsreplay.aot)
KERNELS = Kernels(__name__, before=register_jitables)
njit = KERNELS.jit

__all__ = ["ATTRACTOR", "POLISHING", "kernel_constants", "replay_kernel", "windows_kernel"]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def _prep(kind: int, th: Any, pre: Any) -> None:
    """Per parameter set: cos/sin of phi and the inverse semi-axes (polishing)."""
    if kind == POLISHING:
        pre[0] = math.cos(th[4])
        pre[1] = math.sin(th[4])
        pre[2] = 1.0 / th[2]
        pre[3] = 1.0 / th[3]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def _eval_set(kind: int, c: Any, XT: Any, u: int, th: Any, pre: Any, F: Any, j: int) -> None:
    """F[:, j, k] = f(x_k; th) for the K window points XT[u, :, k] (one parameter set).

    Eq. 3 (polishing) or -kp (x - xbar) (attractor), norm-clipped (``dsreplay.ds._kernels``);
    the loop over k has no branches so that it vectorises.
    """
    m = XT.shape[1]
    K = XT.shape[2]
    if kind == POLISHING:
        for k in range(K):
            o0, o1 = eq3(XT[u, 0, k] - th[0], XT[u, 1, k] - th[1], pre[0], pre[1], pre[2],
                         pre[3], th[2], th[3], c[0], c[1], c[2])
            sc = speed_scale(o0 * o0 + o1 * o1, c[3])
            F[0, j, k] = o0 * sc
            F[1, j, k] = o1 * sc
    else:
        for k in range(K):
            s2 = 0.0
            for i in range(m):
                v = attractor(XT[u, i, k], th[i], c[0])
                F[i, j, k] = v
                s2 += v * v
            sc = speed_scale(s2, c[1])
            for i in range(m):
                F[i, j, k] *= sc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def _eval_polishing(c: Any, XT: Any, u: int, th: Any, pre: Any, loc: Any, q: int, h: float,
                    scale: Any, idx: Any, P: Any, F2: Any) -> None:
    """Every one of the 2q+1 parameter sets of Eq. 6 (set 0: ``th``; sets 1 + 2jj, 2 + 2jj:
    ``th[loc[jj]]`` plus and minus ``h scale``) at the K window points, polishing: the sets'
    inputs laid out side by side in ``P`` (8, (2q+1) K), then one loop over all (2q+1) K
    points, so that it vectorises across sets. ``F2`` is F (m, 2p+1, K) seen as
    (m, (2p+1) K): ``F2[i, j K + k] = F[i, j, k]``."""
    K = XT.shape[2]
    nset = 2 * q + 1
    for js in range(nset):
        j = 0
        base = 0.0
        if js > 0:
            j = loc[(js - 1) // 2]
            base = th[j]
            d = h * scale[idx[j]]
            th[j] = base + d if js % 2 == 1 else base - d
        _prep(POLISHING, th, pre)
        for k in range(K):
            t = js * K + k
            P[0, t] = XT[u, 0, k] - th[0]
            P[1, t] = XT[u, 1, k] - th[1]
            P[2, t] = pre[0]
            P[3, t] = pre[1]
            P[4, t] = pre[2]
            P[5, t] = pre[3]
            P[6, t] = th[2]
            P[7, t] = th[3]
        if js > 0:
            th[j] = base
    for t in range(nset * K):
        o0, o1 = eq3(P[0, t], P[1, t], P[2, t], P[3, t], P[4, t], P[5, t], P[6, t], P[7, t],
                     c[0], c[1], c[2])
        sc = speed_scale(o0 * o0 + o1 * o1, c[3])
        F2[0, t] = o0 * sc
        F2[1, t] = o1 * sc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", nogil=True)
def replay_kernel(kind: int, consts: Any, Xw: Any, Vw: Any, gate: Any, fnow: Any,
                  theta0: Any, lower: Any, upper: Any, scale: Any, adapt: Any,
                  mode_index: Any, cycle: Any, switching: int, switch_radius: float,
                  force_threshold: float, epsilon: float, h: float, dt: float,
                  per_sample: bool, step0: int, logged_modes: Any, keep_info: bool,
                  theta_out: Any, err_out: Any, cost_out: Any, mode_out: Any, grad_out: Any,
                  S_out: Any, info_out: Any) -> None:
    """Replay U updates: Xw, Vw (U, K, m) window samples, gate/fnow (U,) at update times.

    ``dt`` is the factor of Eq. 7's step (``Hyperparameters.step_factor``: the update period
    for ``per-second``, 1 for ``per-update``).
    """
    U, K, m = Xw.shape
    XT = np.ascontiguousarray(Xw.transpose(0, 2, 1))  # (U, m, K): k contiguous
    pm = mode_index.shape[1]
    theta = theta0.copy()
    th = np.empty(pm)
    pre = np.empty(4)
    F = np.empty((m, 2 * pm + 1, K))
    F2 = F.reshape((m, (2 * pm + 1) * K))  # the same memory, the sets side by side
    P = np.empty((8, (2 * pm + 1) * K))
    D = np.empty((K, pm, m))
    E = np.empty((K, m))
    loc = np.empty(pm, dtype=np.int64)
    step = step0
    ncycle = cycle.shape[0]
    inv2h = 1.0 / (2.0 * h)
    for u in range(U):
        mode = cycle[step] if logged_modes.shape[0] == 0 else logged_modes[u]
        idx = mode_index[mode]
        q = 0
        for j in range(pm):
            th[j] = theta[idx[j]]
            if adapt[idx[j]]:
                loc[q] = j
                q += 1
        # all 2q+1 parameter sets at all K window points (Eq. 6)
        if kind == POLISHING:
            _eval_polishing(consts, XT, u, th, pre, loc, q, h, scale, idx, P, F2)
        else:
            _prep(kind, th, pre)
            _eval_set(kind, consts, XT, u, th, pre, F, 0)
            for jj in range(q):
                j = loc[jj]
                base = th[j]
                d = h * scale[idx[j]]
                th[j] = base + d
                _prep(kind, th, pre)
                _eval_set(kind, consts, XT, u, th, pre, F, 1 + 2 * jj)
                th[j] = base - d
                _prep(kind, th, pre)
                _eval_set(kind, consts, XT, u, th, pre, F, 2 + 2 * jj)
                th[j] = base
        for k in range(K):
            for i in range(m):
                E[k, i] = F[i, 0, k] - Vw[u, k, i]  # Eq. 4
                for jj in range(q):
                    D[k, jj, i] = (F[i, 1 + 2 * jj, k] - F[i, 2 + 2 * jj, k]) * inv2h
        cost = 0.0
        for i in range(m):
            s = 0.0
            for k in range(K):
                s += E[k, i]
            err_out[u, i] = s / K
        if per_sample:
            for k in range(K):
                for i in range(m):
                    cost += E[k, i] * E[k, i]
            cost = 0.5 * cost / K
        else:
            for i in range(m):
                cost += err_out[u, i] * err_out[u, i]
            cost = 0.5 * cost
        cost_out[u] = cost
        for jj in range(q):  # Eq. 5
            col = idx[loc[jj]]
            g = 0.0
            if per_sample:
                for k in range(K):
                    for i in range(m):
                        g += E[k, i] * D[k, jj, i]
                g /= K
            else:
                for i in range(m):
                    s = 0.0
                    for k in range(K):
                        s += D[k, jj, i]
                    g += err_out[u, i] * s / K
            grad_out[u, col] = g
            for i in range(m):
                s = 0.0
                for k in range(K):
                    s += D[k, jj, i]
                S_out[u, i, col] = s / K
        if keep_info:
            for a in range(q):
                ca = idx[loc[a]]
                for b in range(a, q):
                    cb = idx[loc[b]]
                    s = 0.0
                    if per_sample:
                        for k in range(K):
                            for i in range(m):
                                s += D[k, a, i] * D[k, b, i]
                        s /= K
                    else:
                        for i in range(m):
                            s += S_out[u, i, ca] * S_out[u, i, cb]
                    info_out[u, ca, cb] = s
                    info_out[u, cb, ca] = s
        if gate[u]:  # Eq. 7
            for jj in range(q):
                col = idx[loc[jj]]
                v = theta[col] - epsilon * grad_out[u, col] * dt * scale[col]
                if v < lower[col]:
                    v = lower[col]
                elif v > upper[col]:
                    v = upper[col]
                theta[col] = v
        mode_out[u] = mode
        for j in range(theta.shape[0]):
            theta_out[u, j] = theta[j]
        # the paper's post-condition for switching to the next DS
        if switching == 1 and ncycle > 1 and logged_modes.shape[0] == 0:
            d2 = 0.0
            for i in range(m):
                dd = Xw[u, 0, i] - theta[idx[i]]
                d2 += dd * dd
            if switches(math.sqrt(d2), fnow[u], switch_radius, force_threshold):
                step = (step + 1) % ncycle


def kernel_constants(kind: int, constants: dict[str, float]) -> np.ndarray[Any, Any]:
    keys: tuple[str, ...]
    if kind == POLISHING:
        keys = ("omega", "convergence_rate", "radius", "velocity_limit")
    else:
        keys = ("kp", "velocity_limit")
    return np.array([constants[k] for k in keys], dtype=np.float64)


@njit(cache=True, error_model="numpy", inline="always")
def _nan_to_num(v: float) -> float:
    """``np.nan_to_num`` of one value: NaN -> 0, +-inf -> +-the largest float."""
    if math.isnan(v):
        return 0.0
    if v == math.inf:
        return 1.7976931348623157e308
    if v == -math.inf:
        return -1.7976931348623157e308
    return v


@njit(cache=True, error_model="numpy", inline="always")
def _advance(t: Any, j: int, q: float, inv_dt: float) -> int:
    """The largest i >= j with t[i] <= q, for t[j] <= q < t[-1] (t increasing): what
    ``while t[j + 1] <= q: j += 1`` gives, by a guess from the mean rate ``inv_dt`` [1/s],
    then galloping and bisection (O(log) steps however far q is)."""
    N = t.shape[0]
    if t[j + 1] > q:
        return j
    lo = j + 1  # t[lo] <= q
    hi = -1  # t[hi] > q once known
    g = j + int((q - t[j]) * inv_dt)
    if lo < g < N - 1:
        if t[g] <= q:
            lo = g
        else:
            hi = g
    if hi < 0:
        step = 1
        hi = lo + step
        while hi < N - 1 and t[hi] <= q:
            lo = hi
            step *= 2
            hi = lo + step
        hi = min(hi, N - 1)  # t[N - 1] > q
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if t[mid] <= q:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True, error_model="numpy", nogil=True)
def windows_kernel(t: Any, P: Any, V: Any, W: Any, axes: Any, tu: Any, offsets: Any,
                   Xw: Any, Vw: Any, fnow: Any) -> None:
    """Linear interpolation of x_r, xdot_r at t_u + offsets[k] (clamped at both ends, as
    ``np.interp``) and of ||F|| (W's first three columns, ``np.nan_to_num``'d) at t_u.

    One pointer per offset, moved from one update to the next to the last sample at or before
    q (:func:`_advance`): the interval a sample-by-sample walk finds, in O(log) steps.

    Where the samples' spacing is a whole number ``lag`` of update periods (the paper's 5 s
    over K = 10 every 0.05 s: 10), sample k of update u is sample k - 1 of update u - lag:
    where the two times are the same float, that sample's values are copied (the same
    numbers: the interpolation depends on q alone), only the newest sample is interpolated."""
    N = t.shape[0]
    U = tu.shape[0]
    K = offsets.shape[0]
    m = axes.shape[0]
    inv_dt = (N - 1) / (t[N - 1] - t[0]) if N > 1 and t[N - 1] > t[0] else 0.0
    js = np.zeros(K + 1, dtype=np.int64)  # the pointer of each offset
    lag = 0  # 0: no sample repeats (the equality of the times below decides each one)
    if K > 1 and U > 1 and tu[1] > tu[0] and offsets[0] > offsets[1]:
        ratio = (offsets[0] - offsets[1]) / (tu[1] - tu[0])
        if 0.5 <= ratio < U:
            lag = int(ratio + 0.5)
    for u in range(U):  # update by update: the outputs are written in memory order
        for k in range(K + 1):
            q = tu[u] + (offsets[k] if k < K else 0.0)
            if (lag > 0 and 0 < k < K and u >= lag
                    and q == tu[u - lag] + offsets[k - 1]):  # the same time: the same values
                for i in range(m):
                    Xw[u, k, i] = Xw[u - lag, k - 1, i]
                    Vw[u, k, i] = Vw[u - lag, k - 1, i]
                continue
            if q <= t[0]:
                lo, hi, w = 0, 0, 0.0
            elif q >= t[N - 1]:
                lo, hi, w = N - 1, N - 1, 0.0
            else:
                j = _advance(t, js[k], q, inv_dt)
                js[k] = j
                lo, hi = j, j + 1
                w = (q - t[lo]) / (t[hi] - t[lo])
            if k < K:
                for i in range(m):
                    a = axes[i]
                    Xw[u, k, i] = P[lo, a] * (1.0 - w) + P[hi, a] * w
                    Vw[u, k, i] = V[lo, a] * (1.0 - w) + V[hi, a] * w
            else:
                f_lo = math.sqrt(_nan_to_num(W[lo, 0]) ** 2 + _nan_to_num(W[lo, 1]) ** 2
                                 + _nan_to_num(W[lo, 2]) ** 2)
                f_hi = math.sqrt(_nan_to_num(W[hi, 0]) ** 2 + _nan_to_num(W[hi, 1]) ** 2
                                 + _nan_to_num(W[hi, 2]) ** 2)
                fnow[u] = f_lo * (1.0 - w) + f_hi * w
