"""The filterpy reference: the model of :mod:`dsreplay.velocity._model` run by filterpy.

Per axis, a :class:`filterpy.kalman.KalmanFilter` with

* state ``x = [p, v]`` (CV) or ``[p, v, a]`` (CA) -- or ``[v]`` / ``[v, a]`` when filtering a
  measured velocity -- prior ``x0 = [z_0, 0, ...]``, ``P0 = diag(PRIOR_STD^2)``;
* ``H = [1, 0, ...]``, ``R = sigma_m^2``;
* for every sample k >= 1 its own ``F(dt_k)`` and
  ``Q(dt_k) = Q_continuous_white_noise(n, dt_k, q)`` (exact for any dt); sample 0 is an update
  of the prior only (``F_0 = I``, ``Q_0 = 0``);
* ``batch_filter`` (predict -> update, Joseph form; a NaN sample is passed as ``None``:
  predict only) and, offline, ``rts_smoother`` with the same Fs and Qs. filterpy's smoother
  uses ``Fs[k+1]``, ``Qs[k+1]`` for the step k -> k+1, which is how Fs is laid out here.

This path is slow (a Python loop per sample, ~25k samples/s) and is kept as the reference the
fast paths are tested against, and for ``VelocityConfig(fast=False)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.velocity._model import measurement_matrix, process_noise, transition_matrix

FloatArray = NDArray[np.float64]


def continuous_q(n: int, dt: float, q: float) -> FloatArray:
    """filterpy's ``Q_continuous_white_noise`` (n = 2, 3), or ``[[q dt]]`` for n = 1."""
    if n == 1:
        return process_noise(1, dt, q)
    from filterpy.common import Q_continuous_white_noise  # the reference: imported on use

    return np.asarray(Q_continuous_white_noise(dim=n, dt=dt, spectral_density=q),
                      dtype=np.float64)


def make_filter(n: int, x0: FloatArray, P0: FloatArray, r: float) -> Any:
    """A filterpy ``KalmanFilter(dim_x=n, dim_z=1)`` set to the prior, H and R."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=n, dim_z=1)
    kf.x = np.array(x0, dtype=np.float64)
    kf.P = np.array(P0, dtype=np.float64)
    kf.H = measurement_matrix(n)
    kf.R = np.array([[r]])
    return kf


def filterpy_run(t: FloatArray, z: FloatArray, *, n: int, q: float, r: float,
                 x0: FloatArray, P0: FloatArray, smooth: bool
                 ) -> tuple[FloatArray, FloatArray | None]:
    """Filtered (and smoothed) states (N, n) of one axis with filterpy.

    Args:
        t: (N,) sample times [s]; z: (N,) measurements (NaN = missing).
        n: number of states; q: spectral density; r: measurement variance.
        x0, P0: prior at the first sample.
        smooth: also run the RTS smoother.
    """
    kf = make_filter(n, x0, P0, r)
    dts = np.diff(t)
    Fs = [np.eye(n)] + [transition_matrix(n, float(dt)) for dt in dts]
    Qs = [np.zeros((n, n))] + [continuous_q(n, float(dt), q) for dt in dts]
    zs: list[Any] = [None if not np.isfinite(v) else float(v) for v in z]
    mu, cov, _, _ = kf.batch_filter(zs, Fs=Fs, Qs=Qs)
    xf = np.asarray(mu, dtype=np.float64).reshape(len(z), n)
    if not smooth:
        return xf, None
    xs, _, _, _ = kf.rts_smoother(np.asarray(mu), np.asarray(cov), Fs=Fs, Qs=Qs)
    return xf, np.asarray(xs, dtype=np.float64).reshape(len(z), n)
