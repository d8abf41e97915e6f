"""Noise settings from the data: sigma_m from high-order differences, sigma_w from the spectrum
(smoother) or by maximum likelihood (filter).

Measurement noise (model-free, robust). For white measurement noise of std sigma_m the k-th
order difference ``Delta^k z`` of the samples is Gaussian with variance
``C(2k, k) sigma_m^2`` (20 sigma_m^2 for k = 3), while the motion contributes only about
``s^(k) dt^k`` (jerk * dt^3 for k = 3) -- negligible at 100-1000 Hz for hand-guided motion.
The scale is taken robustly, ``1.4826 * MAD``, so bursts of fast motion, glitches or a few
dropped samples (the differences straddling a gap) do not inflate it::

    sigma_m = 1.4826 * median(|Delta^k z - median(Delta^k z)|) / sqrt(C(2k, k))

Process noise for the smoother: spectral crossover (default for ``method="smoother"``). The
steady-state RTS smoother is, far from the ends, the Wiener smoother of the model, whose gain
at frequency f is ``S_model(f) / (S_model(f) + N0)``: it passes the band where the signal is
above the noise and cuts where it is below. The model's position spectrum (one-sided, per Hz)
is ``2 q / (2 pi f)^(2n)`` and the noise floor ``N0 = 2 sigma_m^2 dt``, so choosing q such that
the model crosses the noise floor where the data does, at f_c, gives
``q = sigma_m^2 dt (2 pi f_c)^(2n)``, i.e. (with q = sigma_w^2 dt_nom)::

    sigma_w = sigma_m (2 pi f_c)^n

f_c is the highest frequency at which the Welch spectrum of the detrended data (segments of
~8 s, averaged over +-15 % bands in log-frequency) is above ``2 N0`` (signal power = noise
power). Matching the crossover rather than the shape makes the choice robust to real motion
not being white-acceleration: on hand-guided (minimum-jerk) and periodic (ellipse) test
trajectories it lands within ~20 % of the RMS-optimal smoother velocity error. Irregular
clocks are treated as regular at dt_nom for the spectrum (NaN samples dropped).

Process noise for the causal filter: maximum likelihood (default for ``method="filter"``).
sigma_w maximises the exact Gaussian log-likelihood of the innovations of the time-varying
Kalman filter (prediction error decomposition, ``-1/2 sum(log(2 pi S_k) + y_k^2 / S_k)``),
a one-dimensional bounded search (``scipy.optimize.minimize_scalar``, ``"bounded"``) over
``log sigma_w`` with sigma_m fixed, the tracking index ``Lambda = sigma_w dt^n / sigma_m``
bounded to ``[1e-9, 10]``. It optimises the one-step prediction, which is what the causal
filter does; for smoothing smooth motion it under-smooths (the white-acceleration model is
misspecified there), hence the spectral rule for the smoother. Long logs are scored on up to
:data:`MLE_BLOCKS` evenly spaced blocks of :data:`MLE_BLOCK` samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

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
#: Welch segment duration [s] and the half-width of the log-frequency averaging band.
SPECTRUM_SEGMENT_S = 8.0
SPECTRUM_BAND = 0.15
#: (signal + noise) / noise power ratio that defines the crossover (2: signal = noise).
CROSSOVER_RATIO = 2.0
_MAD_TO_STD = 1.482602218505602


@dataclass(frozen=True)
class NoiseEstimate:
    """Per-axis noise estimated from the data.

    Attributes:
        measurement_std: (d,) sigma_m [units of the measured quantity].
        process_std: (d,) sigma_w [units of its n-th derivative].
        estimator: ``"spectrum"`` or ``"likelihood"`` (how sigma_w was found).
        crossover_hz: (d,) f_c of the spectral rule (NaN for the likelihood).
        loglik: (d,) log-likelihood at the optimum (NaN for the spectral rule).
    """

    measurement_std: FloatArray
    process_std: FloatArray
    estimator: str
    crossover_hz: FloatArray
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


def process_std_from_spectrum(z: FloatArray, *, n: int, sigma_m: float, dt_nom: float
                              ) -> tuple[float, float]:
    """sigma_w = sigma_m (2 pi f_c)^n from the spectral crossover; returns (sigma_w, f_c)."""
    zf = z[np.isfinite(z)]
    fs = 1.0 / dt_nom
    nperseg = int(min(zf.size, max(256, 2 ** math.ceil(math.log2(fs * SPECTRUM_SEGMENT_S)))))
    from scipy.signal import welch  # only with estimate_noise: scipy.signal is slow to import

    f, P = welch(zf - np.mean(zf), fs=fs, nperseg=nperseg, detrend="linear")
    f, P = f[1:], np.asarray(P[1:], dtype=np.float64)
    logf = np.log(f)
    cs = np.concatenate([[0.0], np.cumsum(P)])
    lo = np.searchsorted(logf, logf - SPECTRUM_BAND)
    hi = np.searchsorted(logf, logf + SPECTRUM_BAND, side="right")
    P_band = (cs[hi] - cs[lo]) / (hi - lo)
    floor = 2.0 * sigma_m**2 * dt_nom
    above = np.nonzero(P_band > CROSSOVER_RATIO * floor)[0]
    f_c = float(f[above[-1]]) if above.size else float(f[0])
    return sigma_m * (2.0 * math.pi * f_c) ** n, f_c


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

    from scipy.optimize import minimize_scalar

    res = minimize_scalar(nll, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
    return float(math.exp(res.x)), float(-res.fun)


def estimate_noise(t: FloatArray, z: FloatArray, n: int, dt_nom: float,
                   derivative_offset: int = 0, estimator: str = "spectrum") -> NoiseEstimate:
    """sigma_m (differences) then sigma_w (``"spectrum"`` or ``"likelihood"``) per column of z."""
    if estimator not in ("spectrum", "likelihood"):
        raise ValueError(f"unknown estimator {estimator!r}")
    d = z.shape[1]
    sm, sw = np.empty(d), np.empty(d)
    fc, ll = np.full(d, np.nan), np.full(d, np.nan)
    for j in range(d):
        sm[j] = measurement_std_from_differences(z[:, j])
        if estimator == "spectrum":
            sw[j], fc[j] = process_std_from_spectrum(z[:, j], n=n, sigma_m=float(sm[j]),
                                                     dt_nom=dt_nom)
        else:
            sw[j], ll[j] = process_std_mle(t, z[:, j], n=n, sigma_m=float(sm[j]), dt_nom=dt_nom,
                                           derivative_offset=derivative_offset)
    return NoiseEstimate(measurement_std=sm, process_std=sw, estimator=estimator,
                         crossover_hz=fc, loglik=ll)
