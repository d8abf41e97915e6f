"""Noise settings from the data: sigma_m from high-order differences, sigma_w by likelihood.

Measurement noise (model-free, robust). For white measurement noise of std sigma_m the k-th
order difference ``Delta^k z`` of the samples is Gaussian with variance
``C(2k, k) sigma_m^2`` (20 sigma_m^2 for k = 3), while the motion contributes only about
``s^(k) dt^k`` (jerk * dt^3 for k = 3) -- negligible at 100-1000 Hz for hand-guided motion.
The scale is taken robustly, ``1.4826 * MAD``, so bursts of fast motion, steps or a few
dropped samples (the differences straddling a gap) do not inflate it::

    sigma_m = 1.4826 * median(|Delta^k z - median(Delta^k z)|) / sqrt(C(2k, k))

Process noise (maximum likelihood given sigma_m). sigma_w maximises the exact Gaussian
log-likelihood of the innovations of the time-varying Kalman filter (the prediction error
decomposition, ``-1/2 sum(log(2 pi S_k) + y_k^2 / S_k)``), a one-dimensional bounded search
(``scipy.optimize.minimize_scalar``, method ``"bounded"``) over ``log sigma_w``. The bounds
are set on the tracking index ``Lambda = sigma_w dt^n / sigma_m in [1e-9, 10]``. Long logs are
scored on up to :data:`MLE_BLOCKS` evenly spaced blocks of :data:`MLE_BLOCK` samples (each
started from the diffuse prior), which keeps the search fast and covers the whole log.
Fixing sigma_m first (instead of a joint 2-D likelihood search) keeps sigma_m from absorbing
model mismatch of the white-acceleration model on real motion, which the likelihood tends to
explain as extra measurement noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from dsreplay.errors import DataError
from dsreplay.velocity.core import loglik_axis

FloatArray = NDArray[np.float64]

#: Difference order of the measurement-noise estimate.
DIFF_ORDER = 3
#: Samples per likelihood block and the most blocks scored.
MLE_BLOCK = 20_000
MLE_BLOCKS = 5
#: Bounds of the tracking index sigma_w dt^n / sigma_m searched by the likelihood.
LAMBDA_BOUNDS = (1e-9, 10.0)
_MAD_TO_STD = 1.482602218505602


@dataclass(frozen=True)
class NoiseEstimate:
    """Per-axis noise estimated from the data.

    Attributes:
        measurement_std: (d,) sigma_m [units of the measured quantity].
        process_std: (d,) sigma_w [units of its n-th derivative].
        loglik: (d,) log-likelihood at the optimum (on the scored blocks).
    """

    measurement_std: FloatArray
    process_std: FloatArray
    loglik: FloatArray


def measurement_std_from_differences(z: FloatArray, order: int = DIFF_ORDER) -> float:
    """Robust sigma_m of one axis z (N,) from its ``order``-th differences (NaN skipped)."""
    zf = z[np.isfinite(z)]
    d = np.diff(zf, n=order)
    if d.size < 8:
        raise DataError(f"need at least {order + 8} finite samples to estimate the noise")
    mad = float(np.median(np.abs(d - np.median(d))))
    if mad == 0.0:
        # quantised or constant data: fall back to the plain std, then to a tiny floor
        sd = float(np.std(d))
        mad = sd / _MAD_TO_STD if sd > 0 else 1e-12 * max(1.0, float(np.max(np.abs(zf))))
    return _MAD_TO_STD * mad / math.sqrt(math.comb(2 * order, order))


def _blocks(n_samples: int) -> list[slice]:
    if n_samples <= MLE_BLOCK * MLE_BLOCKS:
        return [slice(0, n_samples)]
    starts = np.linspace(0, n_samples - MLE_BLOCK, MLE_BLOCKS).astype(int)
    return [slice(int(s), int(s) + MLE_BLOCK) for s in starts]


def process_std_mle(t: FloatArray, z: FloatArray, *, n: int, sigma_m: float, dt_nom: float,
                    derivative_offset: int) -> tuple[float, float]:
    """sigma_w maximising the likelihood of one axis given sigma_m; returns (sigma_w, loglik)."""
    blocks = [b for b in _blocks(len(z)) if np.isfinite(z[b]).sum() > n + 1]
    lo = math.log(LAMBDA_BOUNDS[0] * sigma_m / dt_nom**n)
    hi = math.log(LAMBDA_BOUNDS[1] * sigma_m / dt_nom**n)

    def nll(log_sw: float) -> float:
        sw = math.exp(log_sw)
        return -sum(loglik_axis(t[b], z[b], n=n, sigma_m=sigma_m, sigma_w=sw, dt_nom=dt_nom,
                                derivative_offset=derivative_offset)
                    for b in blocks)

    res = minimize_scalar(nll, bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-3})
    return float(math.exp(res.x)), float(-res.fun)


def estimate_noise(t: FloatArray, z: FloatArray, n: int, dt_nom: float,
                   derivative_offset: int = 0) -> NoiseEstimate:
    """sigma_m (differences) then sigma_w (likelihood) for every column of z (N, d)."""
    sm = np.empty(z.shape[1])
    sw = np.empty(z.shape[1])
    ll = np.empty(z.shape[1])
    for j in range(z.shape[1]):
        sm[j] = measurement_std_from_differences(z[:, j])
        sw[j], ll[j] = process_std_mle(t, z[:, j], n=n, sigma_m=float(sm[j]), dt_nom=dt_nom,
                                       derivative_offset=derivative_offset)
    return NoiseEstimate(measurement_std=sm, process_std=sw, loglik=ll)
