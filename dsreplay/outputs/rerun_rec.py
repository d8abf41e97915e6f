"""The rerun recording of one fit (``DIR/recording.rrd``): open it with ``rerun DIR/recording.rrd``.

Everything sits on one duration timeline, ``time``: seconds from the log's first sample.
Time series go through ``send_columns`` (from columns, in one pass). The per-update series
are at full rate; the per-sample ones (``signals/...``) too up to 100 Hz, and above as a
min/max envelope (:func:`envelope`: per 20 ms, two rows holding each scalar's extremes in
their order), which keeps every peak a plot shows at 1/5 of the size at 500 Hz; the log-rate
samples themselves are in ``streams.parquet``.

==================================  ==========  =============================================
entity                              rate        scalars per row
==================================  ==========  =============================================
``signals/position``                samples     x_r on the DS axes
``signals/velocity/<axis>``         samples     xdot_r (filtered), xdot_d = f(x_r; Theta(t)),
                                                [xdot_r raw], [xdot_d logged]
``signals/force``                   samples     ||F_ext||, F_x, F_y, F_z
``adaptation/gate``                 updates     1 while ||F_ext|| > threshold (law adapting)
``adaptation/error``                updates     e(t) per axis (Eq. 4)
``adaptation/cost``                 updates     J(t)
``adaptation/theta/<name>``         updates     Theta(t), raw units
``adaptation/theta_normalized``     updates     Theta(t) in [0, 1] (all parameters)
``adaptation/mode``                 updates     index of the active DS
``pe/eigenvalues``                  updates     sliding-window lambda_min, lambda_max (Eq. 13)
``pe/log10_eigenvalues``            updates     their log10 (NaN where not positive)
``pe/rank``                         updates     rank of the sliding Gram
==================================  ==========  =============================================

Several scalars per row keep the number of rows (what the encoder pays for) low. The 2-D view
``plane`` holds the robot's position (``plane/robot``, decimated to at most 25 Hz), the whole
trajectory as a static line (at most 20 000 points), and at the start and at each segment's end
(``plane/ds/...``, logged at that time) the DS vector field (``Arrows2D`` on a grid), its limit
cycle (polishing) or targets (pick-and-place), the batch Theta* and ground truth when known and
the real trajectory of that interaction (Fig. 4/5 d-f). Tasks on 3 axes also get the 3-D view
``space``. ``summary`` is a markdown digest; ``events`` marks the interactions. The gate, the
error, the cost, the PE rank and log10 lambda each get their own panel (a 0/1 gate or a 0-5
rank sharing an axis with other series hides them); the recording's start time is the log's
own (``Streams.t0``), not the time of the fit.
"""

from __future__ import annotations

import contextlib
import errno
import os
import threading
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.adaptation.replay import ReplayResult
from dsreplay.analysis.analyze import Analysis
from dsreplay.ds.base import Task
from dsreplay.outputs._threads import submit_threads
from dsreplay.outputs.atomic import write_atomic
from dsreplay.outputs.html_report import (
    DSSnapshot,
    axes_of,
    desired_velocity,
    ds_snapshots,
    sample_times,
    stride,
)
from dsreplay.streams.series import Streams

FloatArray = NDArray[np.float64]

TIMELINE = "time"
#: Rate of the moving robot point in the 2-D view [Hz]; the time series stay at full rate.
ROBOT_POINT_RATE = 25.0
#: Points of the static whole-trajectory line.
TRAJECTORY_POINTS = 20000
#: Rows per chunk sent: smaller chunks let the file sink encode while we send (1 h at 500 Hz:
#: 25 000 leaves 0.09 s of encoding after the last row, 100 000 0.12-0.15 s; the file 0.1 %
#: larger).
CHUNK_ROWS = 25_000
#: How the encoded recording reaches its file: ``"pipe"``, rerun's file sink writing into a
#: pipe that a Python thread copies to the file (rerun encodes as the rows arrive, and a full
#: disk is a Python OSError; Linux, where ``/proc/self/fd`` reopens the pipe); ``"stream"``,
#: rerun's in-memory binary stream, read whole once every row is sent (the reference, and
#: where there is no ``/proc``). Both give the same recording (tests/test_rerun.py).
SINK = "pipe"
#: Pipe buffer asked for (Linux caps it at /proc/sys/fs/pipe-max-size, 1 MiB by default):
#: fewer wake-ups of the copying thread.
PIPE_BYTES = 1 << 20
#: The pipe's bytes go to the file by ``os.splice`` (Linux: the kernel moves the pipe's pages
#: into the file's, no copy through Python; 1 h: 0.12-0.15 s of system time less than
#: ``os.read`` + ``write``); False, or where the file refuses it (EINVAL), read and written.
SPLICE = True

COLORS = {
    "real": (31, 119, 180), "desired": (255, 127, 14), "raw": (160, 160, 160),
    "logged": (44, 160, 44), "force": (214, 39, 40), "gate": (148, 103, 189),
    "cycle": (255, 127, 14), "star": (44, 160, 44), "truth": (0, 0, 0),
    "trajectory": (31, 119, 180), "after": (120, 170, 220), "field": (150, 150, 150),
}
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


#: Bucket of the per-sample envelope [s]; series at most 2 / ENVELOPE_S Hz stay as they are.
ENVELOPE_S = 0.02


def bucket_size(ts: FloatArray) -> int:
    """Samples per :data:`ENVELOPE_S` bucket: ``round(ENVELOPE_S / median(diff(ts)))``.

    The median matters only through that rounding, so it is bracketed by counting (a regular
    subsample's median gives the candidate, two comparisons over all intervals confirm it)
    and computed in full only when that does not settle it."""
    if ts.size <= 1:
        return 0
    d = np.diff(ts)
    s = d.size
    k = round(ENVELOPE_S / float(np.median(d[:: max(1, s // 10_000)])))
    if k >= 1:
        lo = ENVELOPE_S / (k + 0.5) * (1 + 1e-9)  # median in (lo, hi): rounds to k
        hi = ENVELOPE_S / (k - 0.5) * (1 - 1e-9)
        if (int(np.count_nonzero(d <= lo)) <= (s - 1) // 2
                and int(np.count_nonzero(d >= hi)) <= s - 1 - s // 2):
            return k
    dt = float(np.median(d))
    return round(ENVELOPE_S / dt) if dt > 0 else 0


def envelope(t: FloatArray, values: FloatArray, k: int) -> tuple[FloatArray, FloatArray]:
    """Min/max envelope of ``values`` (N, c) over buckets of ``k`` samples: per bucket two
    rows, at its first and last sample time, holding per column the bucket's extreme that
    comes first and the one that comes last (so every min and max survives, in order). The
    last, partial bucket is kept as it is."""
    v = np.asarray(values, dtype=np.float64)
    v2 = v.reshape(v.shape[0], -1)
    if (v2.shape[0] // k if k >= 3 else 0) == 0:
        return t, v
    out, _ = envelope_block(v2, k)
    return envelope_times(t, k), (out if v.ndim == 2 else out[:, 0])


def envelope_block(v: FloatArray, k: int) -> tuple[FloatArray, bool]:
    """:func:`envelope`'s values of the (N, c) ``v`` (its columns in one pass over it: a
    strided column alone reads the whole array), float64, and whether every value of ``v``
    is finite; ``k`` < 3 or fewer than ``k`` rows: ``v`` itself. ``v`` float32 (a lean
    view's, as stored) gives the values its widened float64 gives: the extremes are
    widened, exactly, as they are kept."""
    from dsreplay.outputs._kernels import fixed_bucket_envelope

    n = v.shape[0]
    nb = n // k if k >= 3 else 0
    if nb == 0:
        w = np.asarray(v, dtype=np.float64)
        return w, bool(np.isfinite(w).all())
    head, finite = fixed_bucket_envelope(v, k)  # float64 (float32 values widened exactly)
    tail = np.asarray(v[nb * k:], dtype=np.float64)
    if not tail.shape[0]:  # whole buckets (1 h at 500 Hz): the kernel's array as it is
        return head, bool(finite)
    return np.concatenate([head, tail]), bool(finite and np.isfinite(tail).all())


def envelope_times(t: FloatArray, k: int) -> FloatArray:
    """The times of :func:`envelope`'s rows: each bucket's first and last, then the rest."""
    nb = t.shape[0] // k if k >= 3 else 0
    if nb == 0:
        return t
    tb = t[: nb * k].reshape(nb, k)
    tt = np.empty(2 * nb + t.shape[0] - nb * k)
    tt[0: 2 * nb: 2], tt[1: 2 * nb: 2] = tb[:, 0], tb[:, -1]
    tt[2 * nb:] = t[nb * k:]
    return tt


#: How :func:`_send` builds its columns: ``"arrow"``, the Arrow arrays rerun's
#: ``TimeColumn`` and ``Scalars.columns`` make, built here once per time array and per chunk
#: length (the entities sharing a clock share its time column: no per-call conversion in
#: rerun's Python layer); ``"rerun"``, rerun's own constructors at every call (the
#: reference). Both give the same recording (tests/test_rerun.py).
COLUMNS = "arrow"


class _TimeColumn:
    """A duration column of the :data:`TIMELINE` (rerun's ``TimeColumnLike``): the Arrow
    array ``rr.TimeColumn(TIMELINE, duration=t)`` holds, from nanoseconds computed as it
    does (``(t * 1e9).astype("timedelta64[ns]")``) once for the whole array."""

    def __init__(self, ns: np.ndarray) -> None:
        import pyarrow as pa

        self._array = pa.array(ns, pa.duration("ns"))

    def timeline_name(self) -> str:
        return TIMELINE

    def as_arrow_array(self) -> Any:
        return self._array


class _ScalarsColumn:
    """``rr.Scalars.columns(scalars=v)`` of a (rows, k) float64 block (rerun's
    ``ComponentColumn`` interface): a list array of k scalars per row, its offsets shared by
    every block of the same shape."""

    def __init__(self, descriptor: Any, offsets: Any, v: np.ndarray) -> None:
        import pyarrow as pa

        self._descriptor = descriptor
        self._array = pa.ListArray.from_arrays(offsets, pa.array(v.reshape(-1)))

    def component_descriptor(self) -> Any:
        return self._descriptor

    def as_arrow_array(self) -> Any:
        return self._array


class _Columns:
    """The columns of one recording's :func:`_send` calls: the time column of each time
    array and chunk (by the array's identity: the per-sample entities share one, the
    per-update ones another), the scalars' offsets by (rows, k)."""

    def __init__(self) -> None:
        self._times: dict[tuple[int, int, int], tuple[Any, _TimeColumn]] = {}
        self._offsets: dict[tuple[int, int], Any] = {}
        self._descriptor: Any = None

    def time(self, t: FloatArray, a: int, b: int) -> _TimeColumn:
        key = (id(t), a, b)
        hit = self._times.get(key)
        if hit is None or hit[0] is not t:
            ns = (t[a:b] * 1e9).astype("timedelta64[ns]")  # as rerun's TimeColumn
            hit = (t, _TimeColumn(ns))
            self._times[key] = hit  # t held: its id stays its own
        return hit[1]

    def scalars(self, v: np.ndarray) -> _ScalarsColumn:
        import pyarrow as pa
        import rerun as rr

        if self._descriptor is None:  # rerun's own descriptor of Scalars:scalars
            self._descriptor = next(iter(rr.Scalars.columns(
                scalars=np.zeros((1, 1))))).component_descriptor()
        rows, k = v.shape
        offsets = self._offsets.get((rows, k))
        if offsets is None:
            offsets = pa.array(np.arange(0, rows * k + 1, k, dtype=np.int32))
            self._offsets[(rows, k)] = offsets
        return _ScalarsColumn(self._descriptor, offsets, v)


def _send(rec: Any, entity: str, t: FloatArray, values: FloatArray, *,
          bucket: int = 0, columns: _Columns | None = None) -> None:
    """Scalars (N,) or (N, k) on the duration timeline, in chunks of :data:`CHUNK_ROWS`;
    ``bucket`` >= 3: as their :func:`envelope` over that many samples. ``columns``: the
    recording's column cache (:data:`COLUMNS` ``"arrow"``; None: rerun's constructors)."""
    import rerun as rr

    if bucket >= 3:
        t, values = envelope(np.asarray(t, dtype=np.float64), values, bucket)
    v = np.ascontiguousarray(values, dtype=np.float64)
    n = int(t.shape[0])
    if columns is not None and v.shape[0] == n:
        v2 = v.reshape(n, -1)
        for a in range(0, n, CHUNK_ROWS):
            b = min(n, a + CHUNK_ROWS)
            rec.send_columns(entity, indexes=[columns.time(t, a, b)],
                             columns=[columns.scalars(v2[a:b])])
        return
    for a in range(0, n, CHUNK_ROWS):
        b = min(n, a + CHUNK_ROWS)
        rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t[a:b])],
                         columns=rr.Scalars.columns(scalars=v[a:b]))


def _series_style(rec: Any, entity: str, names: Sequence[str],
                  colors: Sequence[tuple[int, int, int]] | None = None) -> None:
    import rerun as rr

    cols = list(colors) if colors is not None else [PALETTE[i % len(PALETTE)]
                                                    for i in range(len(names))]
    rec.log(entity, rr.SeriesLines(names=list(names), colors=cols), static=True)


def _summary_markdown(task: Task, result: ReplayResult, analysis: Analysis,
                      results: dict[str, Any]) -> str:
    inp = results.get("input", {}) or {}
    lines = [f"# dsreplay {results.get('dsreplay_version', '')}", "",
             f"* input: `{inp.get('path', '?')}` ({inp.get('format', '?')})",
             f"* sha256: `{inp.get('sha256', '?')}`",
             f"* task: **{task.kind}** on axes {', '.join(task.axes)}; parameters "
             f"{', '.join(task.param_names)}",
             "* hyper-parameters: " + ", ".join(f"{k} = {v}" for k, v in
                                                 result.hyper.as_dict().items()), "",
             "| segment | start [s] | end [s] | converged | t_conv [s] | PE rank | "
             "lambda_min |", "|---|---|---|---|---|---|---|"]
    for k, s in enumerate(analysis.segments):
        c = s.convergence
        ct = f"{c.convergence_time:.2f}" if c.convergence_time is not None else "-"
        lines.append(f"| {k + 1} | {s.segment.t_start:.2f} | {s.segment.t_end:.2f} | "
                     f"{c.converged} | {ct} | {s.pe.rank}/{s.pe.size} | "
                     f"{s.pe.min_eigenvalue:.3g} |")
    cmd = (results.get("provenance", {}) or {}).get("command") or []
    if cmd:
        lines += ["", "command: `" + " ".join(str(c) for c in cmd) + "`"]
    return "\n".join(lines) + "\n"


def _blueprint(task: Task, has_pe: bool) -> Any:
    import rerun.blueprint as rrb

    series = [
        rrb.TimeSeriesView(origin="signals/force", name="F_ext [N]"),
        rrb.TimeSeriesView(origin="adaptation/gate", name="gate (1: adapting)",
                           axis_y=rrb.ScalarAxis(range=(-0.1, 1.1), zoom_lock=True)),
        rrb.TimeSeriesView(origin="adaptation/error", name="tracking error e(t) [m/s]"),
        rrb.TimeSeriesView(origin="adaptation/cost", name="cost J(t) [m²/s²]"),
        rrb.TimeSeriesView(origin="signals/velocity", name="velocity: real vs desired [m/s]"),
        rrb.TimeSeriesView(origin="adaptation/theta_normalized", name="Theta (normalised)"),
    ]
    tabs: list[Any] = [rrb.TimeSeriesView(origin="adaptation/theta", name="Theta (raw)"),
                       rrb.TimeSeriesView(origin="signals/position", name="position x_r [m]")]
    if has_pe:
        tabs.insert(0, rrb.Vertical(
            rrb.TimeSeriesView(origin="pe/log10_eigenvalues",
                               name="PE: log10 lambda of the sliding Gram (Eq. 13)"),
            rrb.TimeSeriesView(origin="pe/rank", name="PE: rank of the sliding Gram"),
            name="PE"))
    spatial: list[Any] = [rrb.Spatial2DView(origin="plane", name="DS and trajectory "
                                            f"({task.axes[0]}, {task.axes[1]})")]
    if task.dim == 3:
        spatial.append(rrb.Spatial3DView(origin="space", name="3-D"))
    side = rrb.Vertical(*spatial, rrb.Tabs(*tabs), rrb.TextDocumentView(origin="summary",
                        name="summary"), row_shares=[3] * len(spatial) + [2, 1])
    return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(*series), side, column_shares=[3, 2]),
                         rrb.TimePanel(timeline=TIMELINE), collapse_panels=False)


def _send_snapshots(rec: Any, task: Task, snaps: list[DSSnapshot], bounds: FloatArray) -> None:
    """The DS at each snapshot time: one ``send_columns`` per entity (one row per snapshot)."""
    import rerun as rr

    if not snaps:
        return
    times = rr.TimeColumn(TIMELINE, duration=np.array([s.t for s in snaps]))
    span = float(bounds[0, 1] - bounds[0, 0])
    n_side = max(2, round(float(np.sqrt(snaps[0].grid.shape[0]))))
    spacing = span / (n_side - 1)
    vmax = max(float(np.max(np.linalg.norm(s.vectors[:, :2], axis=1), initial=0.0))
               for s in snaps)
    scale = 0.9 * spacing / vmax if vmax > 0 else 1.0
    radius = spacing * 0.04
    w = spacing * 0.06
    origins = np.stack([s.grid for s in snaps])
    vectors = np.stack([s.vectors for s in snaps]) * scale
    rec.log("plane/ds/field", rr.Arrows2D.from_fields(radii=radius, colors=COLORS["field"]),
            static=True)
    rec.send_columns("plane/ds/field", indexes=[times], columns=rr.Arrows2D.columns(
        origins=origins[:, :, :2], vectors=vectors[:, :, :2]))

    def strips(entity: str, pts: list[FloatArray | None], color: tuple[int, int, int],
               width: float, label: str) -> None:
        if all(p is None or p.shape[0] < 2 for p in pts):
            return
        rows = [p[:, :2] if p is not None and p.shape[0] >= 2 else np.zeros((0, 2))
                for p in pts]
        rec.log(entity, rr.LineStrips2D.from_fields(radii=width, colors=color, labels=label),
                static=True)
        rec.send_columns(entity, indexes=[times], columns=rr.LineStrips2D.columns(
            strips=rows))

    def points(entity: str, pts: list[dict[str, FloatArray]], color: tuple[int, int, int],
               size: float, prefix: str) -> None:
        names = next((list(p) for p in pts if p), [])
        if not names:
            return
        nan = np.full(2, np.nan)
        rows = np.array([[p[k][:2] if k in p else nan for k in names] for p in pts])
        rec.log(entity, rr.Points2D.from_fields(radii=size, colors=color,
                                                labels=[f"{prefix}{k}" for k in names],
                                                show_labels=True), static=True)
        rec.send_columns(entity, indexes=[times], columns=rr.Points2D.columns(positions=rows))

    strips("plane/ds/limit_cycle", [s.cycle for s in snaps], COLORS["cycle"], w * 1.5,
           "limit cycle of Theta")
    strips("plane/ds/theta_star", [s.star_cycle for s in snaps], COLORS["star"], w,
           "batch Theta*")
    strips("plane/ds/truth", [s.truth_cycle for s in snaps], COLORS["truth"], w * 0.7,
           "ground truth")
    strips("plane/ds/interaction", [s.trajectory for s in snaps], COLORS["trajectory"], w,
           "real trajectory (interaction)")
    strips("plane/ds/after", [s.after for s in snaps], COLORS["after"], w * 0.7,
           "after the interaction")
    points("plane/ds/targets", [s.targets for s in snaps], COLORS["cycle"], spacing * 0.25, "")
    points("plane/ds/star_targets", [s.star_targets for s in snaps], COLORS["star"],
           spacing * 0.18, "Theta* ")
    points("plane/ds/truth_targets", [s.truth_targets for s in snaps], COLORS["truth"],
           spacing * 0.12, "truth ")
    if task.dim == 3:
        rec.log("space/ds/field", rr.Arrows3D.from_fields(radii=radius, colors=COLORS["field"]),
                static=True)
        rec.send_columns("space/ds/field", indexes=[times], columns=rr.Arrows3D.columns(
            origins=origins, vectors=vectors))
        names = next((list(s.targets) for s in snaps if s.targets), [])
        if names:
            rec.log("space/ds/targets", rr.Points3D.from_fields(
                radii=spacing * 0.2, colors=COLORS["cycle"], labels=names), static=True)
            rec.send_columns("space/ds/targets", indexes=[times], columns=rr.Points3D.columns(
                positions=np.array([[s.targets.get(k, np.full(3, np.nan)) for k in names]
                                    for s in snaps])))
        rows3 = [s.trajectory if s.trajectory.shape[0] >= 2 else np.zeros((0, 3))
                 for s in snaps]
        rec.log("space/ds/interaction", rr.LineStrips3D.from_fields(
            radii=w, colors=COLORS["trajectory"]), static=True)
        rec.send_columns("space/ds/interaction", indexes=[times],
                         columns=rr.LineStrips3D.columns(strips=rows3))


def write_recording(task: Task, streams: Streams, result: ReplayResult, analysis: Analysis,
                    results: dict[str, Any], path: str | Path, *,
                    xdot_d: FloatArray | None = None, sink: str | None = None) -> Path:
    """Write the rerun recording of a fit to ``path`` (a ``.rrd`` file, or a folder: then
    ``path/recording.rrd``), atomically. Returns the file's path. ``xdot_d``: the
    :func:`~dsreplay.outputs.html_report.desired_velocity` if it is computed already;
    ``sink``: :data:`SINK` if None."""
    return start_recording(task, streams, result, analysis, results, path,
                           xdot_d=xdot_d, sink=sink).result()


def _pipe_available() -> bool:
    return hasattr(os, "pipe") and Path("/proc/self/fd").is_dir()


class _PipeCopy:
    """The read end of a pipe copied to ``target`` (atomically) in a thread. The pipe is read
    to its end whatever happens to the file, so rerun's writer never blocks nor fails (a
    failing rerun file sink logs to stderr and its flush hangs); the file's error is raised
    by :meth:`wait`."""

    def __init__(self, target: Path) -> None:
        self.target = target
        self.read_fd, self.write_fd = os.pipe()
        with contextlib.suppress(OSError, AttributeError):
            import fcntl

            fcntl.fcntl(self.write_fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        self.aborted = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="dsreplay-rrd-copy",
                                         daemon=True)
        self._thread.start()

    @property
    def path(self) -> str:
        """The pipe's write end as a path rerun's file sink can open."""
        return f"/proc/self/fd/{self.write_fd}"

    def close_write(self) -> None:
        """Our own copy of the write end closed (rerun has its own once ``save`` returned):
        the copy ends when rerun closes its file."""
        if self.write_fd >= 0:
            os.close(self.write_fd)
            self.write_fd = -1

    def _copy(self, tmp: Path) -> None:
        failed: BaseException | None = None
        with open(tmp, "wb", buffering=0) as dst:
            done = False
            if SPLICE and hasattr(os, "splice"):
                try:
                    done = self._splice(dst.fileno())
                except OSError as err:  # keep draining (below): rerun must reach its end
                    failed = err
            while not done:
                chunk = os.read(self.read_fd, PIPE_BYTES)
                if not chunk:
                    break
                if failed is None:
                    try:
                        dst.write(chunk)
                    except OSError as err:  # keep draining: rerun must reach its end
                        failed = err
        if failed is not None:
            raise failed
        if self.aborted:
            raise RuntimeError("the recording was not finished")

    def _splice(self, fd: int) -> bool:
        """The pipe moved into the file ``fd`` by ``os.splice``: True once rerun closed it;
        False if the file takes no splice (nothing of the pipe moved: it is read and written
        instead); the file's OSError is raised (what is left in the pipe is then drained)."""
        moved = 0
        while True:
            try:
                n = os.splice(self.read_fd, fd, PIPE_BYTES)
            except OSError as err:
                if moved == 0 and err.errno in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
                    return False
                raise
            if n == 0:
                return True
            moved += n

    def _run(self) -> None:
        try:
            write_atomic(self.target, self._copy)
        except BaseException as err:  # handed to wait()
            self._error = err
            with contextlib.suppress(OSError):
                while os.read(self.read_fd, PIPE_BYTES):
                    pass
        finally:
            os.close(self.read_fd)

    def wait(self) -> None:
        self.close_write()
        self._thread.join()
        if self._error is not None and not self.aborted:
            raise self._error


class PendingRecording:
    """A recording whose rows are all sent: rerun encodes them (without the GIL) and the file
    is written, in a thread, while the caller goes on; :meth:`result` waits for it."""

    def __init__(self, target: Path, rec: Any, stream: Any,
                 copy: _PipeCopy | None = None) -> None:
        self.target = target
        self._rec: Any = rec
        self._stream: Any = stream
        self._copy = copy
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._finish, name="dsreplay-rrd", daemon=True)
        self._thread.start()

    def _finish(self) -> None:
        try:
            self._rec.flush()
            if self._copy is not None:  # rerun's file sink: its file closed, then copied out
                self._rec.disconnect()
                self._copy.wait()
                return
            data = self._stream.read(flush=True) or b""
            self._rec.disconnect()  # its rows are encoded: rerun may free them now
            # encoded in memory and written by Python (H8): a full disk is an OSError, not
            # a dying Rust file-writer thread that logs to stderr
            write_atomic(self.target, lambda tmp: tmp.write_bytes(data))
        except BaseException as err:  # handed to result()
            self._error = err

    def result(self) -> Path:
        """The file's path once it is written (the thread's error, if any, raised here)."""
        self._thread.join()
        if self._rec is not None:
            self._rec.disconnect()
            # rerun keeps a disconnected recording's batching and sink threads alive until
            # it is swept as an orphan: drop ours and sweep (each call left 4 threads
            # behind; the 2 of the blueprint stream that rerun 0.41's send_blueprint makes
            # itself still stay)
            self._rec = self._stream = None
            _sweep_recordings()
        if self._error is not None:
            raise self._error
        return self.target


def start_recording(task: Task, streams: Streams, result: ReplayResult, analysis: Analysis,
                    results: dict[str, Any], path: str | Path, *,
                    xdot_d: FloatArray | None = None, sink: str | None = None
                    ) -> PendingRecording:
    """:func:`write_recording` up to the encoding: every row sent, the encoding and the atomic
    write under way in a thread (:class:`PendingRecording`). ``sink``: :data:`SINK` if None."""
    import rerun as rr

    target = Path(path)
    if target.suffix != ".rrd":
        target = target / "recording.rrd"
    sha = str((results.get("input", {}) or {}).get("sha256", "") or "")
    rec_id = str(uuid.uuid5(uuid.NAMESPACE_URL, f"dsreplay:{sha}:{task.kind}"))
    ts = sample_times(streams)
    tu = np.asarray(result.t, dtype=np.float64)
    axes = list(task.axes)
    m = task.dim
    x = streams.x
    v = streams.xdot
    xd = desired_velocity(task, streams, result) if xdot_d is None else xdot_d
    raw_all = streams.extras.get("velocity_raw")
    raw = (axes_of(np.asarray(raw_all, dtype=np.float64), streams.axis_index)
           if raw_all is not None and np.shape(raw_all) == (streams.n, 3) else None)
    logged_all = streams.extras.get("xdot_d")
    logged: FloatArray | None = None
    if logged_all is not None and np.shape(logged_all) == (streams.n, 3):
        logged = axes_of(np.asarray(logged_all, dtype=np.float64), streams.axis_index)
    elif logged_all is not None and np.shape(logged_all) == (streams.n, m):
        logged = np.asarray(logged_all, dtype=np.float64)
    # the force as the streams hold it: a view of a float64 wrench, or of a float32 one (a
    # lean view's, as stored: the envelope widens what it keeps)
    force = streams.wrench[:, :3]
    # the per-sample series' envelopes: each source array's in one pass over it, in threads
    # (nogil kernels) while the rest is sent; their rows are sent last
    bucket = bucket_size(ts)
    tt = envelope_times(ts, bucket) if bucket >= 3 else ts
    sources: dict[str, np.ndarray] = {
        "x": x, "v": v, "xd": xd, "force": force,
        "norm": streams.force_norm.reshape(-1, 1),
        **({"raw": raw} if raw is not None else {}),
        **({"logged": logged} if logged is not None else {})}
    keys = list(sources)
    pending_env = submit_threads(lambda key: envelope_block(_floats(sources[key]), bucket),
                                 keys)
    snaps, bounds = ds_snapshots(task, streams, result, analysis, results)
    has_pe = bool(analysis.pe_series) and np.size(analysis.pe_series.get("t", [])) > 0

    rec = rr.RecordingStream("dsreplay", recording_id=rec_id)
    copy: _PipeCopy | None = None
    stream: Any = None
    if (SINK if sink is None else sink) == "pipe" and _pipe_available():
        copy = _PipeCopy(target)
        try:
            rec.save(copy.path)  # rerun opens its own end of the pipe here
        except BaseException:
            copy.aborted = True
            copy.wait()
            rec.disconnect()
            del rec
            _sweep_recordings()
            raise
        copy.close_write()
    else:
        stream = rr.binary_stream(recording=rec)
    arrow = _Columns() if COLUMNS == "arrow" else None
    try:
        rec.send_blueprint(_blueprint(task, has_pe), make_active=False, make_default=True)
        start = float(streams.t0) + (float(streams.t[0]) if streams.n else 0.0)
        if np.isfinite(start) and start >= 0:  # the log's own start, not the fit's (H8)
            rec.send_recording_start_time_nanos(round(start * 1e9))
        rec.log("summary", rr.TextDocument(_summary_markdown(task, result, analysis, results),
                                           media_type=rr.MediaType.MARKDOWN), static=True)
        # ---- per-update series
        if tu.size:
            _series_style(rec, "adaptation/gate", ["gate (adapting)"], [COLORS["gate"]])
            _send(rec, "adaptation/gate", tu, result.gate.astype(np.float64), columns=arrow)
            _series_style(rec, "adaptation/error", [f"e.{a}" for a in axes])
            _send(rec, "adaptation/error", tu, result.error, columns=arrow)
            _series_style(rec, "adaptation/cost", ["J"], [COLORS["force"]])
            _send(rec, "adaptation/cost", tu, result.cost, columns=arrow)
            for j, name in enumerate(task.param_names):
                ent = f"adaptation/theta/{name}"
                _series_style(rec, ent, [name], [PALETTE[j % len(PALETTE)]])
                _send(rec, ent, tu, result.theta[:, j], columns=arrow)
            _series_style(rec, "adaptation/theta_normalized", list(task.param_names))
            _send(rec, "adaptation/theta_normalized", tu,
                  result.parameters.normalize(result.theta), columns=arrow)
            _series_style(rec, "adaptation/mode", ["mode"])
            _send(rec, "adaptation/mode", tu, result.mode.astype(np.float64), columns=arrow)
        if has_pe:
            pe = analysis.pe_series
            tpe = np.asarray(pe["t"], dtype=np.float64)
            _series_style(rec, "pe/eigenvalues", ["lambda_min", "lambda_max"])
            eig = np.column_stack([pe["min_eigenvalue"], pe["max_eigenvalue"]])
            _send(rec, "pe/eigenvalues", tpe, eig, columns=arrow)
            _series_style(rec, "pe/log10_eigenvalues", ["log10 lambda_min",
                                                        "log10 lambda_max"])
            with np.errstate(divide="ignore", invalid="ignore"):
                _send(rec, "pe/log10_eigenvalues", tpe,
                      np.where(eig > 0, np.log10(np.where(eig > 0, eig, 1.0)), np.nan),
                      columns=arrow)
            _series_style(rec, "pe/rank", ["rank"])
            _send(rec, "pe/rank", tpe, np.asarray(pe["rank"], dtype=np.float64),
                  columns=arrow)
        # ---- events: each interaction's start and end, in one send
        if analysis.segments:
            times: list[float] = []
            texts: list[str] = []
            for k, s in enumerate(analysis.segments):
                times += [s.segment.t_start, s.segment.t_end]
                texts += [f"interaction {k + 1} starts",
                          f"interaction {k + 1} ends: converged={s.convergence.converged}, "
                          f"PE rank {s.pe.rank}/{s.pe.size}"]
            rec.send_columns("events", indexes=[rr.TimeColumn(
                TIMELINE, duration=np.array(times, dtype=np.float64))],
                columns=rr.TextLog.columns(text=texts, level=["INFO"] * len(texts)))
        # ---- 2-D / 3-D views
        keep = stride(streams.n, TRAJECTORY_POINTS)
        rec.log("plane/trajectory", rr.LineStrips2D([x[keep, :2]], colors=(200, 200, 200),
                                                    radii=float(bounds[0, 1] - bounds[0, 0])
                                                    * 0.0015), static=True)
        dur = float(ts[-1] - ts[0]) if ts.size > 1 else 0.0
        robot = stride(streams.n, max(2, int(dur * ROBOT_POINT_RATE) + 1))
        rec.send_columns("plane/robot", indexes=[rr.TimeColumn(TIMELINE, duration=ts[robot])],
                         columns=rr.Points2D.columns(positions=x[robot, :2]))
        rec.log("plane/robot", rr.Points2D.from_fields(
            radii=float(bounds[0, 1] - bounds[0, 0]) * 0.012, colors=(214, 39, 40)),
            static=True)
        if m == 3:
            rec.log("space/trajectory", rr.LineStrips3D([x[keep]], colors=(200, 200, 200),
                                                        radii=0.002), static=True)
            rec.send_columns("space/robot", indexes=[rr.TimeColumn(TIMELINE,
                             duration=ts[robot])], columns=rr.Points3D.columns(
                             positions=x[robot]))
        _send_snapshots(rec, task, snaps, bounds)
        # ---- per-sample time series, their envelopes found meanwhile
        found = dict(zip(keys, (f.result() for f in pending_env), strict=True))
        if not found["force"][1]:  # NaN/inf in the force: drawn as the gate counts it
            found["force"] = envelope_block(np.nan_to_num(
                np.ascontiguousarray(force, dtype=np.float64)), bucket)
        env = {key: values for key, (values, _) in found.items()}
        # (entity, names, colors or None, values)
        series: list[tuple[str, list[str], list[tuple[int, int, int]] | None,
                           FloatArray]] = [
            ("signals/position", [f"x_r.{a}" for a in axes], None, env["x"])]
        for j, a in enumerate(axes):
            cols = [env["v"][:, j], env["xd"][:, j]]
            names = [f"real xdot_r.{a}", f"desired xdot_d.{a}"]
            colors = [COLORS["real"], COLORS["desired"]]
            if raw is not None:
                cols.append(env["raw"][:, j])
                names.append(f"raw xdot_r.{a}")
                colors.append(COLORS["raw"])
            if logged is not None:
                cols.append(env["logged"][:, j])
                names.append(f"logged xdot_d.{a}")
                colors.append(COLORS["logged"])
            series.append((f"signals/velocity/{a}", names, colors, np.column_stack(cols)))
        # ||F_ext|| as the gate thresholds it: that of the NaN-free force (Streams.force_norm)
        series.append(("signals/force", ["|F_ext|", "F_x", "F_y", "F_z"],
                       [COLORS["force"], PALETTE[0], PALETTE[2], PALETTE[4]],
                       np.column_stack([env["norm"][:, 0], env["force"]])))
        for ent, labels, style, values in series:
            _series_style(rec, ent, labels, style)
            _send(rec, ent, tt, values, columns=arrow)
    except BaseException:
        if copy is not None:
            copy.aborted = True
        rec.disconnect()
        if copy is not None:
            copy.wait()
        del stream, rec
        _sweep_recordings()
        raise
    return PendingRecording(target, rec, stream, copy)


def _floats(a: np.ndarray) -> np.ndarray:
    """``a`` as the envelope's kernel takes it: float64 or float32 as it is, else float64."""
    return a if a.dtype in (np.float64, np.float32) else np.asarray(a, dtype=np.float64)


def _sweep_recordings() -> None:
    """Free the native state of recordings no longer referenced (rerun_bindings)."""
    import rerun_bindings

    rerun_bindings.flush_and_cleanup_orphaned_recordings()
