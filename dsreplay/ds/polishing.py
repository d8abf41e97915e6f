"""Polishing: a polar limit cycle reshaped by translation, scaling and rotation (Sec. II-B-1).

In the normalised frame z = T(Theta) x = diag(1/a, 1/b) R(phi)^T (x - c) the base DS is the
polar limit cycle r' = -convergence_rate (r - r0), angle' = omega; Eq. 3 maps it back:
f(x; Theta) = R(phi) diag(a, b) fhat(T(Theta) x). The limit cycle is the ellipse with centre
c = (cx, cy), semi-axes r0*a and r0*b (radius r0 = 1 by default), rotated by phi.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dsreplay.ds import _kernels
from dsreplay.ds.base import Array, DynamicalSystem, compiled_ready

#: Points (the broadcast size) from which :meth:`PolishingDS.__call__` runs compiled (the
#: analysis' batch-fit calls have about 2000 points: 70-110 us instead of 110-190 us).
COMPILED_SIZE = 1024


def _one_set(x: Array, theta: Array) -> bool:
    """Points (n, 2) and one parameter set (5,), real float64: :func:`polishing_points`."""
    return (isinstance(x, np.ndarray) and isinstance(theta, np.ndarray)
            and x.dtype == np.float64 and theta.dtype == np.float64 and x.ndim == 2
            and x.shape[1] == 2 and theta.shape == (5,) and compiled_ready())


def _compiled_ok(x: Array, theta: Array) -> bool:
    """Real float64 arrays, large enough, and numba already in the process (no start-up of
    its own: the configuration, ``report`` and small calls stay on numpy; with the kernels
    compiled ahead of time and no numba, the numpy formula, as fast on these broadcasts)."""
    if not (isinstance(x, np.ndarray) and isinstance(theta, np.ndarray)
            and x.dtype == np.float64 and theta.dtype == np.float64
            and x.ndim >= 1 and x.shape[-1] == 2 and theta.ndim >= 1 and theta.shape[-1] == 5
            and "numba" in sys.modules):
        return False
    try:
        shape = np.broadcast_shapes(x.shape[:-1], theta.shape[:-1])
    except ValueError:  # the numpy formula raises its own error
        return False
    return math.prod(shape) >= COMPILED_SIZE


@dataclass(frozen=True)
class PolishingDS(DynamicalSystem):
    """Eq. 3 applied to the polar limit cycle; Theta = (cx, cy, a, b, phi).

    Constants: ``omega`` [rad/s], ``convergence_rate`` [1/s] (the paper's alpha of the radial
    dynamics), ``radius`` r0 (dimensionless; semi-axes are r0*a, r0*b), ``velocity_limit``
    [m/s] (norm clipping of f; 0.2 m/s in the paper).
    """

    omega: float = 1.5
    convergence_rate: float = 2.0
    radius: float = 1.0
    velocity_limit: float = 0.2

    name: ClassVar[str] = "polishing"
    param_names: ClassVar[tuple[str, ...]] = ("cx", "cy", "a", "b", "phi")  # type: ignore[misc]
    dim: ClassVar[int] = 2  # type: ignore[misc]

    def __call__(self, x: Array, theta: Array) -> Array:
        """Eq. 3: f(x; Theta) = R(phi) diag(a, b) fhat(diag(1/a, 1/b) R(phi)^T (x - c)).

        Real float64 inputs of :data:`COMPILED_SIZE` points or more (or points (n, 2) and one
        parameter set), in a process with numba or the kernels compiled ahead of time loaded:
        one compiled loop (:mod:`dsreplay.ds._compiled`), the same numbers."""
        cx, cy, a, b, phi = (theta[..., i] for i in range(5))
        if _one_set(x, theta):
            from dsreplay.ds._compiled import polishing_points

            n = x.shape[0]
            v0, v1 = np.empty(n), np.empty(n)
            polishing_points(np.ascontiguousarray(x[:, 0]), np.ascontiguousarray(x[:, 1]),
                             float(cx), float(cy), float(np.cos(phi)), float(np.sin(phi)),
                             float(1.0 / a), float(1.0 / b), float(a), float(b),
                             float(self.omega), float(self.convergence_rate),
                             float(self.radius), float(self.velocity_limit), v0, v1)
            return np.stack((v0, v1), axis=-1)
        if _compiled_ok(x, theta):
            from dsreplay.ds._compiled import polishing_field

            shape = np.broadcast_shapes(x.shape[:-1], theta.shape[:-1])
            out = np.empty((*shape, 2))
            polishing_field(x[..., 0], x[..., 1], cx, cy, np.cos(phi), np.sin(phi), 1.0 / a,
                            1.0 / b, a, b, self.omega, self.convergence_rate, self.radius,
                            self.velocity_limit, out[..., 0], out[..., 1])
            return out
        v0, v1 = _kernels.polishing(x[..., 0], x[..., 1], cx, cy, a, b, phi, self.omega,
                                    self.convergence_rate, self.radius, self.velocity_limit)
        return np.stack((v0, v1), axis=-1)

    def compiled_kernel(self) -> int | None:
        return _kernels.POLISHING if type(self) is PolishingDS else None

    def difference_columns(self, x: Array, thetas: Array, f0: Array, scale: float,
                           dz: Array, out: Array) -> bool:
        """Forward differences: out[:, j] = (scale * (f(x; thetas[j]) - f0)).ravel() / dz[j]
        for x (n, 2), thetas (k, 5), f0 (n, 2), out (2 n, k), by one compiled loop
        (:func:`dsreplay.ds._compiled.polishing_differences`: the numbers of the k calls
        and numpy's arithmetic on them); False, nothing written, where it does not run
        (other types or shapes, no compiled loops here): the caller's numpy path."""
        arrays = (x, thetas, f0, dz, out)
        if not (all(isinstance(v, np.ndarray) and v.dtype == np.float64 for v in arrays)
                and x.ndim == 2 and x.shape[1] == 2 and f0.shape == x.shape
                and thetas.ndim == 2 and thetas.shape[1] == 5 and dz.shape == thetas.shape[:1]
                and out.shape == (2 * x.shape[0], thetas.shape[0]) and compiled_ready()):
            return False
        from dsreplay.ds._compiled import polishing_differences

        cx, cy, a, b, phi = (thetas[:, i] for i in range(5))
        rows = np.column_stack((cx, cy, np.cos(phi), np.sin(phi), 1.0 / a, 1.0 / b, a, b))
        consts = np.array([self.omega, self.convergence_rate, self.radius,
                           self.velocity_limit], dtype=np.float64)
        k, n = thetas.shape[0], x.shape[0]
        d = np.empty((2, k, n))
        col = np.ascontiguousarray
        polishing_differences(col(x[:, 0]), col(x[:, 1]), rows, consts, col(f0[:, 0]),
                              col(f0[:, 1]), float(scale), col(dz), d[0], d[1])
        out[0::2] = d[0].T
        out[1::2] = d[1].T
        return True

    def canonical(self, theta: ArrayLike) -> NDArray[np.float64]:
        """Canonical (a >= b, phi in (-pi/2, pi/2]); f is unchanged by the map.

        The field is invariant under (a, b, phi) -> (b, a, phi + pi/2) and phi -> phi + pi.
        """
        th = np.asarray(theta, dtype=np.float64).copy()
        cx, cy, a, b, phi = th[..., 0], th[..., 1], th[..., 2], th[..., 3], th[..., 4]
        swap = b > a
        a2 = np.where(swap, b, a)
        b2 = np.where(swap, a, b)
        phi2 = np.where(swap, phi + np.pi / 2, phi)
        phi2 = np.pi / 2 - np.mod(np.pi / 2 - phi2, np.pi)  # into (-pi/2, pi/2]
        return np.stack((cx, cy, a2, b2, phi2), axis=-1)

    def constants(self) -> dict[str, float]:
        return {"omega": self.omega, "convergence_rate": self.convergence_rate,
                "radius": self.radius, "velocity_limit": self.velocity_limit}

    def limit_cycle(self, theta: ArrayLike, n: int = 200) -> NDArray[np.float64]:
        """(n, 2) points of the limit cycle (the ellipse) for plotting."""
        cx, cy, a, b, phi = np.asarray(theta, dtype=np.float64)[:5]
        s = np.linspace(0.0, 2.0 * np.pi, n)
        u = np.stack((self.radius * a * np.cos(s), self.radius * b * np.sin(s)), axis=-1)
        c, si = np.cos(phi), np.sin(phi)
        rot = np.array([[c, -si], [si, c]])
        return np.asarray(u @ rot.T + np.array([cx, cy]), dtype=np.float64)

    def quadratic_form(self, theta: ArrayLike) -> NDArray[np.float64]:
        """Q with (x - c)^T Q (x - c) = 1 on the limit cycle: R diag(1/(r0 a)^2, 1/(r0 b)^2) R^T."""
        _, _, a, b, phi = np.asarray(theta, dtype=np.float64)[:5]
        c, s = np.cos(phi), np.sin(phi)
        rot = np.array([[c, -s], [s, c]])
        d = np.diag([1.0 / (self.radius * a) ** 2, 1.0 / (self.radius * b) ** 2])
        return np.asarray(rot @ d @ rot.T, dtype=np.float64)


def ellipse_errors(theta: ArrayLike, truth: ArrayLike) -> dict[str, float]:
    """Compare two ellipses by centre and canonical semi-axes/orientation, not raw parameters.

    Returns ``centre`` (distance between centres [m]), ``axes`` (max |a - a*|, |b - b*| after
    canonicalisation [m]) and ``phi`` (orientation difference modulo pi [rad]; meaningless when
    the ellipse is nearly a circle).
    """
    ds = PolishingDS()
    t = ds.canonical(theta)
    s = ds.canonical(truth)
    dphi = float(np.abs(np.angle(np.exp(2j * (t[4] - s[4])))) / 2)
    return {
        "centre": float(np.hypot(t[0] - s[0], t[1] - s[1])),
        "axes": float(max(abs(t[2] - s[2]), abs(t[3] - s[3]))),
        "phi": dphi,
    }
