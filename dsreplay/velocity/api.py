"""Public entry points: estimate_velocity, filter_velocity, fill_velocity."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dsreplay.errors import ConfigError, DataError
from dsreplay.streams import Streams
from dsreplay.velocity.config import MeasuredModelName, VelocityConfig
from dsreplay.velocity.core import AxisRun, Sampling, run_axis, smoothed_velocity_into
from dsreplay.velocity.noise import estimate_noise

FloatArray = NDArray[np.float64]

_N_STATES = {"cv": 2, "ca": 3}
_N_STATES_MEASURED = {"rw": 1, "cv": 2}
#: Fewest finite samples per axis: the number of states plus two.
MIN_EXTRA_SAMPLES = 2
#: Fewest samples for estimate_noise=True.
MIN_SAMPLES_NOISE = 32
#: Key of the provenance dict :func:`fill_velocity` stores in ``Streams.info``.
INFO_KEY = "velocity_estimation"
#: Samples from which the axes are filtered in parallel threads (the compiled loops and
#: numpy's array passes release the GIL; below this the threads cost more than they save).
PARALLEL_SAMPLES = 200_000
#: At most this many axis threads (where there are two cores or more): one per axis, so that
#: three axes on two cores take 1.5 axes' time, not two (two threads: x and y, then z alone;
#: the hour's 3 axes: 60-66 -> 48-58 ms wall, the same CPU, interleaved).
AXIS_THREADS = 3


@dataclass(frozen=True)
class VelocityEstimate:
    """A velocity estimate and how it was obtained.

    Attributes:
        velocity: (N, d) velocity [m/s].
        acceleration: (N, d) [m/s^2] when the model has an acceleration state (position model
            ``"ca"``, measured-velocity model ``"cv"``), else None.
        position: (N, d) filtered/smoothed position [m] (None for :func:`filter_velocity`).
        measurement_std: (d,) sigma_m used per axis (estimated or from the config).
        process_std: (d,) sigma_w used per axis.
        velocity_std: (d,) the model's steady-state std of the velocity estimate at dt_nominal
            [m/s] (posterior for the filter, smoothed for the smoother).
        model, method: as configured (``model`` is ``"rw"``/``"cv"`` for a measured velocity).
        path: ``"steady-state"``, ``"time-varying"`` or ``"filterpy"`` (``"mixed"`` if the
            axes differ, see ``axis_paths``).
        axis_paths: path per axis.
        noise_estimated: sigma_m and sigma_w were estimated from the data.
        noise_estimator: ``"spectrum"``/``"likelihood"`` if estimated, else ``"config"``.
        transient: largest number of samples run by the exact loop before the steady-state
            recursions took over (N when the whole record ran time-varying or in filterpy).
        dt_nominal: median sample interval [s]; jitter: max |dt/dt_mean - 1|.
        source: ``"position"`` or ``"measured velocity"``.
    """

    velocity: FloatArray
    acceleration: FloatArray | None
    position: FloatArray | None
    measurement_std: FloatArray
    process_std: FloatArray
    velocity_std: FloatArray
    model: str
    method: str
    path: str
    axis_paths: tuple[str, ...]
    noise_estimated: bool
    noise_estimator: str
    transient: int
    dt_nominal: float
    jitter: float
    source: str

    def info(self) -> dict[str, Any]:
        """JSON-friendly provenance (what :func:`fill_velocity` records in ``Streams.info``)."""
        return {
            "source": self.source,
            "model": self.model,
            "method": self.method,
            "path": self.path,
            "axis_paths": list(self.axis_paths),
            "measurement_std": [float(v) for v in self.measurement_std],
            "process_std": [float(v) for v in self.process_std],
            "velocity_std": [float(v) for v in self.velocity_std],
            "noise_estimated": self.noise_estimated,
            "noise_estimator": self.noise_estimator,
            "transient_samples": self.transient,
            "dt_nominal": self.dt_nominal,
            "jitter": self.jitter,
        }


def _check_config(config: object) -> VelocityConfig:
    if not isinstance(config, VelocityConfig):
        raise ConfigError("velocity", f"expected a VelocityConfig, got {type(config).__name__}")
    return config


def _check_inputs(t: ArrayLike, values: ArrayLike, what: str, min_samples: int, *,
                  finite: bool = False) -> tuple[FloatArray, FloatArray, Sampling]:
    """``finite``: the caller found every value finite (its sum is): not summed again."""
    tt = np.asarray(t, dtype=np.float64)
    zz = np.asarray(values, dtype=np.float64)
    if tt.ndim != 1:
        raise DataError(f"t must be 1-D, got shape {tt.shape}")
    if zz.ndim == 1:
        zz = zz[:, None]
    if zz.ndim != 2 or zz.shape[0] != tt.shape[0]:
        raise DataError(f"{what} must have shape (N,) or (N, d) with N = len(t) = {len(tt)}, "
                        f"got {zz.shape}")
    if zz.shape[1] == 0:
        raise DataError(f"{what} has no axis")
    if tt.shape[0] < min_samples:
        raise DataError(f"need at least {min_samples} samples to estimate a velocity, "
                        f"got {tt.shape[0]}")
    if not np.all(np.isfinite(tt)):
        raise DataError("t has non-finite values")
    dt = np.diff(tt)
    if not np.all(dt > 0):
        raise DataError("t must be strictly increasing")
    # a finite sum: every value is finite (NaN and inf propagate); else the checks in full
    if not finite and not np.isfinite(np.sum(zz)):
        if np.any(np.isinf(zz)):
            raise DataError(f"{what} has infinite values (NaN marks a missing sample)")
        short = np.isfinite(zz).sum(axis=0) < min_samples
        if short.any():
            raise DataError(f"{what} axis {int(np.argmax(short))} has fewer than "
                            f"{min_samples} finite samples")
    return tt, np.ascontiguousarray(zz), Sampling.of(tt, dt, scratch=True)


def _run(t: FloatArray, z: FloatArray, *, sampling: Sampling, n: int, sigma_m: float,
         sigma_w: float, config: VelocityConfig, derivative_offset: int,
         into: tuple[FloatArray, int] | None = None, velocity_only: bool = False
         ) -> tuple[list[AxisRun], FloatArray, FloatArray, bool]:
    """Every axis filtered; ``into = (out, state)``: each axis's ``state`` also written to
    its column of ``out`` (N, d) as soon as it is done (beside the other axis' work).
    ``velocity_only`` (a position's smoothed velocity into ``out``, nothing else kept): the
    steady-state path's fused passes (:func:`~dsreplay.velocity.core.smoothed_velocity_into`)
    where they apply; the runs then hold no states."""
    d = z.shape[1]
    if config.estimate_noise:
        if len(t) < MIN_SAMPLES_NOISE:
            raise DataError(f"estimate_noise needs at least {MIN_SAMPLES_NOISE} samples, "
                            f"got {len(t)}")
        est = estimate_noise(t, z, n, sampling.dt_nom, derivative_offset,
                             config.noise_estimator_value)
        sm, sw = est.measurement_std, est.process_std
    else:
        sm, sw = np.full(d, sigma_m), np.full(d, sigma_w)
    smooth = config.method == "smoother"

    fused = (velocity_only and smooth and config.fast and into is not None
             and (derivative_offset, into[1]) in ((0, 1), (1, 0)))  # the velocity state

    def one(j: int) -> AxisRun:
        if fused and into is not None:
            done = smoothed_velocity_into(t, z[:, j], into[0][:, j], n=n,
                                          sigma_m=float(sm[j]), sigma_w=float(sw[j]),
                                          sampling=sampling, regular_tol=config.regular_tol,
                                          derivative_offset=derivative_offset)
            if done is not None:
                return done
        r = run_axis(t, z[:, j], n=n, sigma_m=float(sm[j]), sigma_w=float(sw[j]),
                     sampling=sampling, smooth=smooth, fast=config.fast,
                     regular_tol=config.regular_tol, derivative_offset=derivative_offset,
                     keep_filtered=not smooth)  # only the smoothed states are returned
        if smooth and r.smoothed is not None:  # the filtered states are not used: free them
            r = replace(r, filtered=r.smoothed)
        if into is not None:
            into[0][:, j] = r.filtered[into[1]]
        return r

    workers = min(d, AXIS_THREADS) if (os.cpu_count() or 1) >= 2 else 1
    if workers < 2 or not config.fast or len(t) < PARALLEL_SAMPLES:
        return [one(j) for j in range(d)], sm, sw, config.estimate_noise
    from dsreplay.velocity import _loops  # noqa: F401  (imported once, before the threads)

    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="dsreplay-velocity") as pool:
        runs = list(pool.map(one, range(d)))  # each axis on its own; the same numbers
    return runs, sm, sw, config.estimate_noise


def _assemble(runs: list[AxisRun], state: int, smooth: bool) -> FloatArray:
    """One state of every axis as the columns of an (N, d) array."""
    out = np.empty((runs[0].filtered.shape[1], len(runs)))
    for j, r in enumerate(runs):
        out[:, j] = (r.smoothed if smooth and r.smoothed is not None else r.filtered)[state]
    return out


def _estimate(runs: list[AxisRun], *, sm: FloatArray, sw: FloatArray, estimated: bool,
              estimator: str,
              sampling: Sampling, model: str, method: str, n: int, velocity_state: int,
              source: str, full: bool = True,
              velocity: FloatArray | None = None) -> VelocityEstimate:
    """``full=False``: the velocity only (``acceleration`` and ``position`` None);
    ``velocity``: already assembled (:func:`_run`'s ``into``)."""
    smooth = method == "smoother"
    paths = tuple(r.path for r in runs)
    vstd = np.array([(r.std_smoother if smooth else r.std_filter)[velocity_state] for r in runs])
    return VelocityEstimate(
        velocity=_assemble(runs, velocity_state, smooth) if velocity is None else velocity,
        acceleration=_assemble(runs, velocity_state + 1, smooth)
        if full and velocity_state + 1 < n else None,
        position=_assemble(runs, 0, smooth) if full and velocity_state == 1 else None,
        measurement_std=np.asarray(sm, dtype=np.float64),
        process_std=np.asarray(sw, dtype=np.float64),
        velocity_std=vstd,
        model=model, method=method,
        path=paths[0] if len(set(paths)) == 1 else "mixed",
        axis_paths=paths,
        noise_estimated=estimated,
        noise_estimator=estimator if estimated else "config",
        transient=max(r.transient for r in runs),
        dt_nominal=sampling.dt_nom, jitter=sampling.jitter, source=source)


def estimate_velocity(t: ArrayLike, position: ArrayLike,
                      config: VelocityConfig | None = None) -> VelocityEstimate:
    """Estimate the velocity from a sampled position with a CV or CA Kalman filter/smoother.

    Each column of ``position`` is filtered independently (state ``[p, v]`` or ``[p, v, a]``,
    see :mod:`dsreplay.velocity._model`), by the steady-state path when sampling is regular,
    the exact time-varying loop when not, or filterpy when ``config.fast`` is False.

    Args:
        t: (N,) sample times [s], strictly increasing.
        position: (N,) or (N, d) positions [m]; NaN marks a missing sample.
        config: settings (default :class:`VelocityConfig()`).

    Raises:
        DataError: too few samples (fewer than states + 2 finite ones per axis), bad shapes,
            non-increasing t, infinite values.
        ConfigError: ``config`` is not a VelocityConfig.
    """
    return _from_position(t, position, config, full=True)


def _from_position(t: ArrayLike, position: ArrayLike, config: VelocityConfig | None, *,
                   full: bool, finite: bool = False) -> VelocityEstimate:
    cfg = _check_config(VelocityConfig() if config is None else config)
    n = _N_STATES[cfg.model]
    tt, zz, sampling = _check_inputs(t, position, "position", n + MIN_EXTRA_SAMPLES,
                                     finite=finite)
    velocity = np.empty(zz.shape)
    runs, sm, sw, est = _run(tt, zz, sampling=sampling, n=n, sigma_m=cfg.measurement_std,
                             sigma_w=cfg.process_std_value, config=cfg, derivative_offset=0,
                             into=(velocity, 1), velocity_only=not full)
    return _estimate(runs, sm=sm, sw=sw, estimated=est, estimator=cfg.noise_estimator_value,
                     sampling=sampling, model=cfg.model, method=cfg.method, n=n,
                     velocity_state=1, source="position", full=full, velocity=velocity)


def filter_velocity(t: ArrayLike, velocity: ArrayLike, config: VelocityConfig | None = None, *,
                    model: MeasuredModelName | None = None,
                    measurement_std: float | None = None,
                    process_std: float | None = None) -> VelocityEstimate:
    """Filter/smooth a measured velocity with a model of the velocity itself.

    ``model="rw"``: state ``x = [v]``, ``F = 1``, ``Q = q dt`` (random walk, white
    acceleration); ``model="cv"``: ``x = [v, a]``, white jerk, also returns the acceleration.
    ``H = [1, ...]``, ``R = measurement_std^2`` [(m/s)^2]. The keyword arguments override
    ``config.measured_model``, ``measured_std`` and ``measured_process_std``; ``method``,
    ``fast``, ``regular_tol`` and ``estimate_noise`` come from ``config``.

    Args:
        t: (N,) sample times [s]; velocity: (N,) or (N, d) measured velocity [m/s].
    """
    cfg = _check_config(VelocityConfig() if config is None else config)
    changes: dict[str, Any] = {}
    if model is not None:
        changes["measured_model"] = model
    if measurement_std is not None:
        changes["measured_std"] = measurement_std
    if process_std is not None:
        changes["measured_process_std"] = process_std
    if changes:
        cfg = replace(cfg, **changes)
    return _from_measured(t, velocity, cfg, full=True)


def _from_measured(t: ArrayLike, velocity: ArrayLike, cfg: VelocityConfig, *,
                   full: bool) -> VelocityEstimate:
    """:func:`filter_velocity` with ``cfg`` as given; ``full=False``: the velocity only (no
    acceleration), by the fused passes where they apply."""
    n = _N_STATES_MEASURED[cfg.measured_model]
    tt, vv, sampling = _check_inputs(t, velocity, "velocity", n + MIN_EXTRA_SAMPLES)
    out = np.empty(vv.shape)
    runs, sm, sw, est = _run(tt, vv, sampling=sampling, n=n, sigma_m=cfg.measured_std,
                             sigma_w=cfg.measured_process_std_value, config=cfg,
                             derivative_offset=1, into=(out, 0), velocity_only=not full)
    return _estimate(runs, sm=sm, sw=sw, estimated=est, estimator=cfg.noise_estimator_value,
                     sampling=sampling, model=cfg.measured_model, method=cfg.method, n=n,
                     velocity_state=0, source="measured velocity", full=full, velocity=out)


def fill_velocity(streams: Streams, config: VelocityConfig | None = None) -> Streams:
    """Streams with ``velocity`` filled in; what was done goes to ``info["velocity_estimation"]``.

    * No measured velocity, or ``config.replace_measured``: the velocity is estimated from the
      position (all three axes, :func:`estimate_velocity`).
    * A measured velocity is otherwise kept as ``velocity``.
    * A measured velocity is always copied to ``extras["velocity_raw"]``; with
      ``config.filter_measured`` its filtered version (:func:`filter_velocity`) is stored in
      ``extras["velocity_filtered"]``.

    A position (measured velocity) axis without any finite sample gets a NaN estimated
    (filtered) velocity; the axes used are recorded in the info.
    """
    cfg = _check_config(VelocityConfig() if config is None else config)
    measured = streams.velocity
    extras = dict(streams.extras)
    info: dict[str, Any] = {"measured_velocity": measured is not None}
    if measured is not None:
        extras["velocity_raw"] = np.array(measured, dtype=np.float64)
        if cfg.filter_measured:
            vm = np.asarray(measured, dtype=np.float64)
            cols = [j for j in range(vm.shape[1]) if np.isfinite(vm[:, j]).any()]
            filtered = np.full(vm.shape, np.nan)
            if cols:
                # the velocity only: the fused passes (bit-equal to the full estimate, tested)
                fv = _from_measured(streams.t, vm[:, cols], cfg, full=False)
                filtered[:, cols] = fv.velocity
                info["filtered_measured"] = {**fv.info(), "axes_filtered": cols}
            extras["velocity_filtered"] = filtered
    if measured is None or cfg.replace_measured:
        pos = np.asarray(streams.position, dtype=np.float64)
        all_finite = bool(np.isfinite(np.sum(pos)))
        usable = (list(range(pos.shape[1])) if all_finite else
                  [j for j in range(pos.shape[1]) if np.isfinite(pos[:, j]).any()])
        if not usable:
            raise DataError("no position axis has a finite sample: cannot estimate a velocity")
        est = _from_position(streams.t, pos[:, usable] if len(usable) < pos.shape[1] else pos,
                             cfg, full=False, finite=all_finite)  # the velocity alone is kept
        if len(usable) == pos.shape[1]:
            velocity = est.velocity
        else:
            velocity = np.full(pos.shape, np.nan)
            velocity[:, usable] = est.velocity
        info.update(est.info())
        info["axes_estimated"] = usable
        info["replaced_measured"] = measured is not None
    else:
        velocity = np.array(measured, dtype=np.float64)
        info["source"] = "measured"
    out = streams.with_velocity(velocity, **{INFO_KEY: info})
    return replace(out, extras=extras)
