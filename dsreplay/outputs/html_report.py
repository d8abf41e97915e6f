"""The self-contained HTML report of one fit (``DIR/report.html``).

The page carries its data as one JSON blob and draws every plot with the small inline SVG
plotting script in ``assets/plot.js`` (no CDN, no plotting library): zoom with the wheel or a
drag, pan with shift+drag, double-click to reset, hover for values. Long series are reduced to
at most :data:`MAX_POINTS` points per trace with min/max envelopes (every extreme is kept), so a
one-hour 500 Hz log gives a page of a few MB.

The figure data (desired velocity, the DS at each segment's end) is computed here and shared
with the rerun recording (:mod:`dsreplay.outputs.rerun_rec`).
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import math
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.adaptation.replay import ReplayResult
from dsreplay.analysis.analyze import Analysis
from dsreplay.ds.base import Task
from dsreplay.outputs.atomic import write_text_atomic
from dsreplay.streams.series import Streams

FloatArray = NDArray[np.float64]

#: Points per trace on the page (min/max envelope beyond that).
MAX_POINTS = 5000
#: DS snapshots (start + segment ends) drawn on the page at most.
MAX_SNAPSHOTS = 12
_CHUNK = 65536

ASSETS = Path(__file__).resolve().parent / "assets"


# --------------------------------------------------------------------------------------------
# Figure data shared with the rerun recording
# --------------------------------------------------------------------------------------------


#: What the views derive from the last streams they were given, by name (the streams held
#: weakly): the sample times and the trajectory's extremes are asked for by both views, and
#: each is a pass over a log-length array (on a fresh process, fresh pages for the times:
#: their faults cost as much as the subtraction).
_DERIVED: list[tuple[weakref.ref[Streams], dict[str, Any]]] = []


def _derived(streams: Streams, name: str, make: Callable[[], Any]) -> Any:
    """``make()`` for ``streams``, made once while they live (:data:`_DERIVED`)."""
    hit = _DERIVED[0] if _DERIVED else None
    if hit is None or hit[0]() is not streams:
        hit = (weakref.ref(streams, lambda _: _DERIVED.clear()), {})
        _DERIVED[:] = [hit]
    if name not in hit[1]:
        hit[1][name] = make()
    return hit[1][name]


def sample_times(streams: Streams) -> FloatArray:
    """Seconds from the first sample (the replay's clock), read-only; the same array for the
    same streams while they live."""
    def make() -> FloatArray:
        t = np.asarray(streams.t, dtype=np.float64)
        if t.size and t[0] == 0.0 and not np.signbit(t[0]):  # t - (+0.0) is t, bit for bit:
            ts = t.view()  # the clock of a table read back (no copy of a log-length array)
        else:
            ts = np.asarray(t - t[0], dtype=np.float64)
        ts.setflags(write=False)
        return ts

    return _derived(streams, "sample_times", make)  # type: ignore[no-any-return]


#: How :func:`desired_velocity` evaluates the built-in DS: ``"held"``, the compiled
#: zero-order hold (:func:`~dsreplay.outputs._kernels.held_velocity`: Theta's trigonometry
#: once per update); ``"task"``, ``Task.velocity`` at every sample (the reference, and the
#: path of a DS of one's own). Both agree to rounding (tests/test_outputs_fast.py).
DESIRED = "held"


def desired_velocity(task: Task, streams: Streams, result: ReplayResult) -> FloatArray:
    """(N, m) xdot_d = f(x_r; Theta(t)) of the active mode at every sample (zero-order hold)."""
    ts = sample_times(streams)
    x = streams.x
    n = int(ts.shape[0])
    out = np.empty((n, task.dim))
    if result.t.size == 0:
        full = result.theta0[None, :]
        modes = np.zeros(1, dtype=np.int64)
    else:
        full = np.vstack([result.theta0[None, :], result.theta])
        modes = np.concatenate([result.mode[:1], result.mode])
    single = len(task.modes) == 1
    held = _held_inputs(task, full, modes) if DESIRED == "held" else None
    if held is not None and bool(np.all(ts[1:] >= ts[:-1])):
        from dsreplay.outputs._kernels import held_velocity
        from dsreplay.outputs._threads import map_threads, workers

        kind, consts, full_c, modes_c, mode_index = held
        tu = np.array(result.t, dtype=np.float64)  # a writable copy: one kernel signature
        k = workers()
        edges = np.linspace(0, n, k + 1).astype(np.int64)
        map_threads(lambda j: held_velocity(kind, consts, x, full_c, ts, tu, modes_c,
                                            mode_index, int(edges[j]), int(edges[j + 1]),
                                            out), range(k))
        return out
    # 0: theta0, u + 1: after update u
    i = updates_before(result.t, ts) if result.t.size else np.zeros(n, dtype=np.int64)

    def rows(a: int, b: int) -> None:  # x float32 (a lean view's): widened, exactly, here
        ii = i[a:b]
        if single:
            out[a:b] = np.real(task.velocity(_f64(x[a:b]), full[ii], 0))
            return
        md = modes[ii]
        for mode in np.unique(md):
            sel = np.flatnonzero(md == mode) + a
            out[sel] = np.real(task.velocity(_f64(x[sel]), full[i[sel]], int(mode)))

    def run(chunks: list[tuple[int, int]]) -> None:
        for a, b in chunks:
            rows(a, b)

    chunks = [(a, min(n, a + _CHUNK)) for a in range(0, n, _CHUNK)]  # temporaries in cache
    if task.kernel is None:  # a user's DS: its code, in this thread
        run(chunks)
        return out
    from dsreplay.outputs._threads import map_threads, workers

    k = workers()  # the built-in DS: numpy's loops, in threads over disjoint rows
    map_threads(run, [chunks[j::k] for j in range(k)])
    return out


def _f64(a: NDArray[Any]) -> FloatArray:
    """``a`` in float64 (a float32 view as stored widened exactly; float64: ``a`` itself)."""
    return np.asarray(a, dtype=np.float64)


def _held_inputs(task: Task, full: FloatArray, modes: NDArray[Any]
                 ) -> tuple[int, FloatArray, FloatArray, NDArray[np.int64], NDArray[np.int64]
                            ] | None:
    """What :func:`~dsreplay.outputs._kernels.held_velocity` takes for ``task``: its kind,
    constants, the parameter sets, their modes and each mode's parameter indices; None
    where it does not apply (a DS of one's own, modes with different constants or sizes,
    a DS whose dimension is not the task's, a Theta that is not float64)."""
    kind = task.kernel
    if kind is None or full.dtype != np.float64:
        return None
    consts = {tuple(sorted(m.ds.constants().items())) for m in task.modes}
    sizes = {len(m.index) for m in task.modes}
    if len(consts) != 1 or len(sizes) != 1 or any(m.ds.dim != task.dim for m in task.modes):
        return None
    from dsreplay.adaptation._fast import kernel_constants

    c = kernel_constants(kind, task.modes[0].ds.constants())
    mode_index = np.array([m.index for m in task.modes], dtype=np.int64).reshape(
        len(task.modes), -1)
    md = np.ascontiguousarray(modes, dtype=np.int64)
    if md.size and (int(md.min()) < 0 or int(md.max()) >= len(task.modes)):
        return None
    return kind, c, np.ascontiguousarray(full), md, mode_index


def updates_before(tu: FloatArray, ts: FloatArray) -> NDArray[np.int64]:
    """``np.searchsorted(tu, ts, side="right")`` (the updates at or before each sample time)
    for ``tu`` sorted; with ``ts`` increasing too (a log's clock) by counting: each update
    found among the samples, then a running sum (the long array is not searched)."""
    n = int(ts.shape[0])
    if n < 2 * tu.shape[0] or not bool(np.all(ts[1:] > ts[:-1])):
        return np.searchsorted(tu, ts, side="right")
    first = np.searchsorted(ts, tu, side="left")  # update u counts from sample first[u] on
    return np.cumsum(np.bincount(first, minlength=n + 1)[:n])


def axes_of(a: FloatArray, index: Sequence[int]) -> FloatArray:
    """The columns ``index`` of ``a`` (N, 3): a view if they are a run (no copy), else a
    C-ordered copy (numpy's ``a[:, index]`` is Fortran-ordered: a layout of its own for the
    compiled passes)."""
    idx = list(index)
    if idx and idx == list(range(idx[0], idx[0] + len(idx))):
        return a[:, idx[0]:idx[0] + len(idx)]
    return np.ascontiguousarray(a[:, idx])


def envelope(t: FloatArray, y: FloatArray, max_points: int = MAX_POINTS
             ) -> tuple[FloatArray, FloatArray]:
    """Reduce (t, y) to at most ``max_points`` points keeping each bucket's min and max.

    The points stay in time order, so the polyline is the min/max envelope of the full-rate
    signal: no spike is lost. NaNs are ignored within a bucket (all-NaN buckets give NaN).
    """
    n = int(t.shape[0])
    if n <= max_points:
        return t, y
    from dsreplay.outputs._kernels import edge_bucket_envelope

    order = edge_bucket_envelope(np.asarray(y, dtype=np.float64), _edges(n, max_points))
    return t[order], y[order]


def _edges(n: int, max_points: int) -> NDArray[np.int64]:
    """:func:`envelope`'s buckets of ``n`` samples: their edges."""
    return np.linspace(0, n, max(1, max_points // 2) + 1).astype(np.int64)


def envelope_orders(v: FloatArray, max_points: int = MAX_POINTS) -> list[NDArray[np.int64]] | None:
    """The samples :func:`envelope` keeps of each column of ``v`` (n, c), all columns in one
    pass over ``v``; None if it keeps them all (``n <= max_points``)."""
    n = int(v.shape[0])
    if n <= max_points:
        return None
    from dsreplay.outputs._kernels import edge_bucket_envelope_block

    # float32 (a lean view's, as stored) as it is: the same order as its widened float64
    w = v if v.dtype in (np.float64, np.float32) else _f64(v)
    return list(edge_bucket_envelope_block(w, _edges(n, max_points)))


def stride(n: int, max_points: int) -> NDArray[np.int64]:
    """Evenly spaced indices (first and last included) to keep at most ``max_points``."""
    if n <= max_points:
        return np.arange(n, dtype=np.int64)
    # strictly increasing since the step (n - 1) / (max_points - 1) exceeds 1
    return np.linspace(0, n - 1, max(2, max_points)).round().astype(np.int64)


@dataclass(frozen=True)
class DSSnapshot:
    """The DS at one instant beside the real trajectory (the paper's Fig. 4/5 d-f).

    Attributes:
        label: "start" or "segment k".
        t: time of the snapshot [s]; t_from, t_to: the trajectory's window [s].
        theta: Theta in force; mode: the active DS (index into ``task.modes``).
        grid, vectors: (G, m) field points and f(grid; theta) of ``mode``.
        cycle: (n, 2) limit cycle of Theta (polishing) or None.
        targets: mode name -> (m,) attractor (pick-and-place).
        trajectory: (k, m) real trajectory in [t_from, t_to]; after: after t_to until the
            next interaction (the robot running the adapted DS alone).
        star_cycle, star_targets: the same for the batch Theta* (if estimated).
        truth_cycle, truth_targets: the same for the ground truth (if known).
    """

    label: str
    t: float
    t_from: float
    t_to: float
    theta: FloatArray
    mode: int
    grid: FloatArray
    vectors: FloatArray
    cycle: FloatArray | None
    targets: dict[str, FloatArray]
    trajectory: FloatArray
    after: FloatArray
    theta_star: FloatArray | None = None
    star_cycle: FloatArray | None = None
    star_targets: dict[str, FloatArray] = field(default_factory=dict)
    truth: FloatArray | None = None
    truth_cycle: FloatArray | None = None
    truth_targets: dict[str, FloatArray] = field(default_factory=dict)


def is_polishing(task: Task) -> bool:
    return task.settings.get("ds") == "polishing" or task.kind == "polishing"


def _cycle(task: Task, theta: FloatArray | None) -> FloatArray | None:
    if theta is None or not is_polishing(task):
        return None
    ds = task.modes[0].ds
    lc = getattr(ds, "limit_cycle", None)
    if lc is None:
        return None
    return np.asarray(lc(theta[list(task.modes[0].index)], 200), dtype=np.float64)


def _targets(task: Task, theta: FloatArray | None) -> dict[str, FloatArray]:
    if theta is None or task.switching != "attractor":
        return {}
    return {m.name: np.asarray(theta[list(m.index)], dtype=np.float64) for m in task.modes}


def plane_bounds(task: Task, streams: Streams, extra: list[FloatArray]) -> FloatArray:
    """[[xmin, xmax], [ymin, ymax]] of the trajectory and ``extra`` points, padded 10%."""
    from dsreplay.outputs._kernels import nan_extremes

    pts = list(_derived(streams, "plane_extremes",  # nanmin, nanmax over time in one pass
                        lambda: nan_extremes(streams.x[:, :2])))
    for e in extra:
        if e.size:
            pts += [np.nanmin(e[..., :2].reshape(-1, 2), axis=0),
                    np.nanmax(e[..., :2].reshape(-1, 2), axis=0)]
    arr = np.asarray(pts)
    lo, hi = arr.min(axis=0), arr.max(axis=0)
    span = np.maximum(hi - lo, 1e-3)
    centre = 0.5 * (lo + hi)
    half = 0.5 * span.max() * 1.1  # square box: equal aspect
    return np.array([[centre[0] - half, centre[0] + half], [centre[1] - half, centre[1] + half]])


def _truth_for(results: dict[str, Any] | None, t0: float, t1: float) -> FloatArray | None:
    gt = (results or {}).get("ground_truth") or {}
    best, overlap = None, 0.0
    for seg in gt.get("segments", []) or []:
        ov = min(t1, float(seg["t_end"])) - max(t0, float(seg["t_start"]))
        if ov > overlap and seg.get("theta_star") is not None:
            best, overlap = np.asarray(seg["theta_star"], dtype=np.float64), ov
    return best


def ds_snapshots(task: Task, streams: Streams, result: ReplayResult, analysis: Analysis,
                 results: dict[str, Any] | None = None, *, grid_n: int = 21,
                 max_points: int = 4000, only: Sequence[int] | None = None
                 ) -> tuple[list[DSSnapshot], FloatArray]:
    """The DS at the start and at each segment's end, and the common plane bounds (of all
    of them); ``only``: the snapshots to make, by index (0: the start, k: segment k)."""
    ts = sample_times(streams)
    x = streams.x
    segs = analysis.segments
    theta0 = result.theta0
    mode0 = int(result.mode[0]) if result.mode.size else 0
    extra: list[FloatArray] = []
    thetas = [theta0] + [s.theta_end for s in segs]
    for th in thetas:
        c = _cycle(task, th)
        if c is not None:
            extra.append(c)
        extra += list(_targets(task, th).values())
    bounds = plane_bounds(task, streams, [np.atleast_2d(e) for e in extra])

    def window(a: float, b: float) -> FloatArray:
        lo, hi = np.searchsorted(ts, a, side="left"), np.searchsorted(ts, b, side="right")
        return np.asarray(x[lo:hi][stride(int(hi - lo), max_points)], dtype=np.float64)

    zfill = np.nanmean(_f64(x[:, 2:]), axis=0) if task.dim > 2 else np.zeros(0)

    def field_at(theta: FloatArray, mode: int) -> tuple[FloatArray, FloatArray]:
        gx = np.linspace(bounds[0, 0], bounds[0, 1], grid_n)
        gy = np.linspace(bounds[1, 0], bounds[1, 1], grid_n)
        X, Y = np.meshgrid(gx, gy)
        pts = np.zeros((X.size, task.dim))
        pts[:, 0], pts[:, 1] = X.ravel(), Y.ravel()
        if task.dim > 2:
            m = task.modes[mode]
            target = theta[list(m.index)] if task.switching == "attractor" else None
            fill = (target[2:] if target is not None and target.size == task.dim
                    else zfill)
            pts[:, 2:] = fill
        vec = np.asarray(np.real(task.velocity(pts, theta, mode)), dtype=np.float64)
        return pts, vec

    snaps: list[DSSnapshot] = []
    wanted = set(range(len(segs) + 1)) if only is None else {int(i) for i in only}
    first_start = segs[0].segment.t_start if segs else float(ts[-1])
    if 0 in wanted:
        g, v = field_at(theta0, mode0)
        snaps.append(DSSnapshot("start", 0.0, 0.0, min(first_start, float(ts[-1])), theta0,
                                mode0, g, v, _cycle(task, theta0), _targets(task, theta0),
                                window(0.0, first_start), np.zeros((0, task.dim))))
    for k, rep in enumerate(segs):
        if k + 1 not in wanted:
            continue
        a, b = rep.segment.t_start, rep.segment.t_end
        nxt = segs[k + 1].segment.t_start if k + 1 < len(segs) else float(ts[-1])
        u_end = int(np.searchsorted(result.t, b, side="right")) - 1
        mode = int(result.mode[u_end]) if u_end >= 0 and result.t[u_end] >= a else mode0
        theta = np.asarray(rep.theta_end, dtype=np.float64)
        g, v = field_at(theta, mode)
        star = rep.estimate.theta_star if rep.estimate is not None else None
        truth = _truth_for(results, a, b)
        snaps.append(DSSnapshot(
            f"segment {k + 1}", b, a, b, theta, mode, g, v, _cycle(task, theta),
            _targets(task, theta), window(a, b), window(b, min(nxt, b + 30.0)),
            star, _cycle(task, star), _targets(task, star),
            truth, _cycle(task, truth), _targets(task, truth)))
    return snaps, bounds


# --------------------------------------------------------------------------------------------
# Page building blocks (also used by the comparison reports)
# --------------------------------------------------------------------------------------------

PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf"]
C_REAL, C_DESIRED, C_RAW = "#1f77b4", "#ff7f0e", "#b0b0b0"
C_FORCE, C_STAR, C_TRUTH, C_AFTER = "#d62728", "#2ca02c", "#000000", "#8fb8e0"


class Raw(str):
    """A pre-encoded JSON fragment (a number array) inserted verbatim by :func:`to_json`."""


#: How :func:`num_array` writes its numbers: ``"compiled"``, one pass of
#: :func:`~dsreplay.outputs._kernels.format_g` (printf's ``%g``, correctly rounded, from the
#: exact scaled value; Python's formatting where a value is beyond it); ``"python"``, Python's
#: own ``%g`` of every value (the reference). Both write the same text
#: (tests/test_outputs_fast.py).
NUMBERS = "compiled"


def num_array(a: Any, digits: int = 6) -> Raw:
    """A compact JSON array of ``digits`` significant digits (``%g``); NaN/inf become null."""
    arr = np.asarray(a, dtype=np.float64).ravel()
    if arr.size == 0:
        return Raw("[]")
    if NUMBERS == "compiled":
        from dsreplay.outputs._kernels import format_g

        text, ok = format_g(arr, int(digits))
        if ok:
            return Raw("[" + text.tobytes().decode("ascii") + "]")
    # one format string for the whole array: the %-operator's C loop, ~4x np.char.mod
    txt = (f"%.{digits}g," * arr.size % tuple(arr.tolist()))[:-1]
    if not bool(np.isfinite(arr).all()):  # %g writes nan, inf, -inf: nothing else has n
        txt = ",".join("null" if "n" in x else x for x in txt.split(","))
    return Raw("[" + txt + "]")


def to_json(obj: Any) -> str:
    """JSON with :class:`Raw` fragments and numpy values; safe inside a <script> element."""
    from json.encoder import encode_basestring_ascii as text  # json.dumps of a str

    def enc(o: Any) -> str:
        if isinstance(o, Raw):
            return str(o)
        if isinstance(o, str):
            return text(o)
        if isinstance(o, dict):
            return "{" + ",".join(text(str(k)) + ":" + enc(v) for k, v in o.items()) + "}"
        if isinstance(o, list | tuple):
            return "[" + ",".join(enc(v) for v in o) + "]"
        if isinstance(o, np.ndarray):
            return str(num_array(o))
        if isinstance(o, np.generic):
            o = o.item()
        if isinstance(o, float) and not math.isfinite(o):
            return "null"
        return json.dumps(o)
    # no "<", ">" or "&" at all: "</script>" and "<!--" in a string cannot end or upset the
    # <script> element (outside strings JSON has none of them)
    return (enc(obj).replace("<", "\\u003c").replace(">", "\\u003e")
            .replace("&", "\\u0026"))


def trace(name: str, t: Any, y: Any, color: str, *, width: float = 1.3, dash: str | None = None,
          max_points: int = MAX_POINTS, opacity: float | None = None,
          digits: int = 6, order: NDArray[np.int64] | None = None) -> dict[str, Any]:
    """A time-series trace, reduced to its min/max envelope beyond ``max_points``; ``order``:
    the samples that envelope keeps, if found already (:func:`envelope_orders`)."""
    if order is not None:  # the kept samples only widened (y float32: a lean view's)
        tt, yy = _f64(np.asarray(t)[order]), _f64(np.asarray(y)[order])
    else:
        tt, yy = envelope(np.asarray(t, dtype=np.float64), np.asarray(y, dtype=np.float64),
                          max_points)
    out: dict[str, Any] = {"name": name, "x": num_array(tt, 7), "y": num_array(yy, digits),
                           "color": color, "width": width}
    if dash:
        out["dash"] = dash
    if opacity is not None:
        out["opacity"] = opacity
    return out


def asset(name: str) -> str:
    return (ASSETS / name).read_text(encoding="utf-8")


def esc(v: Any) -> str:
    return html.escape(str(v), quote=True)


def fnum(v: Any, fmt: str = ".4g") -> str:
    """A number for a table cell ('-' for None/NaN)."""
    if v is None or isinstance(v, str):
        return esc(v) if isinstance(v, str) else "-"
    try:
        f = float(v)
    except (TypeError, ValueError):
        return esc(v)
    return "-" if not math.isfinite(f) else format(f, fmt)


def table(header: list[str], rows: list[list[str]], cls: str = "") -> str:
    """An HTML table; cells are HTML already (escape text with :func:`esc`)."""
    head = ("<thead><tr>" + "".join(f"<th>{h}</th>" for h in header) + "</tr></thead>"
            if any(header) else "")
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}">{head}<tbody>{body}</tbody></table>'


def page(title: str, body: str, figures: list[dict[str, Any]]) -> str:
    """A complete self-contained page: inline CSS, the plotting script, the figure data."""
    boot = """
(function () {
  var figs = JSON.parse(document.getElementById("figdata").textContent);
  var made = 0;
  figs.forEach(function (f) {
    var c = document.getElementById(f.id);
    if (!c) return;
    f.spec.width = c.clientWidth || 800;
    if (f.spec.kind === "xy" && !f.spec.height) f.spec.height = Math.min(f.spec.width, 520);
    DSPlot.create(c, f.spec);
    made++;
  });
  window.DSREPLAY_PLOTS = made;
  window.DSREPLAY_READY = true;
})();
"""
    plot_js = asset("plot.js")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta http-equiv=\"Content-Security-Policy\" content=\"{csp(plot_js, boot)}\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{esc(title)}</title><style>{asset('report.css')}</style></head>"
            f"<body><main>{body}</main>"
            f"<script type=\"application/json\" id=\"figdata\">{to_json(figures)}</script>"
            f"<script>{plot_js}</script><script>{boot}</script></body></html>\n")


def csp(*scripts: str) -> str:
    """The page's Content-Security-Policy: only its own scripts run (by their sha256), nothing
    is fetched, no plugins, forms or base URL; inline styles (colour cells) are allowed."""
    hashes = " ".join("'sha256-" + base64.b64encode(hashlib.sha256(s.encode()).digest()).decode()
                      + "'" for s in scripts)
    return (f"default-src 'none'; script-src {hashes}; style-src 'unsafe-inline'; "
            "img-src data:; base-uri 'none'; form-action 'none'; object-src 'none'")


# --------------------------------------------------------------------------------------------
# The report of one fit
# --------------------------------------------------------------------------------------------


def _bands(analysis: Analysis) -> list[dict[str, Any]]:
    return [{"x0": s.segment.t_start, "x1": s.segment.t_end} for s in analysis.segments]


def _fig(figs: list[dict[str, Any]], fid: str, spec: dict[str, Any], cls: str = "fig") -> str:
    figs.append({"id": fid, "spec": spec})
    return f'<div class="{cls}" id="{fid}"></div>'


def _time_figures(task: Task, streams: Streams, result: ReplayResult, analysis: Analysis,
                  figs: list[dict[str, Any]], xdot_d: FloatArray | None = None) -> str:
    ts = sample_times(streams)
    bands = _bands(analysis)
    tu = result.t
    axes = list(task.axes)
    out = ['<h2>Interaction forces and tracking error <span class="help">(paper Fig. 4a / '
           '5a; shaded: interaction segments)</span></h2>']
    out.append(_fig(figs, "f_force", {
        "title": "External force ||F_ext||", "ylabel": "N", "xlabel": "t [s]", "group": "t",
        "bands": bands, "hlines": [{"y": result.hyper.force_threshold, "color": "#d62728"}],
        "series": [trace("||F_ext||", ts, streams.force_norm, C_FORCE)]}))
    if tu.size:
        out.append(_fig(figs, "f_error", {
            "title": "Tracking error e(t) (Eq. 4)", "ylabel": "m/s", "xlabel": "t [s]",
            "group": "t", "bands": bands,
            "series": [trace(f"e.{a}", tu, result.error[:, j], PALETTE[j])
                       for j, a in enumerate(axes)]
            + [trace("||e||", tu, np.linalg.norm(result.error, axis=1), "#444", width=1.0)]}))
        out.append(_fig(figs, "f_cost", {
            "title": "Cost J(t)", "ylabel": "(m/s)^2", "xlabel": "t [s]", "group": "t",
            "bands": bands, "series": [trace("J", tu, result.cost, "#9467bd")]}))
    out.append('<h2>Desired and real velocity <span class="help">(Fig. 4b / 5b; desired: '
               'f(x_r; Theta(t)) of the active DS)</span></h2>')
    xd = desired_velocity(task, streams, result) if xdot_d is None else xdot_d
    v = streams.xdot
    raw_all = streams.extras.get("velocity_raw")
    raw = (axes_of(np.asarray(raw_all, dtype=np.float64), streams.axis_index)
           if raw_all is not None and np.shape(raw_all) == (streams.n, 3) else None)
    # each array's envelopes in one pass over it (two threads: the passes are nogil)
    from dsreplay.outputs._threads import map_threads

    blocks = [v, xd] + ([raw] if raw is not None else [])
    orders = map_threads(envelope_orders, blocks)

    def at(k: int, j: int) -> NDArray[np.int64] | None:
        found = orders[k]
        return None if found is None else found[j]

    for j, a in enumerate(axes):
        series = []
        if raw is not None:
            series.append(trace(f"raw xdot_r.{a}", ts, raw[:, j], C_RAW, width=1.0,
                                order=at(2, j)))
        series += [trace(f"real xdot_r.{a}", ts, v[:, j], C_REAL, order=at(0, j)),
                   trace(f"desired xdot_d.{a}", ts, xd[:, j], C_DESIRED, order=at(1, j))]
        out.append(_fig(figs, f"f_vel_{a}", {
            "title": f"Velocity along {a}", "ylabel": "m/s", "xlabel": "t [s]", "group": "t",
            "bands": bands, "series": series}))
    return "\n".join(out)


def _param_figures(task: Task, result: ReplayResult, analysis: Analysis,
                   results: dict[str, Any], figs: list[dict[str, Any]]) -> str:
    tu = result.t
    if not tu.size:
        return ""
    params = result.parameters
    bands = _bands(analysis)
    u = params.normalize(result.theta)
    out = ['<h2>Adaptation of the parameters <span class="help">(Fig. 4c / 5c; green: batch '
           'Theta* with its 95% band per segment; black dashed: ground truth)</span></h2>']
    out.append(_fig(figs, "f_theta_norm", {
        "title": "Theta(t), normalised to [0, 1] by the bounds", "xlabel": "t [s]",
        "ylabel": "normalised", "group": "t", "bands": bands,
        "series": [trace(n, tu, u[:, j], PALETTE[j % len(PALETTE)])
                   for j, n in enumerate(params.names)]}))
    gt = (results.get("ground_truth") or {}).get("segments", []) or []
    cells = []
    for j, name in enumerate(params.names):
        rects, series = [], [trace(name, tu, result.theta[:, j], PALETTE[j % len(PALETTE)])]
        for s in analysis.segments:
            est = s.estimate
            if est is None or not bool(np.asarray(est.fitted)[j]):
                continue
            c = float(est.theta_star[j])
            ci = float(est.theta_star_ci[j]) if np.isfinite(est.theta_star_ci[j]) else 0.0
            rects.append({"x0": s.segment.t_start, "x1": s.segment.t_end, "y0": c - ci,
                          "y1": c + ci, "color": C_STAR, "opacity": 0.3})
            series.append({"name": "Theta*", "x": [s.segment.t_start, s.segment.t_end],
                           "y": [c, c], "color": C_STAR, "width": 2, "legend": False})
        for g in gt:
            star = g.get("theta_star")
            if star is None or j >= len(star):
                continue
            series.append({"name": "truth", "x": [g["t_start"], g["t_end"]],
                           "y": [star[j], star[j]], "color": C_TRUTH, "dash": "6 4",
                           "width": 1.2, "legend": False})
        title = f"{name} (fixed)" if not params.adapt[j] else name
        cells.append(_fig(figs, f"f_theta_{j}", {
            "title": title, "xlabel": "t [s]", "group": "t", "bands": bands,
            "rects": rects, "series": series, "height": 180}))
    out.append('<div class="grid2">' + "".join(cells) + "</div>")
    pe = analysis.pe_series
    if pe and np.size(pe.get("t", [])):
        lo = np.log10(np.maximum(np.asarray(pe["min_eigenvalue"], dtype=np.float64), 1e-300))
        hi = np.log10(np.maximum(np.asarray(pe["max_eigenvalue"], dtype=np.float64), 1e-300))
        lo[np.asarray(pe["min_eigenvalue"]) <= 0] = np.nan
        hi[np.asarray(pe["max_eigenvalue"]) <= 0] = np.nan  # nothing excited: a gap
        lo = np.maximum(lo, hi - 12.0)  # show 12 decades below lambda_max at most
        out.append('<h3>Persistent excitation over a sliding window (Eq. 13)</h3>')
        out.append(_fig(figs, "f_pe", {
            "title": "log10 eigenvalues of the sliding-window Gram of S (adapted parameters; "
                     "lambda_min clipped 12 decades below lambda_max)",
            "xlabel": "t [s]", "ylabel": "log10 lambda", "group": "t", "bands": bands,
            "series": [trace("log10 lambda_max", pe["t"], hi, PALETTE[0]),
                       trace("log10 lambda_min", pe["t"], lo, PALETTE[3])]}))
        out.append(_fig(figs, "f_rank", {
            "title": "rank of the sliding-window Gram", "xlabel": "t [s]", "group": "t",
            "bands": bands, "height": 150,
            "series": [trace("rank", pe["t"], pe["rank"], PALETTE[4])]}))
    return "\n".join(out)


def _xy(a: FloatArray | None, t: FloatArray | None = None) -> tuple[Raw, Raw]:
    if a is None or a.shape[0] == 0:
        return Raw("[]"), Raw("[]")
    return num_array(a[:, 0]), num_array(a[:, 1])


def _ds_figures(task: Task, streams: Streams, result: ReplayResult, analysis: Analysis,
                results: dict[str, Any], figs: list[dict[str, Any]]) -> str:
    total = 1 + len(analysis.segments)
    keep = None
    if total > MAX_SNAPSHOTS:  # the start, the last and evenly spread segments between
        keep = np.unique(np.linspace(0, total - 1, MAX_SNAPSHOTS).round().astype(int))
    snaps, bounds = ds_snapshots(task, streams, result, analysis, results, grid_n=17,
                                 max_points=1500, only=None if keep is None else keep.tolist())
    if not snaps:
        return ""
    labels = [int(s.label.split()[-1]) if s.label != "start" else 0 for s in snaps]
    span = float(bounds[0, 1] - bounds[0, 0])
    vmax = max(float(np.max(np.linalg.norm(s.vectors[:, :2], axis=1), initial=0.0))
               for s in snaps)
    scale = 0.9 * span / 16 / vmax if vmax > 0 else 1.0
    c0 = _cycle(task, result.theta0)
    ax = list(task.axes)
    out = ['<h2>The DS at each interaction\'s end <span class="help">(Fig. 4d-f / 5d-f: vector '
           'field and limit cycle/targets of the adapted Theta beside the real trajectory; '
           'projection on (' + esc(ax[0]) + ", " + esc(ax[1]) + "))</span></h2>"]
    cells = []
    if total > len(snaps):
        out.append(f'<p class="help">{len(snaps)} of {total} snapshots shown (the start, the '
                   'last and evenly spread segments); recording.rrd holds them all.</p>')
    for k, s in zip(labels, snaps, strict=True):
        series: list[dict[str, Any]] = []

        def line(name: str, pts: FloatArray | None, color: str, width: float,
                 dash: str | None = None, series: list[dict[str, Any]] = series) -> None:
            if pts is None or pts.shape[0] < 2:
                return
            x, y = _xy(pts)
            d: dict[str, Any] = {"name": name, "x": x, "y": y, "color": color, "width": width}
            if dash:
                d["dash"] = dash
            series.append(d)

        line("real trajectory", s.trajectory, C_REAL, 1.2)
        line("after (robot alone)", s.after, C_AFTER, 1.0)
        if k > 0:
            line("initial limit cycle", c0, "#999999", 1.0, "3 3")
        line("limit cycle of Theta", s.cycle, C_DESIRED, 2.4)
        line("batch Theta*", s.star_cycle, C_STAR, 1.6, "7 4")
        line("ground truth", s.truth_cycle, C_TRUTH, 1.2, "2 3")
        points = []
        for name, p in s.targets.items():
            points.append({"x": float(p[0]), "y": float(p[1]), "label": name,
                           "color": C_DESIRED, "r": 6})
        for p in s.star_targets.values():
            points.append({"x": float(p[0]), "y": float(p[1]), "label": "",
                           "color": C_STAR, "marker": "x"})
        for p in s.truth_targets.values():
            points.append({"x": float(p[0]), "y": float(p[1]), "label": "",
                           "color": C_TRUTH, "r": 2.5})
        gx, gy = _xy(s.grid)
        vx, vy = _xy(s.vectors)
        title = ("Start: Theta_0" if k == 0 else
                 f"Segment {k}: {s.t_from:.1f}-{s.t_to:.1f} s, Theta at its end")
        cells.append(_fig(figs, f"f_ds_{k}", {
            "kind": "xy", "title": title, "xlabel": f"{ax[0]} [m]", "ylabel": f"{ax[1]} [m]",
            "xrange": [float(bounds[0, 0]), float(bounds[0, 1])],
            "yrange": [float(bounds[1, 0]), float(bounds[1, 1])],
            "arrows": {"x": gx, "y": gy, "u": vx, "v": vy, "scale": scale, "color": "#aaaaaa"},
            "series": series, "points": points}))
    cls = "grid3" if len(cells) >= 3 else "grid2"
    out.append(f'<div class="{cls}">' + "".join(cells) + "</div>")
    return "\n".join(out)


def _segment_tables(task: Task, analysis: Analysis, results: dict[str, Any]) -> str:
    segs = results.get("segments") or [s.as_dict() for s in analysis.segments]
    out = ['<h2>Interaction segments: convergence and persistent excitation</h2>',
           '<p class="help">PE: eigenvalues of the time-averaged Gram of S over the segment '
           '(Eq. 13) for the adapted parameters; directions at or below delta are unexcited '
           '(they do not converge). Predicted rates: epsilon alpha lambda (Eq. 12); observed: '
           'the log-linear decay of ||u(t) - u_end||.</p>']
    rows = []
    for k, s in enumerate(segs):
        pe = s.get("pe", {}) or {}
        rates = pe.get("predicted_rates") or []
        unexc = pe.get("unexcited") or []
        ulab = "<br>".join(esc(u.get("label", "")) + f" (lambda = {fnum(u.get('eigenvalue'))})"
                           for u in unexc) or "none"
        ok = pe.get("satisfied")
        conv = s.get("converged")
        rows.append([
            str(k + 1), f"{fnum(s.get('t_start'), '.2f')}-{fnum(s.get('t_end'), '.2f')}",
            esc(", ".join(s.get("adapted", []))),
            f'<span class="{"ok" if ok else "bad"}">{pe.get("rank", "-")}/{pe.get("size", "-")}'
            "</span>",
            f'<span class="num">{fnum(pe.get("min_eigenvalue"))}</span>',
            fnum(pe.get("delta")), fnum(pe.get("condition")), ulab,
            (f"{fnum(min(rates))} - {fnum(max(rates))}" if rates else "-"),
            fnum(pe.get("observed_rate")),
            f'<span class="{"ok" if conv else "bad"}">'
            + ("yes" if conv else esc((s.get("convergence") or {}).get("status") or "no"))
            + "</span>"
            + (f" ({fnum(s.get('convergence_time'), '.2f')} s)" if conv else
               f" <span class='help'>{esc((s.get('convergence') or {}).get('reason', ''))}"
               "</span>"),
        ])
    out.append(table(["#", "t [s]", "adapted", "PE rank", "lambda_min", "delta", "condition",
                      "unexcited directions", "predicted rates [1/s]", "observed rate [1/s]",
                      "converged"], rows))
    names = list(results.get("param_names") or task.param_names)
    prow = []
    for k, s in enumerate(segs):
        te = s.get("theta_end") or []
        ts_ = s.get("theta_star") or []
        ci = s.get("theta_star_ci") or []
        for j, n in enumerate(names):
            if n not in (s.get("adapted") or []):
                continue
            prow.append([str(k + 1), esc(n), fnum(te[j] if j < len(te) else None),
                         fnum(ts_[j] if j < len(ts_) else None),
                         fnum(ci[j] if j < len(ci) else None)])
    if prow:
        out.append("<h3>Theta at each segment's end and the batch Theta* (Eq. 8)</h3>")
        out.append(table(["segment", "parameter", "Theta_end", "Theta*", "95% half-width"],
                         prow))
    trow = []
    for k, s in enumerate(segs):
        ev = s.get("error_vs_truth")
        if not ev:
            continue
        for what in ("theta_end", "theta_star"):
            d = ev.get(what)
            if d:
                trow.append([str(k + 1), what, esc(", ".join(f"{a} = {fnum(b)}"
                                                             for a, b in d.items()))])
    if trow:
        out.append("<h3>Errors against the ground truth</h3>")
        out.append(table(["segment", "of", "errors (m, rad)"], trow))
    return "\n".join(out)


def _settings_tables(task: Task, result: ReplayResult, results: dict[str, Any]) -> str:
    hyper = results.get("hyperparameters") or result.hyper.as_dict()
    from dsreplay.adaptation.hyper import UNITS

    out = ["<h2>Hyper-parameters</h2>",
           table(["name", "value", "unit"], [[esc(k), esc(v), esc(UNITS.get(k, ""))]
                                             for k, v in hyper.items()])]
    params = result.parameters
    out.append("<h3>Parameters</h3>")
    out.append(table(["name", "Theta_0", "min", "max", "adapt", "Theta_final"], [
        [esc(n), fnum(params.init[j]), fnum(params.lower[j]), fnum(params.upper[j]),
         "yes" if params.adapt[j] else "no", fnum(result.theta_final[j])]
        for j, n in enumerate(params.names)]))
    desc = results.get("task") or task.describe()
    consts = desc.get("constants", {}) if isinstance(desc, dict) else {}
    if consts:
        out.append("<h3>DS constants</h3>")
        out.append(table(["mode", "constants"], [[esc(m), esc(", ".join(
            f"{k} = {v}" for k, v in c.items()))] for m, c in consts.items()]))
    return "\n".join(out)


def _provenance(results: dict[str, Any]) -> str:
    inp = results.get("input") or {}
    prov = results.get("provenance") or {}
    rows = [["input file", f"<code>{esc(inp.get('path', '-'))}</code>"],
            ["format", esc(inp.get("format", "-"))],
            ["sha256", f"<code>{esc(inp.get('sha256', '-'))}</code>"],
            ["dsreplay", esc(results.get("dsreplay_version", "-"))]]
    cmd = prov.get("command") or []
    rows.append(["command line", "<code>" + esc(" ".join(str(c) for c in cmd) or "-")
                 + "</code>"])
    out = ["<h2>Provenance</h2>", table(["", ""], rows)]
    versions = prov.get("versions") or {}
    if versions:
        out.append(table(["package", "version"], [[esc(k), esc(v)]
                                                  for k, v in versions.items()]))
    other = {k: v for k, v in inp.items() if k not in ("path", "format", "sha256")}
    if other:
        out.append("<details><summary>input details</summary><pre class=\"mono\">"
                   + esc(json.dumps(other, indent=1, default=str)[:20000]) + "</pre></details>")
    return "\n".join(out)


def build_report_html(task: Task, streams: Streams, result: ReplayResult, analysis: Analysis,
                      results: dict[str, Any], *, xdot_d: FloatArray | None = None) -> str:
    """The report page as a string (see :func:`write_html_report`)."""
    figs: list[dict[str, Any]] = []
    inp = results.get("input") or {}
    n_seg = len(analysis.segments)
    conv = sum(1 for s in analysis.segments if s.convergence.converged)
    pe_ok = sum(1 for s in analysis.segments if s.pe.satisfied)
    head = (f"<h1>dsreplay report: {esc(task.kind)}</h1>"
            f"<p class=\"sub\"><code>{esc(inp.get('path', ''))}</code> &middot; "
            f"{streams.duration:.1f} s, {streams.n:,} samples, {result.t.size:,} updates "
            f"&middot; {n_seg} interaction segment(s), {conv} converged, {pe_ok} with PE "
            f"&middot; dsreplay {esc(results.get('dsreplay_version', ''))}</p>"
            "<p class=\"help\">Plots: wheel to zoom, drag a box to zoom, shift+drag to pan, "
            "double-click to reset, hover for values, click a legend entry to hide it. Time "
            "plots zoom together. Long series show their min/max envelope "
            f"(at most {MAX_POINTS} points per trace).</p>")
    body = "\n".join([
        head,
        _time_figures(task, streams, result, analysis, figs, xdot_d),
        _param_figures(task, result, analysis, results, figs),
        _ds_figures(task, streams, result, analysis, results, figs),
        _segment_tables(task, analysis, results),
        _settings_tables(task, result, results),
        _provenance(results),
    ])
    return page(f"dsreplay report: {task.kind}", body, figs)


def write_html_report(task: Task, streams: Streams, result: ReplayResult, analysis: Analysis,
                      results: dict[str, Any], path: str | Path, *,
                      xdot_d: FloatArray | None = None) -> Path:
    """Write the self-contained HTML report of a fit to ``path`` (an ``.html`` file, or a
    folder: then ``path/report.html``), atomically. Returns the file's path. ``xdot_d``: the
    :func:`desired_velocity` if it is computed already (the recording draws it too)."""
    target = Path(path)
    if target.suffix.lower() not in (".html", ".htm"):
        target = target / "report.html"
    return write_text_atomic(target, build_report_html(task, streams, result, analysis,
                                                       results, xdot_d=xdot_d))
