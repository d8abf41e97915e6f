"""Convergence verdicts, judged against the segment's Theta* estimate, not against stillness.

Per adapted parameter, in the law's normalised coordinates u (distance d(t) = |u(t) - u*|):

- ``converged``: d enters and stays within the tolerance (``settle_tolerance`` of the range,
  widened to twice Theta*'s 95 % half-width) for at least ``settle_hold`` s up to the end;
- ``converging``: still approaching at the end: the remaining distance and the time still
  needed, from the fitted decay of d over the segment's last part and from Eq. 12's rates;
- ``stalled``: not approaching (or needing more than ``horizon`` times the segment's length),
  with a reason: a bound, an unexcited direction, epsilon too small for the segment;
- ``diverging``: moving away from Theta*;
- ``not identified``: Theta*'s interval spans more than a quarter of the range, or the
  parameter's direction is not excited while J is at its noise floor (not judged).

The segment is ``converged`` when every judged parameter is and J has fallen to its noise
floor (1/2 ||f(x; Theta*) - xdot||^2 at the segment's end, plus the cost the tolerance
band allows); otherwise it takes the worst
parameter status (diverging > stalled > converging). ``not adapted``: nothing adapted in the
segment; ``unknown``: no Theta* estimate to judge against.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Convergence:
    """Verdict for one segment.

    Attributes:
        converged: Theta settled (stayed within ``tolerance`` of its final value, in normalised
            units, for at least ``hold`` seconds and ``hold_fraction`` of the segment up to its
            end: a slow drift that only looks settled at the end does not count) and J fell
            (see ``cost_end``).
        convergence_time: seconds from the segment start to settling (None if never).
        cost_start, cost_end: median J over the first and last fifth of the segment; J falls
            when ``cost_end`` is below ``cost_ratio`` times the peak of J's moving average
            (a tenth of the segment wide): the human's push first raises the error.
        observed_rate: decay rate [1/s] of ||u(t) - u_end|| before settling (log-linear fit).
        reason: why not, when not converged.
    """

    converged: bool
    convergence_time: float | None
    cost_start: float
    cost_end: float
    observed_rate: float | None
    tolerance: float
    reason: str = ""
    status: str = ""
    parameters: list[dict[str, Any]] = field(default_factory=list)
    noise_floor: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"status": self.status, "reason": self.reason, "cost_start": self.cost_start,
                "cost_end": self.cost_end, "noise_floor": self.noise_floor,
                "tolerance": self.tolerance, "parameters": self.parameters}


def observed_decay_rate(t: FloatArray, dist: FloatArray) -> float | None:
    """-slope of log(dist) over the part where dist is between 5% and 80% of its start."""
    if dist.size < 5 or dist[0] <= 0:
        return None
    d0 = float(dist[0])
    sel = (dist > 0.05 * d0) & (dist < 0.8 * d0)
    if sel.sum() < 5:
        return None
    slope = np.polyfit(t[sel], np.log(dist[sel]), 1)[0]
    return float(-slope)


def segment_convergence(t: FloatArray, u: FloatArray, cost: FloatArray, *,
                        tolerance: float = 0.02, hold: float = 1.0,
                        hold_fraction: float = 0.25, cost_ratio: float = 0.9) -> Convergence:
    """Verdict from the updates of one segment: times ``t`` [s], coordinates ``u`` (U, q)
    of the adapted parameters (normalised), and costs ``cost`` (U,)."""
    if t.size < 3 or u.shape[1] == 0:
        return Convergence(False, None, float("nan"), float("nan"), None, tolerance,
                           "too few updates or no adapted parameter in the segment")
    dev = np.max(np.abs(u - u[-1]), axis=1)
    outside = np.flatnonzero(dev > tolerance)
    i_settle = 0 if outside.size == 0 else int(outside[-1] + 1)
    i_settle = min(i_settle, t.size - 1)
    held = float(t[-1] - t[i_settle])
    fifth = max(1, t.size // 5)
    c0 = float(np.median(cost[:fifth]))
    c1 = float(np.median(cost[-fifth:]))
    tenth = max(1, t.size // 10)
    smooth = np.convolve(cost, np.ones(tenth) / tenth, mode="valid")
    peak = float(smooth.max()) if smooth.size else c0
    falls = c1 < cost_ratio * peak or peak <= 1e-12
    dist = np.linalg.norm(u - u[-1], axis=1)
    rate = observed_decay_rate(t[: i_settle + 1] - t[0], dist[: i_settle + 1])
    need_hold = max(hold, hold_fraction * float(t[-1] - t[0]))
    reasons = []
    if held < need_hold:
        reasons.append(f"Theta still moving: settled for {held:.2f} s < {need_hold:.2f} s")
    if not falls:
        reasons.append(f"J did not fall (peak {peak:.3g} -> {c1:.3g} at the end)")
    ok = not reasons
    return Convergence(ok, float(t[i_settle] - t[0]) if held >= need_hold else None, c0, c1,
                       rate, tolerance, "; ".join(reasons))


ON_BOUND = "on its bound: the intent lies outside [min, max] or is not identified"
STATUS_ORDER = ("diverging", "stalled", "converging", "converged")


def _fit_rate(t: FloatArray, d: FloatArray) -> float | None:
    """-slope of log d over ``t`` (least squares); None when d is not positive throughout."""
    if t.size < 3 or np.any(d <= 0):
        return None
    return float(-np.polyfit(t - t[0], np.log(d), 1)[0])


def _time_to_band(dev: FloatArray, V: FloatArray, rates: FloatArray, j: int,
                  tol: float) -> float | None:
    """Eq. 12's linear model from the end state: dev(t) = V exp(-rates t) V^T dev; the first
    time after which |dev_j(t)| <= tol for good (None: never within 1e6 s)."""
    if abs(dev[j]) <= tol:
        return 0.0
    grid = np.concatenate([[0.0], np.logspace(-2, 6, 600)])
    c = V.T @ dev
    traj = (V[j] * c)[None, :] * np.exp(-np.maximum(rates, 0.0)[None, :] * grid[:, None])
    dj = np.abs(traj.sum(axis=1))
    bad = np.flatnonzero(dj > tol)
    if bad.size == 0:
        return 0.0
    k = int(bad[-1]) + 1
    return float(grid[k]) if k < grid.size else None


def judge_convergence(t: FloatArray, u: FloatArray, cost: FloatArray, names: list[str],
                      span: FloatArray, *, u_star: FloatArray | None,
                      u_ci: FloatArray | None, at_bound: list[bool], G: FloatArray,
                      unexcited: FloatArray, rate_scale: float, epsilon: float,
                      noise_floor: float | None, alpha: float, tolerance: float = 0.02,
                      hold: float = 1.0, horizon: float = 5.0, tail: float = 0.25,
                      missing: str = "") -> Convergence:
    """The verdict for one segment from its updates.

    Args:
        t (U,), u (U, q), cost (U,): update times [s], the adapted parameters in the law's
            coordinates (normalised u), J.
        names, span (q,): the parameters and d theta / d u (to report in their units).
        u_star, u_ci (q,): Theta* and its 95 % half-width in u (None: no estimate, say why in
            ``missing``); at_bound: estimate on a bound, per parameter.
        G (q, q): the segment's time-averaged Gram matrix (Eq. 13); unexcited (q,): the
            weight of each parameter in the directions PE finds unexcited.
        rate_scale: Eq. 12's rates are rate_scale * eig(G) [1/s]; epsilon: for the reason.
        noise_floor: J when Theta = Theta* (Eq. 8's residual), None if unknown.
    """
    q = len(names)
    if t.size < 3 or q == 0:
        why = ("no adapted parameter in the segment" if q == 0 else
               "too few updates in the segment")
        return Convergence(False, None, float("nan"), float("nan"), None, tolerance, why,
                           "not adapted")
    fifth = max(1, t.size // 5)
    c0 = float(np.median(cost[:fifth]))
    c1 = float(np.median(cost[-fifth:]))
    T = float(t[-1] - t[0])
    if u_star is None or u_ci is None:
        why = (f"no Theta* estimate ({missing or 'analysis.estimate = false'}): convergence "
               "cannot be judged")
        return Convergence(False, None, c0, c1, None, tolerance, why, "unknown")
    w, V = np.linalg.eigh(0.5 * (G + G.T))
    rates = rate_scale * np.maximum(w, 0.0)
    ts = t - t[0]
    tail_sel = ts >= T - max(tail * T, min(2.0, T))
    dev_all = u - u_star[None, :]
    params: list[dict[str, Any]] = []
    ci_all = np.where(np.isfinite(u_ci), u_ci, np.inf)
    tols = np.maximum(tolerance, 2.0 * ci_all)
    ident = (ci_all <= 0.25) & ~np.asarray(at_bound, dtype=bool)
    # the whole identified vector approaching Theta* (in tolerance units), over the tail
    scaled = np.linalg.norm(dev_all[:, ident] / tols[ident], axis=1) if ident.any() else None
    whole_rate = (_fit_rate(ts[tail_sel], np.maximum(scaled[tail_sel], 1e-12))
                  if scaled is not None else None)
    approaching = whole_rate is not None and whole_rate > 0
    # J at its noise floor: the floor plus the cost the tolerance band allows (Eq. 8:
    # e = alpha S (theta - theta*) + eta), with a factor 2 of slack
    tj = np.where(ident, tols, 0.0)
    band = 0.5 * alpha**2 * float(tj @ np.abs(G) @ tj)
    allowed = 2.0 * ((noise_floor or 0.0) + band)
    at_floor = noise_floor is not None and c1 <= allowed
    for j, name in enumerate(names):
        ci = float(ci_all[j])
        tol = float(tols[j])
        d = np.abs(dev_all[:, j])
        d_end, d_start, d_min = float(d[-1]), float(d[0]), float(d.min())
        rate = _fit_rate(ts[tail_sel], np.maximum(d[tail_sel], 1e-12))
        item: dict[str, Any] = {
            "name": name, "distance": d_end * float(span[j]),
            "distance_start": d_start * float(span[j]), "tolerance": tol * float(span[j]),
            "observed_rate": rate, "convergence_time": None,
            "time_needed_fitted": None, "time_needed_eq12": None}
        outside = np.flatnonzero(d > tol)
        i_in = 0 if outside.size == 0 else int(outside[-1]) + 1
        t12 = _time_to_band(dev_all[-1], V, rates, j, tol)
        at_lim = bool(min(u[-1, j], 1.0 - u[-1, j]) < 1e-3)
        if at_bound[j]:
            status = "stalled" if at_lim or rate is None or rate <= 0 else "converging"
            why = f"{name} {ON_BOUND}"
        elif ci > 0.25:
            status, why = "not identified", (f"{name} not identified: Theta*'s interval "
                                              f"(+-{ci * span[j]:.3g}) spans over a quarter "
                                              "of its range; not judged")
        elif unexcited[j] > 0.5 and d_end > tol and at_floor:
            status, why = "not identified", (f"{name} not identified: its direction is not "
                                              "excited in this segment and J is at its noise "
                                              "floor (the motion does not depend on it); not "
                                              "judged")
        elif i_in < t.size and T - float(ts[i_in]) >= min(hold, 0.5 * T):
            status, why = "converged", ""
            item["convergence_time"] = float(ts[i_in])
        elif d_end <= tol:
            status = "converging"
            held = T - float(ts[min(i_in, t.size - 1)])
            why = f"{name} entered the tolerance only {held:.2f} s before the end"
            item["time_needed_fitted"] = item["time_needed_eq12"] = 0.0
        else:
            need = (float(np.log(d_end / tol) / rate) if rate is not None and rate > 0
                    else None)
            item["time_needed_fitted"] = need
            item["time_needed_eq12"] = t12
            if rate is not None and rate < 0 and d_end > d_min + 2 * tol:
                status = "diverging"
                why = (f"{name} moves away from Theta* ({d_min * span[j]:.3g} at best, "
                       f"{d_end * span[j]:.3g} at the end)")
            elif (need is not None and need <= horizon * max(T, 1e-9)) or (
                    approaching and t12 is not None and t12 <= horizon * max(T, 1e-9)):
                status = "converging"
                need = need if need is not None else t12
                assert need is not None
                why = (f"{name} still approaching Theta*: {d_end * span[j]:.3g} to go, about "
                       f"{need:.1f} s more at the observed rate" + (
                           f", {t12:.1f} s by Eq. 12" if t12 is not None else ""))
            else:
                status = "stalled"
                dist = f"{name} stopped {d_end * span[j]:.3g} from Theta*"
                if at_lim:
                    why = f"{dist}: clamped at its bound"
                elif unexcited[j] > 0.5:
                    why = f"{dist}: its direction is not excited (PE)"
                elif t12 is None or t12 > T:
                    tau = (f"{t12:.0f} s" if t12 is not None else "longer than 1e6 s")
                    why = (f"{dist}: epsilon = {epsilon:g} is too small for this segment "
                           f"({T:.1f} s): Eq. 12 predicts {tau} to reach it")
                else:
                    why = (f"{dist} although Eq. 12 predicts {t12:.1f} s to reach it: the "
                           "law's minimum is not Theta* (the human model may not hold)")
        item["status"], item["reason"] = status, why
        params.append(item)
    judged = [p for p in params if p["status"] != "not identified"]
    statuses = {p["status"] for p in judged}
    status = next((s for s in STATUS_ORDER if s in statuses), "converged")
    reasons = [p["reason"] for p in params if p["reason"]]
    conv_time = None
    if status == "converged":
        if noise_floor is not None and c1 > allowed:
            falling = _fit_rate(ts[tail_sel], np.maximum(cost[tail_sel], 1e-300))
            status = "converging" if falling is not None and falling > 0 else "stalled"
            reasons.append(f"J = {c1:.3g} at the end, above its noise floor {allowed:.3g}")
        else:
            conv_time = max((p["convergence_time"] or 0.0) for p in judged) if judged else None
    dist = np.linalg.norm(dev_all, axis=1)
    obs = observed_decay_rate(ts, dist)
    if status == "converged" and not judged:
        status, conv_time = "unknown", None
        reasons.append("no parameter identified")
    return Convergence(status == "converged", conv_time, c0, c1, obs, tolerance,
                       "; ".join(reasons), status, params,
                       None if noise_floor is None else float(noise_floor))
