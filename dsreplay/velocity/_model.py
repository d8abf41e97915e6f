"""The linear Gaussian models shared by every path (filterpy, time-varying loop, steady state).

A chain of ``n`` integrators driven by continuous white noise, observed on its first state::

    state   x = [s, s', ..., s^(n-1)]           (n = 1: random walk, 2: CV, 3: CA)
    motion  x_k = F(dt_k) x_{k-1} + w_k,        w_k ~ N(0, Q(dt_k))
    measure z_k = H x_k + v_k,                  v_k ~ N(0, R),  H = [1, 0, ..., 0],  R = sigma_m^2

with the exact discretisation of ``d^n s / dt^n = w(t)``, ``E[w(t) w(t')] = q delta(t - t')``::

    F_ij = dt^(j-i) / (j-i)!                                    (j >= i, else 0)
    Q_ij = q dt^(2n-1-i-j) / ((n-1-i)! (n-1-j)! (2n-1-i-j))

For n = 2 and n = 3 this is filterpy's ``Q_continuous_white_noise(n, dt, q)``:
``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` and
``q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]``.
Because Q integrates the noise over the actual interval, it stays exact when dt varies
(jitter, dropped samples), unlike the piecewise-constant ``Q_discrete_white_noise``.

Process noise scale. The user gives ``process_std`` sigma_w in the units of the driven
derivative (m/s^2 for CV, m/s^3 for CA). It is turned into the spectral density
``q = sigma_w^2 * dt_nom`` with dt_nom the nominal (median) sample interval, so that over one
nominal step the top state picks up variance ``q dt_nom = (sigma_w dt_nom)^2`` -- the same as
filterpy's ``Q_discrete_white_noise(var=sigma_w^2)`` -- while Q itself stays the exact
continuous one. The steady-state smoothing then depends on the dimensionless tracking index
``Lambda = sigma_w dt^n / sigma_m`` only, as in Bar-Shalom's alpha-beta(-gamma) filters.
"""

from __future__ import annotations

from math import factorial

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Prior std of each derivative order at the first sample (order 0 is the measured quantity):
#: 1 m, 1 m/s, 10 m/s^2, 100 m/s^3 -- loose compared with an F/T arm's hand-guided motion
#: (<= 0.3 m/s, 1-3 m/s^2), so the first few samples dominate the initial estimate.
PRIOR_STD = (1.0, 1.0, 10.0, 100.0)


def transition_matrix(n: int, dt: float) -> FloatArray:
    """F(dt) of an n-integrator chain: ``F_ij = dt^(j-i)/(j-i)!`` for j >= i."""
    F = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            F[i, j] = dt ** (j - i) / factorial(j - i)
    return F


def process_noise(n: int, dt: float, q: float) -> FloatArray:
    """Exact Q(dt) of an n-integrator chain driven by white noise of spectral density q."""
    Q = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            p = 2 * n - 1 - i - j
            Q[i, j] = q * dt**p / (factorial(n - 1 - i) * factorial(n - 1 - j) * p)
    return Q


def measurement_matrix(n: int) -> FloatArray:
    """H = [1, 0, ..., 0] (1, n): only the first state is measured."""
    H = np.zeros((1, n))
    H[0, 0] = 1.0
    return H


def spectral_density(process_std: float, dt_nom: float) -> float:
    """q = sigma_w^2 dt_nom (see the module docstring)."""
    return float(process_std) ** 2 * float(dt_nom)


def scaling(n: int, dt: float) -> FloatArray:
    """D = diag(1, dt, dt^2, ...): x~ = D x has all states in "per step" units.

    In these coordinates F~ = D F D^-1 has entries 1/(j-i)!, independent of dt, which keeps the
    DARE and the recursions well conditioned at 1 kHz.
    """
    return np.asarray(float(dt) ** np.arange(n), dtype=np.float64)


def prior(n: int, z0: float, derivative_offset: int) -> tuple[FloatArray, FloatArray]:
    """Initial state mean and covariance: ``x0 = [z0, 0, ...]``, ``P0 = diag(PRIOR_STD^2)``.

    ``derivative_offset`` is the derivative order of the measured quantity (0 for a position,
    1 for a velocity), which selects the units of :data:`PRIOR_STD`.
    """
    x0 = np.zeros(n)
    x0[0] = z0
    std = np.asarray(PRIOR_STD[derivative_offset:derivative_offset + n], dtype=np.float64)
    return x0, np.diag(std**2)
