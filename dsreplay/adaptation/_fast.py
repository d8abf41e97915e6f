"""Compiled replay of the built-in tasks (numba): the same law as :mod:`law`, fused.

The reference path (:func:`dsreplay.adaptation.law.law_step`, vectorised numpy per update) is
kept as the model; tests check that both agree to 1e-10. Kinds: 0 = polishing ellipse
(constants omega, convergence_rate, radius, velocity_limit), 1 = linear attractor
(constants kp, velocity_limit).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

POLISHING = 0
ATTRACTOR = 1


@njit(cache=True, fastmath=False, inline="always")
def _prep(kind: int, th: Any, pre: Any) -> None:
    if kind == POLISHING:
        pre[0] = math.cos(th[4])
        pre[1] = math.sin(th[4])


@njit(cache=True, fastmath=False, inline="always")
def _eval(kind: int, c: Any, x: Any, th: Any, pre: Any, out: Any) -> None:
    """f(x; th) of Eq. 3 (polishing) or xdot = -kp (x - xbar) (attractor), norm-clipped."""
    m = out.shape[0]
    if kind == POLISHING:
        co = pre[0]
        si = pre[1]
        a = th[2]
        b = th[3]
        dx = x[0] - th[0]
        dy = x[1] - th[1]
        z1 = (co * dx + si * dy) / a
        z2 = (co * dy - si * dx) / b
        r = math.sqrt(z1 * z1 + z2 * z2)
        if r < 1e-12:
            r = 1e-12
        k = -c[1] * (1.0 - c[2] / r)
        v1 = a * (k * z1 - c[0] * z2)
        v2 = b * (k * z2 + c[0] * z1)
        o0 = co * v1 - si * v2
        o1 = si * v1 + co * v2
        n = math.sqrt(o0 * o0 + o1 * o1)
        lim = c[3]
        if n > lim:
            o0 = o0 * (lim / n)
            o1 = o1 * (lim / n)
        out[0] = o0
        out[1] = o1
    else:
        s2 = 0.0
        for i in range(m):
            out[i] = -c[0] * (x[i] - th[i])
            s2 += out[i] * out[i]
        n = math.sqrt(s2)
        lim = c[1]
        if n > lim:
            for i in range(m):
                out[i] = out[i] * (lim / n)


@njit(cache=True)
def replay_kernel(kind: int, consts: Any, Xw: Any, Vw: Any, gate: Any, fnow: Any,
                  theta0: Any, lower: Any, upper: Any, scale: Any, adapt: Any,
                  mode_index: Any, cycle: Any, switching: int, switch_radius: float,
                  force_threshold: float, epsilon: float, h: float, dt: float,
                  per_sample: bool, step0: int, logged_modes: Any, keep_info: bool,
                  theta_out: Any, err_out: Any, cost_out: Any, mode_out: Any, grad_out: Any,
                  S_out: Any, info_out: Any) -> None:
    """Replay U updates: Xw, Vw (U, K, m) window samples, gate/fnow (U,) at update times."""
    U, K, m = Xw.shape
    pm = mode_index.shape[1]
    theta = theta0.copy()
    th = np.empty(pm)
    pre = np.empty(4)
    f0 = np.empty((K, m))
    fp = np.empty(m)
    fm = np.empty(m)
    D = np.empty((K, pm, m))
    E = np.empty((K, m))
    loc = np.empty(pm, dtype=np.int64)
    step = step0
    ncycle = cycle.shape[0]
    for u in range(U):
        mode = cycle[step] if logged_modes.shape[0] == 0 else logged_modes[u]
        idx = mode_index[mode]
        q = 0
        for j in range(pm):
            th[j] = theta[idx[j]]
            if adapt[idx[j]]:
                loc[q] = j
                q += 1
        _prep(kind, th, pre)
        for k in range(K):
            _eval(kind, consts, Xw[u, k], th, pre, f0[k])
            for i in range(m):
                E[k, i] = f0[k, i] - Vw[u, k, i]
        for jj in range(q):
            j = loc[jj]
            base = th[j]
            d = h * scale[idx[j]]
            th[j] = base + d
            _prep(kind, th, pre)
            for k in range(K):
                _eval(kind, consts, Xw[u, k], th, pre, fp)
                for i in range(m):
                    D[k, jj, i] = fp[i]
            th[j] = base - d
            _prep(kind, th, pre)
            for k in range(K):
                _eval(kind, consts, Xw[u, k], th, pre, fm)
                for i in range(m):
                    D[k, jj, i] = (D[k, jj, i] - fm[i]) / (2.0 * h)
            th[j] = base
        _prep(kind, th, pre)
        # Eq. 4 mean error and the cost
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
        for jj in range(pm):
            grad_out[u, idx[jj]] = 0.0
        for jj in range(q):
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
                for b in range(q):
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
        if gate[u]:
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
            if math.sqrt(d2) < switch_radius and fnow[u] < force_threshold:
                step = (step + 1) % ncycle


def kind_of(settings: dict[str, Any]) -> int | None:
    """The kernel kind of a built-in task, or None (use the reference path)."""
    return {"polishing": POLISHING, "attractor": ATTRACTOR}.get(str(settings.get("ds")))


def kernel_constants(kind: int, constants: dict[str, float]) -> np.ndarray[Any, Any]:
    if kind == POLISHING:
        keys = ("omega", "convergence_rate", "radius", "velocity_limit")
    else:
        keys = ("kp", "velocity_limit")
    return np.array([constants[k] for k in keys], dtype=np.float64)
