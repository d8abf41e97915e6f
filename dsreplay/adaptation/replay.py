"""Replay the adaptation law offline over recorded streams (t, x_r, xdot_r, F_ext).

Updates happen every ``dt`` from the first sample: t_u = t_0 + u * dt, u = 1, 2, ...
Window samples (Eq. 4) are linearly interpolated from the streams at t_u - k * window / K,
clamped to the first sample for the first window. The force gate compares ||F_ext(t_u)||
with ``force_threshold``. The mode (active DS) advances by the task's switching rule after
each update, or follows a logged mode sequence when given.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from dsreplay.adaptation.hyper import Hyperparameters
from dsreplay.adaptation.law import coordinate_scale, law_step, sample_offsets
from dsreplay.ds.base import Task
from dsreplay.ds.params import Parameters
from dsreplay.errors import ConfigError, DataError, DivergenceError, DsreplayError
from dsreplay.streams.series import Streams

FloatArray = NDArray[np.float64]
Engine = Literal["auto", "fast", "reference"]


@dataclass(frozen=True)
class Windows:
    """Everything the law reads from the streams, precomputed for all U updates.

    Attributes:
        t: (U,) update times [s from the first sample].
        x: (U, K, m) window positions x_r(t_u - k window / K).
        v: (U, K, m) window velocities xdot_r(t_u - k window / K).
        force: (U,) ||F_ext(t_u)||.
    """

    t: FloatArray
    x: FloatArray
    v: FloatArray
    force: FloatArray

    @property
    def n(self) -> int:
        return int(self.t.shape[0])


def update_times(t: FloatArray, dt: float) -> FloatArray:
    """t_u = t_0 + u dt for u = 1.. while t_u <= t_end (tolerance 1e-9 s)."""
    n = int(np.floor((t[-1] - t[0]) / dt + 1e-9))
    return np.asarray(t[0] + dt * np.arange(1, n + 1), dtype=np.float64)


def interp_columns(tq: FloatArray, t: FloatArray, *ys: FloatArray) -> list[FloatArray]:
    """``np.interp`` of every column of each ``y`` (N, d) at times ``tq`` (any shape)."""
    flat = tq.ravel()
    return [np.stack([np.interp(flat, t, y[:, j]) for j in range(y.shape[1])], axis=-1)
            .reshape((*tq.shape, y.shape[1])) for y in ys]


def make_windows(streams: Streams, hyper: Hyperparameters) -> Windows:
    """Interpolate the Eq. 4 window samples at every update time."""
    t = streams.t
    tu = update_times(t, hyper.dt)
    if tu.size == 0:
        raise DataError(f"the log lasts {streams.duration:.3f} s, shorter than one update "
                        f"period dt = {hyper.dt} s")
    if streams.velocity is None:
        raise DataError("streams carry no velocity; estimate it first (dsreplay.velocity)")
    U, K, m = tu.size, hyper.samples, len(streams.axes)
    x, v, force = np.empty((U, K, m)), np.empty((U, K, m)), np.empty(U)
    from dsreplay.adaptation._fast import windows_kernel  # numba, on first use

    windows_kernel(t, np.ascontiguousarray(streams.position), np.ascontiguousarray(
        streams.velocity), np.ascontiguousarray(streams.wrench), np.array(streams.axis_index,
        dtype=np.int64), tu, sample_offsets(hyper), x, v, force)
    return Windows(tu, x, v, force)


def make_windows_reference(streams: Streams, hyper: Hyperparameters) -> Windows:
    """:func:`make_windows` with ``np.interp`` (the reference the kernel is tested against)."""
    t = streams.t
    tu = update_times(t, hyper.dt)
    tq = tu[:, None] + sample_offsets(hyper)[None, :]
    x, v = interp_columns(tq, t, streams.x, streams.xdot)
    return Windows(tu, x, v, np.interp(tu, t, streams.force_norm))


@dataclass(frozen=True)
class ReplayResult:
    """The law's trajectory: one row per update.

    Attributes:
        t: (U,) update times [s from the first sample].
        theta: (U, p) Theta after each update; ``theta0`` before the first.
        error: (U, m) e(t) of Eq. 4.
        cost: (U,) J(t) in the chosen cost form.
        gate: (U,) whether ||F_ext|| > force_threshold (adaptation on).
        mode: (U,) index of the active DS (``task.modes``).
        grad: (U, p) dJ/dTheta in the step's coordinates.
        S: (U, m, p) Eq. 11 with alpha = 1, in the step's coordinates.
        info: (U, p, p) the cost's Gauss-Newton matrix (S^T S for mean-error), or None.
        scale: (p,) d theta / d coordinate (max - min when normalised, else 1).
    """

    t: FloatArray
    theta: FloatArray
    theta0: FloatArray
    error: FloatArray
    cost: FloatArray
    gate: NDArray[np.bool_]
    mode: NDArray[np.int64]
    grad: FloatArray
    S: FloatArray
    info: FloatArray | None
    scale: FloatArray
    param_names: tuple[str, ...]
    hyper: Hyperparameters
    parameters: Parameters
    engine: str
    force: FloatArray = field(repr=False, default_factory=lambda: np.zeros(0))

    @property
    def theta_final(self) -> FloatArray:
        return self.theta[-1].copy() if self.t.size else self.theta0.copy()

    def theta_at(self, t: FloatArray) -> FloatArray:
        """Theta in force at times ``t`` (zero-order hold; theta0 before the first update)."""
        i = np.searchsorted(self.t, np.asarray(t), side="right") - 1
        if not self.theta.shape[0]:
            return np.broadcast_to(self.theta0, (*i.shape, self.theta0.shape[0])).astype(
                np.float64)
        out = np.asarray(self.theta[np.maximum(i, 0)], dtype=np.float64)  # no (U+1, p) copy
        out[i < 0] = self.theta0
        return out

    def mode_at(self, t: FloatArray) -> NDArray[np.int64]:
        i = np.searchsorted(self.t, np.asarray(t), side="right") - 1
        if not self.mode.size:
            return np.zeros(i.shape, dtype=np.int64)
        return np.asarray(self.mode[np.maximum(i, 0)], dtype=np.int64)  # before: the first

    def normalized_theta(self) -> FloatArray:
        return self.parameters.normalize(self.theta)


def _check_inputs(task: Task, streams: Streams, params: Parameters) -> None:
    if params.names != task.param_names:
        raise ConfigError("task.params", f"parameters {params.names} do not match the task's "
                          f"{task.param_names}")
    if len(streams.axes) != task.dim:
        raise ConfigError("streams.axes", f"task {task.kind!r} lives on {task.dim} axes, the "
                          f"streams have {list(streams.axes)}")
    if streams.velocity is None:
        raise DataError("streams carry no velocity; estimate it first (dsreplay.velocity)")


def replay(task: Task, streams: Streams, hyper: Hyperparameters,
           params: Parameters | None = None, *, engine: Engine = "auto",
           keep_info: bool = True, modes: NDArray[np.int64] | None = None,
           initial_step: int = 0, windows: Windows | None = None) -> ReplayResult:
    """Replay Eqs. 4-7 over ``streams``; ``params`` default to the task's.

    ``engine="fast"`` runs the compiled kernel (built-in tasks), ``"reference"`` the
    vectorised numpy law one update at a time, ``"auto"`` the fast one where it exists.
    ``modes`` (U,), if given, fixes the active DS at each update (e.g. a logged mode).
    ``windows`` may be passed to reuse the interpolation across hyper-parameter sets that
    share ``window``, ``samples`` and ``dt``.
    """
    params = params or task.parameters
    _check_inputs(task, streams, params)
    if params.adapt.any() and hyper.normalize and not params.bounded:
        raise ConfigError("adaptation.normalize", "normalised steps need finite min and max "
                          "for every parameter; set bounds or normalize = false")
    w = windows or make_windows(streams, hyper)
    if w.x.shape[1] != hyper.samples:
        raise ConfigError("adaptation.samples", "windows were made for other samples")
    scale = coordinate_scale(params, hyper)
    kind = task.kernel
    if engine == "fast" and kind is None:
        raise ConfigError("engine", f"no compiled kernel for task {task.kind!r}")
    use_fast = kind is not None and engine != "reference"
    if modes is not None and np.shape(modes) != (w.n,):
        raise DataError(f"modes must have one entry per update ({w.n})")
    if use_fast:
        assert kind is not None
        out = _replay_fast(kind, task, w, params, hyper, scale, keep_info, modes, initial_step)
    else:
        out = _replay_reference(task, w, params, hyper, scale, keep_info, modes, initial_step)
    theta, err, cost, mode, grad, S, info = out
    bad = ~np.isfinite(theta).all(axis=1)
    if bad.any():
        u = int(np.argmax(bad))
        raise DivergenceError(
            f"the law produced non-finite parameters at t = {w.t[u] - streams.t[0]:.2f} s "
            f"(h = {hyper.h} or epsilon = {hyper.epsilon} too large for the parameter "
            "bounds?); reduce adaptation.h / adaptation.epsilon or use normalize = true")
    return ReplayResult(
        t=w.t - streams.t[0], theta=theta, theta0=params.init.copy(), error=err, cost=cost,
        gate=w.force > hyper.force_threshold, mode=mode, grad=grad, S=S,
        info=info if keep_info else None, scale=scale, param_names=params.names,
        hyper=hyper, parameters=params, engine="fast" if use_fast else "reference",
        force=w.force,
    )


_Out = tuple[FloatArray, FloatArray, FloatArray, NDArray[np.int64], FloatArray, FloatArray,
             FloatArray]


def _allocate(U: int, m: int, p: int, keep_info: bool) -> _Out:
    return (np.zeros((U, p)), np.zeros((U, m)), np.zeros(U), np.zeros(U, dtype=np.int64),
            np.zeros((U, p)), np.zeros((U, m, p)),
            np.zeros((U, p, p) if keep_info else (0, p, p)))


def _replay_reference(task: Task, w: Windows, params: Parameters, hyper: Hyperparameters,
                      scale: FloatArray, keep_info: bool,
                      modes: NDArray[np.int64] | None, initial_step: int) -> _Out:
    theta_o, err_o, cost_o, mode_o, grad_o, S_o, info_o = _allocate(
        w.n, task.dim, params.p, keep_info)
    theta = params.init.copy()
    step = initial_step
    gate = w.force > hyper.force_threshold
    for u in range(w.n):
        mode = int(modes[u]) if modes is not None else task.cycle[step]
        r = law_step(task, theta, mode, w.x[u], w.v[u], bool(gate[u]), params, hyper, scale)
        theta = r.theta
        theta_o[u], err_o[u], cost_o[u], mode_o[u] = theta, r.error, r.cost, mode
        grad_o[u], S_o[u] = r.grad, r.S
        if keep_info:
            info_o[u] = r.info
        if modes is None:
            step = task.next_step(step, w.x[u, 0], theta, float(w.force[u]),
                                  hyper.force_threshold)
    return theta_o, err_o, cost_o, mode_o, grad_o, S_o, info_o


def _replay_fast(kind: int, task: Task, w: Windows, params: Parameters,
                 hyper: Hyperparameters, scale: FloatArray, keep_info: bool,
                 modes: NDArray[np.int64] | None, initial_step: int) -> _Out:
    out = _allocate(w.n, task.dim, params.p, keep_info)
    theta_o, err_o, cost_o, mode_o, grad_o, S_o, info_o = out
    from dsreplay.adaptation._fast import kernel_constants, replay_kernel  # numba

    consts = kernel_constants(kind, task.modes[0].ds.constants())
    mode_index = np.array([m.index for m in task.modes], dtype=np.int64)
    logged = (np.asarray(modes, dtype=np.int64) if modes is not None
              else np.zeros(0, dtype=np.int64))
    replay_kernel(
        kind, consts, np.ascontiguousarray(w.x), np.ascontiguousarray(w.v),
        w.force > hyper.force_threshold, w.force, params.init.astype(np.float64),
        params.lower, params.upper, scale.astype(np.float64), params.adapt, mode_index,
        np.array(task.cycle, dtype=np.int64), 1 if task.switching == "attractor" else 0,
        float(task.switch_radius), float(hyper.force_threshold), float(hyper.epsilon),
        float(hyper.h), float(hyper.step_factor), hyper.cost == "per-sample", int(initial_step),
        logged, keep_info, theta_o, err_o, cost_o, mode_o, grad_o, S_o, info_o)
    return out


def replay_many(task: Task, streams: Streams, hypers: Sequence[Hyperparameters],
                params: Parameters | None = None, *, workers: int | None = None,
                keep_info: bool = False, engine: Engine = "auto",
                on_done: Callable[[int], None] | None = None,
                ) -> list[ReplayResult | DsreplayError]:
    """Replay several hyper-parameter sets over the same streams.

    The window interpolation is shared by sets with equal (window, samples, dt); the compiled
    kernel releases the GIL, so ``workers`` threads (default: the CPU count) run in parallel.
    A set whose replay fails gives its :class:`DsreplayError` in place of a result.
    """
    cache: dict[tuple[float, int, float], Windows] = {}
    for h in hypers:
        key = (h.window, h.samples, h.dt)
        if key not in cache:
            cache[key] = make_windows(streams, h)

    def one(i: int) -> ReplayResult | DsreplayError:
        h = hypers[i]
        try:
            return replay(task, streams, h, params, engine=engine, keep_info=keep_info,
                          windows=cache[(h.window, h.samples, h.dt)])
        except DsreplayError as exc:
            return exc
        finally:
            if on_done is not None:
                on_done(i)

    n = workers or os.cpu_count() or 1
    if n <= 1 or len(hypers) <= 1:
        return [one(i) for i in range(len(hypers))]
    with ThreadPoolExecutor(max_workers=n) as pool:
        return list(pool.map(one, range(len(hypers))))


def replay_summary(result: ReplayResult) -> dict[str, Any]:
    """Small JSON-able digest of a replay."""
    return {
        "updates": int(result.t.size),
        "adapting_updates": int(result.gate.sum()),
        "engine": result.engine,
        "theta0": result.theta0.tolist(),
        "theta_final": result.theta_final.tolist(),
    }
