"""Persistent excitation (Eqs. 11-13) and the convergence rate Eq. 12 predicts.

Eq. 13 asks that the Gram matrix int_t^{t+T} S^T S dtau be larger than delta I. dsreplay
integrates the law's information matrix (S^T S for the ``mean-error`` cost, the per-sample
Gauss-Newton matrix mean_k J_k^T J_k for ``per-sample``; identical for K = 1) over the update
times, in the coordinates the law steps in (normalised u by default), and reports the time
average G = (1/T) int S^T S dtau: its eigenvalues are rates [1/s] once multiplied by epsilon.
Directions with eigenvalue <= delta are *not excited*: the law cannot learn them there.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.analysis.convergence import observed_decay_rate
from dsreplay.ds.base import compiled_ready

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PEReport:
    """The PE verdict over one interval.

    Attributes:
        satisfied: lambda_min(G) > delta over the parameters considered.
        rank: number of eigenvalues above delta; ``size``: parameters considered.
        min_eigenvalue, condition: of G (condition = lambda_max / lambda_min, inf if singular).
        delta: the threshold used (absolute; ``rel_tol * lambda_max`` unless given).
        unexcited: the eigen-directions at or below delta, each with its eigenvalue, its
            components by parameter name and a short label of the dominant parameters.
        eigenvalues: all eigenvalues of G (ascending).
        predicted_rates: epsilon * alpha * eigenvalues (Eq. 12) [1/s].
    """

    satisfied: bool
    rank: int
    size: int
    min_eigenvalue: float
    condition: float
    delta: float
    unexcited: list[dict[str, Any]]
    eigenvalues: list[float]
    predicted_rates: list[float] = field(default_factory=list)
    params: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "satisfied": self.satisfied, "rank": self.rank, "size": self.size,
            "min_eigenvalue": self.min_eigenvalue, "condition": self.condition,
            "delta": self.delta, "unexcited": self.unexcited,
            "eigenvalues": self.eigenvalues, "predicted_rates": self.predicted_rates,
            "params": self.params,
        }


def update_period(t: FloatArray) -> float:
    """The updates' period dtau of Eq. 13's sums: the median step of ``t`` (1 if one update)."""
    return float(np.median(np.diff(t))) if t.size > 1 else 1.0


def _between(t: FloatArray, t0: float, t1: float, ordered: bool) -> slice | NDArray[np.bool_]:
    """The updates in [t0, t1]: a slice where ``t`` is non-decreasing, else a mask."""
    if ordered:
        return slice(int(np.searchsorted(t, t0, "left")), int(np.searchsorted(t, t1, "right")))
    return (t >= t0) & (t <= t1)


def gram(t: FloatArray, info: FloatArray, t0: float, t1: float, *, dt: float | None = None,
         ordered: bool = False) -> tuple[FloatArray, float]:
    """Eq. 13: (int_{t0}^{t1} S^T S dtau, T) as a sum over the update times in [t0, t1].

    ``dt``: :func:`update_period` of ``t`` if already known; ``ordered``: ``t`` is known to be
    non-decreasing (the updates in [t0, t1] found by bisection)."""
    sel = _between(t, t0, t1, ordered)
    count = max(0, sel.stop - sel.start) if isinstance(sel, slice) else int(sel.sum())
    if count == 0:
        p = info.shape[-1]
        return np.zeros((p, p)), 0.0
    dt = update_period(t) if dt is None else dt
    return np.asarray(info[sel].sum(axis=0) * dt, dtype=np.float64), float(count * dt)


def direction_label(vec: FloatArray, names: list[str], keep: float = 0.3) -> str:
    """'0.71 cx - 0.70 a': the components above ``keep`` of the largest."""
    v = vec / (np.max(np.abs(vec)) or 1.0)
    v = v * np.sign(v[np.argmax(np.abs(v))])
    n = vec / (np.linalg.norm(vec) or 1.0)
    n = n * np.sign(n[np.argmax(np.abs(n))])
    parts = [f"{n[i]:+.2f} {names[i]}" for i in np.argsort(-np.abs(v)) if abs(v[i]) >= keep]
    return " ".join(parts).lstrip("+")


def pe_report(G: FloatArray, names: list[str], *, delta: float | None = None,
              rel_tol: float = 1e-2, epsilon: float = 1.0, alpha: float = 1.0) -> PEReport:
    """PE verdict for the time-averaged Gram ``G`` over the parameters ``names``."""
    p = len(names)
    if p == 0:
        return PEReport(False, 0, 0, 0.0, float("inf"), 0.0, [], [], [], [])
    Gs = 0.5 * (G + G.T)
    w, V = np.linalg.eigh(Gs)
    lam_max = float(max(w[-1], 0.0))
    d = float(delta) if delta is not None else rel_tol * lam_max
    if lam_max == 0.0 and delta is None:
        d = 0.0
    rank = int(np.sum(w > d))
    lam_min = float(w[0])
    cond = float(lam_max / lam_min) if lam_min > 0 else float("inf")
    unexcited = [
        {"eigenvalue": float(w[i]),
         "direction": {names[j]: float(V[j, i]) for j in range(p)},
         "label": direction_label(V[:, i], names)}
        for i in range(p) if w[i] <= d
    ]
    return PEReport(
        satisfied=bool(rank == p and lam_max > 0), rank=rank, size=p, min_eigenvalue=lam_min,
        condition=cond, delta=d, unexcited=unexcited, eigenvalues=[float(x) for x in w],
        predicted_rates=[float(epsilon * alpha * max(x, 0.0)) for x in w], params=list(names),
    )


def _cumulative(info: FloatArray, cols: NDArray[np.int64]) -> FloatArray:
    """(U + 1, q, q): 0, then the cumulative sums of ``info``'s (U, p, p) Gram blocks over the
    parameters ``cols`` (no copy of ``info`` where ``cols`` are all of them, in order)."""
    p, q = info.shape[1], cols.size
    full = q == p and bool(np.all(cols == np.arange(p)))
    sub = info if full else info[:, cols][:, :, cols]
    c = np.zeros((sub.shape[0] + 1, q, q))
    if sub.dtype == np.float64:
        np.cumsum(sub, axis=0, out=c[1:])
    else:  # summed in its own precision, as the sum of a copy would be
        c[1:] = np.cumsum(sub, axis=0)
    return c


def _symmetric(G: FloatArray) -> FloatArray:
    """0.5 (G + G^T) of a stack of matrices (G is not changed)."""
    S = G + np.swapaxes(G, 1, 2)
    S *= 0.5
    return S


#: ``{"compiled": False}``: Eq. 13's windows' eigenvalues by numpy.linalg.eigvalsh on the
#: formed matrices (the reference), instead of :func:`dsreplay.ds._compiled.gram_eigvalsh`
#: from the cumulative sums (the same eigenvalues to rounding, 2x faster, no (U, q, q)
#: temporaries; tested).
EIGEN = {"compiled": True}


def _compiled_eigen() -> bool:
    """The compiled kernel where it costs no start-up (:func:`~dsreplay.ds.base.
    compiled_ready`), unless :data:`EIGEN` says numpy."""
    return EIGEN["compiled"] and compiled_ready()


def window_eigvalsh(c: FloatArray, lo: NDArray[np.int64], hi: NDArray[np.int64],
                    div: FloatArray) -> FloatArray:
    """(k, q): the eigenvalues (ascending) of 0.5 (G + G^T), G = (c[hi] - c[lo]) / div, for
    the cumulative sums ``c`` (U + 1, q, q) of :func:`_cumulative`: compiled, without forming
    the k matrices (rows the kernel leaves NaN, a NaN in the matrix, by numpy)."""
    from dsreplay.ds._compiled import gram_eigvalsh

    out = np.empty((lo.size, c.shape[1]))
    gram_eigvalsh(c, lo, hi, div, out)
    bad = np.flatnonzero(np.isnan(out).any(axis=1))
    if bad.size:
        G = c[hi[bad]] - c[lo[bad]]
        G /= div[bad][:, None, None]
        out[bad] = np.linalg.eigvalsh(_symmetric(G))
    return out


def sliding_pe(t: FloatArray, info: FloatArray, cols: NDArray[np.int64], window: float,
               rel_tol: float = 1e-2) -> dict[str, FloatArray]:
    """Eq. 13 over sliding windows of ``window`` seconds ending at each update.

    Returns ``t``, ``min_eigenvalue``, ``max_eigenvalue`` and ``rank`` of the time-averaged
    Gram over the parameters ``cols``.
    """
    U = t.size
    if U == 0 or cols.size == 0:
        z = np.zeros(U)
        return {"t": t, "min_eigenvalue": z, "max_eigenvalue": z, "rank": z}
    c = _cumulative(info, cols)
    dt = float(np.median(np.diff(t))) if U > 1 else 1.0
    lag = max(1, round(window / dt))
    hi = np.arange(1, U + 1)
    lo = np.maximum(0, hi - lag)
    if _compiled_eigen():
        w = window_eigvalsh(c, lo, hi, (hi - lo).astype(np.float64))
    else:
        # (c[hi] - c[lo]) / (hi - lo), from slices of c: the windows that start at the
        # first update (lo = 0), then the full ones (lo = hi - lag)
        G = np.empty((U, cols.size, cols.size))
        k = min(lag - 1, U)
        np.subtract(c[1:k + 1], c[0], out=G[:k])
        if k < U:  # k = lag - 1
            np.subtract(c[lag:], c[:U + 1 - lag], out=G[k:])
        G /= (hi - lo)[:, None, None]
        w = np.asarray(np.linalg.eigvalsh(_symmetric(G)), dtype=np.float64)
    top = np.maximum(w[:, -1], 0.0)
    rank = np.sum(w > (rel_tol * top)[:, None], axis=1) * (top > 0)
    return {"t": t, "min_eigenvalue": w[:, 0], "max_eigenvalue": w[:, -1],
            "rank": rank.astype(np.float64)}


@dataclass(frozen=True)
class WorstWindow:
    """Eq. 13 over one segment: the window [t, t + T] with the smallest lambda_min.

    Attributes:
        t_start, t_end: the worst window [s]; ``window``: its length T [s] (the segment's
            length when the segment is shorter than T).
        gram: (q, q) the time-averaged Gram matrix over that window.
        windows: how many windows were compared.
    """

    t_start: float
    t_end: float
    window: float
    gram: FloatArray
    windows: int


def worst_window(t: FloatArray, info: FloatArray, cols: NDArray[np.int64], t0: float,
                 t1: float, window: float, *, dt: float | None = None,
                 ordered: bool = False) -> WorstWindow | None:
    """Eq. 13's worst window: min over t in [t0, t1 - T] of lambda_min((1/T) int_t^{t+T}
    S^T S dtau), over the parameters ``cols``, from cumulative sums (vectorised). ``dt``,
    ``ordered``: as for :func:`gram`."""
    sel = _between(t, t0, t1, ordered)
    idx = np.arange(sel.start, max(sel.start, sel.stop)) if isinstance(sel, slice) else (
        np.flatnonzero(sel))
    if idx.size == 0 or cols.size == 0:
        return None
    c = _cumulative(info[sel] if isinstance(sel, slice) else info[idx], cols)
    dt = update_period(t) if dt is None else dt
    n = idx.size
    lag = int(min(n, max(1, round(window / dt))))
    lo = np.arange(0, n - lag + 1)
    if _compiled_eigen():
        w = window_eigvalsh(c, lo, lo + lag, np.full(lo.size, float(lag)))[:, 0]
        i = int(np.argmin(w))
        G = c[lo[i] + lag:lo[i] + lag + 1] - c[lo[i]:lo[i] + 1]  # as below, that window only
        G /= lag
        gram = _symmetric(G)[0]
    else:
        G = c[lag:] - c[:n - lag + 1]  # c[lo + lag] - c[lo]
        G /= lag
        G = _symmetric(G)
        w = np.asarray(np.linalg.eigvalsh(G)[:, 0], dtype=np.float64)
        i = int(np.argmin(w))
        gram = G[i]
    ts = t[idx]
    return WorstWindow(float(ts[lo[i]]), float(ts[lo[i] + lag - 1]), float(lag * dt),
                       np.asarray(gram, dtype=np.float64), int(lo.size))


#: A direction's observed rate is not identified where the deviation along it at the
#: segment's start is within this many times Theta*'s half-width along it.
RESOLVED = 2.0


def direction_rates(G: FloatArray, names: list[str], t: FloatArray, dev: FloatArray,
                    rate_scale: float, half_width: FloatArray | None = None
                    ) -> list[dict[str, Any]]:
    """Eq. 12 per eigen-direction of ``G``: the predicted rate ``rate_scale * lambda_i`` and
    the observed decay rate of the deviation ``dev`` (U, q) = u(t) - u* projected on it.

    ``ratio`` = observed / predicted (None where either is missing; ``observed_note`` says
    why, and is None where both are there). ``half_width`` (q,):
    Theta*'s 95 % half-widths in u; the observed rate (and the ratio) is None, not
    identified, in a direction whose deviation at the start is within :data:`RESOLVED`
    times Theta*'s half-width along it (sqrt(sum_j V_ji^2 h_j^2)): the deviation then decays
    into Theta*'s own uncertainty, and its fitted rate follows the estimate's noise (a
    change of Theta* by 1e-5 of its half-width moved such rates by a third)."""
    if not names:
        return []
    w, V = np.linalg.eigh(0.5 * (G + G.T))
    proj = np.abs(dev @ V) if dev.size else np.zeros((0, len(names)))
    resolved = np.ones(len(names), dtype=bool)
    if half_width is not None and proj.shape[0]:
        h = np.where(np.isfinite(half_width), half_width, np.inf)
        resolved = proj[0] > RESOLVED * np.sqrt((V**2).T @ (h**2))
    out = []
    for i in range(len(names)):
        pred = float(rate_scale * max(w[i], 0.0))
        obs = (observed_decay_rate(t - t[0], proj[:, i]) if proj.shape[0] and resolved[i]
               else None)
        ratio = obs / pred if obs is not None and pred > 0 else None
        out.append({"label": direction_label(V[:, i], names), "eigenvalue": float(w[i]),
                    "predicted_rate": pred, "observed_rate": obs, "ratio": ratio,
                    "observed_note": _unobserved_note(proj, i, resolved[i], obs, pred)})
    return out


def _unobserved_note(proj: FloatArray, i: int, resolved: bool, obs: float | None,
                     pred: float) -> str | None:
    """Why a direction of :func:`direction_rates` has no observed rate or no ratio (None:
    both are there)."""
    if not proj.shape[0]:
        return "no updates in the segment"
    if not resolved:
        return (f"not identified: the deviation from Theta* at the start "
                f"({float(proj[0, i]):.3g}) is within {RESOLVED:g}x Theta*'s 95 % half-width "
                "along this direction; its decay is the estimate's noise")
    if obs is None:
        return ("no decay to fit: fewer than 5 updates with the deviation between 80 % and "
                "5 % of its value at the start")
    if pred <= 0.0:
        return "no predicted rate: the direction is not excited (eigenvalue <= 0), no ratio"
    return None
