"""The built-in DS formulas of :mod:`dsreplay.ds._kernels` as compiled numpy ufuncs.

``polishing_field`` is Eq. 3 with its norm clip (``_kernels.eq3`` and ``_kernels.speed_scale``,
the same source, compiled without fast-math) as a generalised ufunc over scalars: numpy
broadcasts its arguments and calls one compiled loop, instead of the twenty-odd array passes
(and their temporaries) of the vectorised formula. cos/sin of phi and the inverse semi-axes
come in precomputed by numpy, as the vectorised formula computes them, so the two agree to
the bit (tests/test_ds_kernels.py). With the kernels compiled ahead of time
(:mod:`dsreplay.aot`; a generalised ufunc cannot be exported) it is the same formula as a loop
over the broadcast inputs (:func:`_polishing_loop`), bit-equal (tests/test_aot.py).

Imported only by :meth:`~dsreplay.ds.polishing.PolishingDS.__call__` once numba is in the
process anyway (the fit's stages load it): this module's import loads its loop from numba's
on-disk cache (a few ms then).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dsreplay.aot import Kernels, symbol
from dsreplay.ds._kernels import eq3, register_jitables, speed_scale

__all__ = ["polishing_field"]

#: The formulas registered with numba first, or the loop compiled ahead of time (dsreplay.aot).
KERNELS = Kernels(__name__, before=register_jitables)


@KERNELS.jit(cache=True, error_model="numpy", nogil=True)
def _polishing_loop(x0: Any, x1: Any, cx: Any, cy: Any, co: Any, si: Any, ia: Any, ib: Any,
                    a: Any, b: Any, omega: float, rate: float, radius: float, limit: float,
                    v0: Any, v1: Any) -> None:  # pragma: no cover (compiled)
    """:func:`polishing_field`'s loop over (n,) inputs (broadcast by the caller), for the
    extension compiled ahead of time."""
    for i in range(x0.shape[0]):
        o0, o1 = eq3(x0[i] - cx[i], x1[i] - cy[i], co[i], si[i], ia[i], ib[i], a[i], b[i],
                     omega, rate, radius)
        sc = speed_scale(o0 * o0 + o1 * o1, limit)
        v0[i] = o0 * sc
        v1[i] = o1 * sc


def _aot_field(x0: Any, x1: Any, cx: Any, cy: Any, co: Any, si: Any, ia: Any, ib: Any,
               a: Any, b: Any, omega: Any, rate: Any, radius: Any, limit: Any,
               v0: Any, v1: Any) -> None:
    """:func:`polishing_field` by :func:`_polishing_loop` compiled ahead of time: the ten
    point-wise inputs broadcast (numpy's rules, as the ufunc's) and flattened, the two outputs
    written back."""
    arrays = [np.asarray(v, dtype=np.float64) for v in (x0, x1, cx, cy, co, si, ia, ib, a, b)]
    shape = np.broadcast_shapes(*(v.shape for v in arrays), np.shape(v0), np.shape(v1))
    n = 1
    for d in shape:
        n *= d
    flat = [np.broadcast_to(v, shape).reshape(n) for v in arrays]
    out0, out1 = np.empty(n), np.empty(n)
    loop = getattr(KERNELS.aot, symbol(__name__, "_polishing_loop", 0))  # (n,) float64 each
    loop(*flat, float(omega), float(rate), float(radius), float(limit), out0, out1)
    v0[...] = out0.reshape(shape)
    v1[...] = out1.reshape(shape)


if KERNELS.aot is None:
    from numba import guvectorize

    @guvectorize(["void(f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8[:], f8[:])"],
                 "(),(),(),(),(),(),(),(),(),(),(),(),(),()->(),()", cache=True)  # type: ignore[untyped-decorator,no-untyped-call]
    def polishing_field(x0: Any, x1: Any, cx: Any, cy: Any, co: Any, si: Any, ia: Any,
                        ib: Any, a: Any, b: Any, omega: Any, rate: Any, radius: Any,
                        limit: Any, v0: Any, v1: Any) -> None:  # pragma: no cover (compiled)
        """``_kernels.polishing`` with ``co, si, ia, ib`` = cos phi, sin phi, 1/a, 1/b given:
        Eq. 3, then the norm clip; ``v0``, ``v1`` the two velocity components."""
        o0, o1 = eq3(x0 - cx, x1 - cy, co, si, ia, ib, a, b, omega, rate, radius)
        sc = speed_scale(o0 * o0 + o1 * o1, limit)
        v0[0] = o0 * sc
        v1[0] = o1 * sc
else:
    polishing_field = _aot_field
