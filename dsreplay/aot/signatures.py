"""The signatures each kernel is compiled for ahead of time (:mod:`dsreplay.aot`).

Harvested from the JIT dispatchers' ``overloads`` after fits of datasets/*.mcap, the 1 h
500 Hz MCAP log, the 60 s logs in all four formats, logs as ``dsreplay simulate`` writes them
(polishing, pick-and-place) and the tf logs of datasets/tf (``--pose-frame tool0``); the
outputs' ``warm()`` adds the read-only and strided variants. A call with other types takes
numba's JIT path (same results). Notation, per argument: ``f8``, ``i8``, ``b1`` (float64,
int64, bool scalars); arrays ``code:ndim`` + layout (``C``, ``F``, ``A``) + ``r`` when
read-only; the return type after the arguments (``none``, a type, or a tuple ``(t1,t2)``).
"""

from __future__ import annotations

#: kernel (module.function) -> [(argument types, space-separated; return type)]
SIGNATURES: dict[str, list[tuple[str, str]]] = {
    'dsreplay.adaptation._fast.replay_kernel': [
        ('i8 f8:1C f8:3C f8:3C b1:1C f8:1C f8:1C f8:1C f8:1C f8:1C b1:1C i8:2C i8:1C i8 f8 '
         'f8 f8 f8 f8 b1 i8 i8:1C b1 f8:2C f8:2C f8:1C i8:1C f8:2C f8:3C f8:3C',
         'none'),
    ],
    'dsreplay.adaptation._fast.windows_kernel': [
        ('f8:1A f8:2A f8:2A f8:2A i8:1A f8:1A f8:1A f8:3A f8:3A f8:1A', 'none'),
        ('f8:1C f8:2C f8:2C f8:2C i8:1C f8:1C f8:1C f8:3C f8:3C f8:1C', 'none'),
    ],
    'dsreplay.ds._compiled._polishing_loop': [
        ('f8:1A f8:1A f8:1A f8:1A f8:1A f8:1A f8:1A f8:1A f8:1A f8:1A f8 f8 f8 f8 f8:1A '
         'f8:1A',
         'none'),
        ('f8:1Ar f8:1Ar f8:1Ar f8:1Ar f8:1Ar f8:1Ar f8:1Ar f8:1Ar f8:1Ar f8:1Ar f8 f8 f8 '
         'f8 f8:1A f8:1A',
         'none'),
    ],
    'dsreplay.ds._compiled.gram_eigvalsh': [
        ('f8:3A i8:1A i8:1A f8:1A f8:2A', 'none'),
        ('f8:3C i8:1C i8:1C f8:1C f8:2C', 'none'),
    ],
    'dsreplay.ds._compiled.ljung_box_sum': [
        ('f8:2A f8:1A i8', 'f8'),
    ],
    'dsreplay.ds._compiled.polishing_differences': [
        ('f8:1A f8:1A f8:2A f8:1A f8:1A f8:1A f8 f8:1A f8:2A f8:2A', 'none'),
        ('f8:1C f8:1C f8:2C f8:1C f8:1C f8:1C f8 f8:1C f8:2C f8:2C', 'none'),
    ],
    'dsreplay.ds._compiled.polishing_points': [
        ('f8:1A f8:1A f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8:1A f8:1A', 'none'),
        ('f8:1C f8:1C f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8 f8:1C f8:1C', 'none'),
    ],
    'dsreplay.outputs._kernels.edge_bucket_envelope': [
        ('f8:1A i8:1A', 'i8:1C'),
        ('f8:1A i8:1C', 'i8:1C'),
        ('f8:1Ar i8:1C', 'i8:1C'),
        ('f8:1C i8:1C', 'i8:1C'),
        ('f8:1Cr i8:1C', 'i8:1C'),
    ],
    'dsreplay.outputs._kernels.edge_bucket_envelope_block': [
        ('f4:2A i8:1A', 'i8:2C'),
        ('f4:2Ar i8:1C', 'i8:2C'),
        ('f8:2A i8:1A', 'i8:2C'),
        ('f8:2A i8:1C', 'i8:2C'),
        ('f8:2Ar i8:1C', 'i8:2C'),
        ('f8:2C i8:1C', 'i8:2C'),
        ('f8:2Cr i8:1C', 'i8:2C'),
    ],
    'dsreplay.outputs._kernels.fixed_bucket_envelope': [
        ('f4:2A i8', '(f8:2C,b1)'),
        ('f4:2Ar i8', '(f8:2C,b1)'),
        ('f8:2A i8', '(f8:2C,b1)'),
        ('f8:2Ar i8', '(f8:2C,b1)'),
        ('f8:2C i8', '(f8:2C,b1)'),
        ('f8:2Cr i8', '(f8:2C,b1)'),
    ],
    'dsreplay.outputs._kernels.float32_scan': [
        ('f8:2A i8', '(f4:2C,f8:1C,f8:1C,b1:1C,f8:2C)'),
        ('f8:2Ar i8', '(f4:2C,f8:1C,f8:1C,b1:1C,f8:2C)'),
        ('f8:2C i8', '(f4:2C,f8:1C,f8:1C,b1:1C,f8:2C)'),
        ('f8:2Cr i8', '(f4:2C,f8:1C,f8:1C,b1:1C,f8:2C)'),
    ],
    'dsreplay.outputs._kernels.format_g': [
        ('f8:1A i8', '(u1:1C,b1)'),
        ('f8:1Cr i8', '(u1:1C,b1)'),
    ],
    'dsreplay.outputs._kernels.held_velocity': [
        ('i8 f8:1A f4:2A f8:2A f8:1A f8:1A i8:1A i8:2A i8 i8 f8:2A', 'none'),
        ('i8 f8:1A f8:2A f8:2A f8:1A f8:1A i8:1A i8:2A i8 i8 f8:2A', 'none'),
        ('i8 f8:1C f4:2Ar f8:2C f8:1Cr f8:1C i8:1C i8:2C i8 i8 f8:2C', 'none'),
        ('i8 f8:1C f8:2C f8:2C f8:1Cr f8:1C i8:1C i8:2C i8 i8 f8:2C', 'none'),
        ('i8 f8:1C f8:2Cr f8:2C f8:1Cr f8:1C i8:1C i8:2C i8 i8 f8:2C', 'none'),
    ],
    'dsreplay.outputs._kernels.nan_extremes': [
        ('f4:2A', '(f8:1C,f8:1C)'),
        ('f4:2Ar', '(f8:1C,f8:1C)'),
        ('f8:2A', '(f8:1C,f8:1C)'),
        ('f8:2Ar', '(f8:1C,f8:1C)'),
        ('f8:2C', '(f8:1C,f8:1C)'),
        ('f8:2Cr', '(f8:1C,f8:1C)'),
    ],
    'dsreplay.streams._kernels._gather': [
        ('f8:2A b1:1A i8 i8', '(f8:2C,b1:1C,b1)'),
        ('f8:2C b1:1C i8 i8', '(f8:2C,b1:1C,b1)'),
    ],
    'dsreplay.streams._kernels.block_spread': [
        ('f8:2A i8 i8', '(f8:1C,b1)'),
    ],
    'dsreplay.streams._kernels.fixed_records': [
        ('u1:1A i8:1A i8:1A i8 i8 i8 b1 b1 i8 u1:2A i8:1A', 'i8'),
        ('u1:1Cr i8:1A i8:1A i8 i8 i8 b1 b1 i8 u1:2C i8:1C', 'i8'),
    ],
    'dsreplay.streams._kernels.interp_rows': [
        ('i8:1A f8:2A i8:1A i8', 'f8:2C'),
        ('i8:1C f8:2C i8:1C i8', 'f8:2C'),
    ],
    'dsreplay.streams._kernels.leaf_cells': [
        ('u1:1A i8:1A i8:1A i8 i8:1A i8:1A i8:1A i8:1A i8:1A b1:1A i8:1A i8:1A', 'i8'),
        ('u1:1C i8:1C i8:1C i8 i8:1C i8:1C i8:1C i8:1C i8:1C b1:1C i8:1C i8:1C', 'i8'),
    ],
    'dsreplay.streams._kernels.magnitude_flags': [
        ('f8:2A i8:1A f8 i8:1A f8', '(b1:1C,b1:1C,b1:1C)'),
        ('f8:2C i8:1C f8 i8:1C f8', '(b1:1C,b1:1C,b1:1C)'),
    ],
    'dsreplay.streams._kernels.near_rows': [
        ('f8:2A f8:1A f8 f8:2A', '(b1:1C,i8)'),
        ('f8:2A f8:1C f8 f8:2C', '(b1:1C,i8)'),
    ],
    'dsreplay.streams._kernels.out_of_range_rows': [
        ('f8:2A f8', 'b1:1C'),
        ('f8:2C f8', 'b1:1C'),
    ],
    'dsreplay.streams._kernels.pose_flags': [
        ('f8:2A f8', '(b1:1C,b1:1C)'),
        ('f8:2C f8', '(b1:1C,b1:1C)'),
    ],
    'dsreplay.streams._kernels.same_near_rows': [
        ('f8:2A f8:1A f8 b1:1A', 'b1'),
        ('f8:2A f8:1C f8 b1:1C', 'b1'),
    ],
    'dsreplay.streams._kernels.spikes': [
        ('f8:1A f8:2A f8 f8', 'b1:1C'),
        ('f8:1C f8:2C f8 f8', 'b1:1C'),
    ],
    'dsreplay.streams._kernels.split_pose': [
        ('f8:2A i8:1A i8', '(f8:2C,f8:2C)'),
        ('f8:2C i8:1C i8', '(f8:2C,f8:2C)'),
    ],
    'dsreplay.streams._kernels.wrench_flags': [
        ('f8:2A f8 f8', '(b1:1C,b1:1C,b1:1C)'),
        ('f8:2C f8 f8', '(b1:1C,b1:1C,b1:1C)'),
    ],
    'dsreplay.streams._tfkernels._compose': [
        ('f8:2A f8:2A f8:2A f8:2A', 'none'),
        ('f8:2C f8:2C f8:2C f8:2C', 'none'),
    ],
    'dsreplay.streams._tfkernels._interp': [
        ('i8:1A f8:2A f8:2A i8:1A f8:2A f8:2A', 'none'),
        ('i8:1C f8:2C f8:2C i8:1C f8:2C f8:2C', 'none'),
    ],
    'dsreplay.streams._tfkernels._relative': [
        ('f8:2A f8:2A f8:2A f8:2A f8:2A f8:2A', 'none'),
        ('f8:2C f8:2C f8:2C f8:2C f8:2C f8:2C', 'none'),
    ],
    'dsreplay.velocity._loops.kf_forward': [
        ('f8:1A f8:1A i8 f8 f8 f8:1A f8:2A b1', '(f8:2C,f8:3C,f8,f8:2C)'),
        ('f8:1C f8:1C i8 f8 f8 f8:1C f8:2C b1', '(f8:2C,f8:3C,f8,f8:2C)'),
    ],
    'dsreplay.velocity._loops.riccati_settle': [
        ('f8 i8 f8 f8 f8:2A f8:2A f8 i8', 'i8'),
        ('f8 i8 f8 f8 f8:2C f8:2C f8 i8', 'i8'),
    ],
    'dsreplay.velocity._loops.rts_backward': [
        ('f8:1A f8:2A f8:3A i8 f8:1A i8', 'f8:2C'),
        ('f8:1C f8:2C f8:3C i8 f8:1C i8', 'f8:2C'),
    ],
    'dsreplay.velocity._loops.steady_velocity': [
        ('f8:1A i8 f8 f8:1A f8:1A f8:1A f8 f8:1A f8:2A f8:1A i8 f8:2A i8', 'none'),
        ('f8:1A i8 f8 f8:1C f8:1C f8:1C f8 f8:1C f8:2C f8:1A i8 f8:2C i8', 'none'),
    ],
    'dsreplay.velocity._loops.steady_velocity_back': [
        ('f8:1A f8:2A f8:1A f8:1A f8:1A f8:1A f8 i8 f8', 'none'),
        ('f8:1C f8:2C f8:1C f8:1A f8:1C f8:1C f8 i8 f8', 'none'),
    ],
}
