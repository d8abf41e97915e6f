"""The tf tree's compiled kernels over samples (numba, or compiled ahead of time:
:mod:`dsreplay.aot`): interpolation along an edge (lerp, shortest-arc slerp), composition
along a chain and the relative transform of two chains (:mod:`dsreplay.streams.tf` uses them;
scipy's ``Rotation`` and ``Slerp`` are their reference in tests/test_tf.py)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dsreplay.aot import Kernels

KERNELS = Kernels(__name__)
njit = KERNELS.jit  # numba.njit, or the kernels compiled ahead of time (dsreplay.aot)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@njit(cache=True, error_model="numpy")
def _interp(te: IntArray, trans: FloatArray, quat: FloatArray, t: IntArray,
            p: FloatArray, q: FloatArray) -> None:  # pragma: no cover - compiled
    """At sorted times t: p = lerp, q = slerp (shortest arc) between the edge's samples
    around each time, clamped to the edge's span (one forward walk over both clocks)."""
    n = te.shape[0]
    a = 0
    for k in range(t.shape[0]):
        tk = t[k]
        while a < n - 2 and te[a + 1] <= tk:
            a += 1
        b = a + 1
        if tk <= te[a]:
            f = 0.0
        elif tk >= te[b]:
            f = 1.0
        else:
            f = (tk - te[a]) / (te[b] - te[a])
        for j in range(3):
            p[k, j] = trans[a, j] + f * (trans[b, j] - trans[a, j])
        d = 0.0
        for j in range(4):
            d += quat[a, j] * quat[b, j]
        sign = 1.0
        if d < 0.0:
            sign, d = -1.0, -d
        if d > 0.9999995:
            w0, w1 = 1.0 - f, f * sign
        else:
            om = np.arccos(min(d, 1.0))
            so = np.sin(om)
            w0, w1 = np.sin((1.0 - f) * om) / so, sign * np.sin(f * om) / so
        nn = 0.0
        for j in range(4):
            q[k, j] = w0 * quat[a, j] + w1 * quat[b, j]
            nn += q[k, j] * q[k, j]
        nn = np.sqrt(nn)
        for j in range(4):
            q[k, j] /= nn


@njit(cache=True, error_model="numpy")
def _compose(p: FloatArray, q: FloatArray, pe: FloatArray, qe: FloatArray
             ) -> None:  # pragma: no cover - compiled
    """In place, per sample: p += R(q) pe (p_ac = p_ab + R_ab p_bc), q = q * qe; a single
    row of pe/qe (a static edge) applies to every sample."""
    one = pe.shape[0] == 1
    for k in range(p.shape[0]):
        e = 0 if one else k
        x, y, z, w = q[k, 0], q[k, 1], q[k, 2], q[k, 3]
        vx, vy, vz = pe[e, 0], pe[e, 1], pe[e, 2]
        # v' = v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
        cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
        p[k, 0] += vx + 2.0 * (w * cx + y * cz - z * cy)
        p[k, 1] += vy + 2.0 * (w * cy + z * cx - x * cz)
        p[k, 2] += vz + 2.0 * (w * cz + x * cy - y * cx)
        x2, y2, z2, w2 = qe[e, 0], qe[e, 1], qe[e, 2], qe[e, 3]
        q[k, 0] = w * x2 + x * w2 + y * z2 - z * y2
        q[k, 1] = w * y2 - x * z2 + y * w2 + z * x2
        q[k, 2] = w * z2 + x * y2 - y * x2 + z * w2
        q[k, 3] = w * w2 - x * x2 - y * y2 - z * z2


@njit(cache=True, error_model="numpy")
def _relative(pb: FloatArray, qb: FloatArray, pc: FloatArray, qc: FloatArray,
              p: FloatArray, q: FloatArray) -> None:  # pragma: no cover - compiled
    """T_base_child = T_common_base^-1 T_common_child: p = R_b^T (p_c - p_b), q = q_b* q_c."""
    for k in range(p.shape[0]):
        x, y, z, w = -qb[k, 0], -qb[k, 1], -qb[k, 2], qb[k, 3]  # conjugate
        vx, vy, vz = pc[k, 0] - pb[k, 0], pc[k, 1] - pb[k, 1], pc[k, 2] - pb[k, 2]
        cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
        p[k, 0] = vx + 2.0 * (w * cx + y * cz - z * cy)
        p[k, 1] = vy + 2.0 * (w * cy + z * cx - x * cz)
        p[k, 2] = vz + 2.0 * (w * cz + x * cy - y * cx)
        x2, y2, z2, w2 = qc[k, 0], qc[k, 1], qc[k, 2], qc[k, 3]
        q[k, 0] = w * x2 + x * w2 + y * z2 - z * y2
        q[k, 1] = w * y2 - x * z2 + y * w2 + z * x2
        q[k, 2] = w * z2 + x * y2 - y * x2 + z * w2
        q[k, 3] = w * w2 - x * x2 - y * y2 - z * z2
