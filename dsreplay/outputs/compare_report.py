"""Comparison reports: a sweep's ``compare.html`` and ``dsreplay report DIR...`` over several
results.json. Self-contained pages built with the same inline plotting script as the report."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dsreplay.outputs.atomic import write_text_atomic
from dsreplay.outputs.html_report import PALETTE, esc, fnum, page, table

#: metric -> (label, unit, lower is better)
METRIC_INFO: dict[str, tuple[str, str, bool]] = {
    "convergence_time": ("convergence time", "s", True),
    "final_error": ("final error vs Theta*", "m or raw units", True),
    "fluctuation": ("fluctuation after convergence", "normalised std", True),
    "pe_margin": ("PE margin lambda_min / delta", "ratio; > 1: PE holds", False),
}


#: Units of the swept keys (heatmap axes, table heads).
KEY_UNITS = {"epsilon": "1", "h": "1", "window": "s", "samples": "1", "dt": "s",
             "force_threshold": "N", "normalize": "", "cost": "", "step": ""}


def key_label(key: str) -> str:
    """A swept key with its unit: ``adaptation.window [s]``."""
    unit = KEY_UNITS.get(key.rsplit(".", maxsplit=1)[-1], "")
    return f"{key} [{unit}]" if unit else key


def _color(v: float, ref: float, lower_better: bool) -> str:
    """A diverging scale around ``ref`` (the baseline run): white = the same, green =
    better, red = worse, full colour at a factor of 10 (or a difference as large as
    ``|ref|``), so a tiny difference stays pale."""
    if not math.isfinite(v) or not math.isfinite(ref):
        return "#e0e0e0"
    x = math.log10(v / ref) if v > 0 and ref > 0 else (v - ref) / max(abs(ref), 1e-300)
    x = max(-1.0, min(1.0, x))
    good = -x if lower_better else x  # > 0: better than the reference
    a = abs(good)
    r, g, b = (60, 170, 90) if good > 0 else (220, 60, 50)
    mix = [round(255 + (c - 255) * a) for c in (r, g, b)]
    return f"rgb({mix[0]},{mix[1]},{mix[2]})"


def _heatmap(df: pd.DataFrame, xk: str, yk: str, metric: str) -> str:
    label, unit, lower = METRIC_INFO[metric]
    base = df[(df["source"] == "baseline") & (df["status"] == "ok")] if "source" in df else df[:0]
    ref_v = float(base[metric].astype(float).iloc[0]) if len(base) else math.nan
    if "source" in df and (df["source"] == "grid").any():
        df = df[df["source"] == "grid"]  # random draws would scatter the axes
    ok = df[df["status"] == "ok"]
    xs = sorted(df[xk].dropna().unique().tolist())
    ys = sorted(df[yk].dropna().unique().tolist())
    piv = ok.groupby([yk, xk])[metric].mean() if len(ok) else pd.Series(dtype=float)
    vals = np.array([v for v in piv.to_numpy(dtype=float) if math.isfinite(v)])
    ref = ref_v if math.isfinite(ref_v) else (float(np.median(vals)) if vals.size else math.nan)
    rows = []
    for y in ys:
        cells = [f"<th>{esc(y)}</th>"]
        for x in xs:
            v = float(piv.get((y, x), math.nan)) if len(piv) else math.nan
            cells.append(f'<td style="background:{_color(v, ref, lower)}" title="{esc(xk)} = '
                         f'{esc(x)}, {esc(yk)} = {esc(y)}: {fnum(v)}">{fnum(v, ".3g")}</td>')
        rows.append("<tr>" + "".join(cells) + "</tr>")
    head = (f"<tr><th>{esc(key_label(yk))} \\ {esc(key_label(xk))}</th>"
            + "".join(f"<th>{esc(x)}</th>" for x in xs) + "</tr>")
    what = ("the baseline run (the log's own hyper-parameters)" if math.isfinite(ref_v)
            else "the median cell (no baseline run)")
    note = (f'<p class="help">colour: relative to {what}, {fnum(ref, ".3g")}; white = the same, '
            "green better, red worse, full colour at 10x.</p>")
    return (f'<div class="heatwrap"><h3>{esc(label)}{" [" + esc(unit) + "]" if unit else ""}'
            f'</h3><table class="heat"><thead>{head}</thead><tbody>{"".join(rows)}</tbody>'
            f"</table>{note}</div>")


def _pareto_figure(df: pd.DataFrame, keys: list[str], figs: list[dict[str, Any]]) -> str:
    ok = df[(df["status"] == "ok") & np.isfinite(df["convergence_time"].astype(float))
            & np.isfinite(df["fluctuation"].astype(float))]
    if ok.empty:
        return "<p>No run converged: no Pareto front.</p>"
    pts = []
    for _, r in ok.iterrows():
        tip = f"config {int(r['config_id'])}: " + ", ".join(
            f"{k.split('.')[-1]} = {fnum(r[k])}" for k in keys)
        pts.append({"x": float(r["convergence_time"]), "y": float(r["fluctuation"]),
                    "color": PALETTE[3] if r["pareto"] else "#7f7f7f",
                    "r": 5 if r["pareto"] else 3.5, "tip": tip})
    front = ok[ok["pareto"]].sort_values("convergence_time")
    series = [{"name": "Pareto front", "x": front["convergence_time"].astype(float).tolist(),
               "y": front["fluctuation"].astype(float).tolist(), "color": PALETTE[3],
               "width": 1.5, "dash": "5 3"}]
    figs.append({"id": "f_pareto", "spec": {
        "kind": "xy", "equal": False, "height": 420, "title":
        "Speed vs fluctuation (red: Pareto front; hover for the configuration)",
        "xlabel": "convergence time [s]", "ylabel": "fluctuation [normalised std]",
        "series": series,
        "points": pts}})
    return '<div class="fig" id="f_pareto"></div>'


def sweep_report_html(df: pd.DataFrame, axes: Sequence[str] | None = None) -> str:
    """The sweep's comparison page: heatmaps over two grid axes, the Pareto front, a table."""
    keys = list(df.attrs.get("keys") or [c for c in df.columns if c.startswith("adaptation.")])
    varied = [k for k in keys if df[k].nunique(dropna=True) > 1]
    ax = list(axes) if axes else (varied + [k for k in keys if k not in varied])[:2]
    n_ok = int((df["status"] == "ok").sum())
    figs: list[dict[str, Any]] = []
    body = [f"<h1>dsreplay sweep: {esc(df.attrs.get('task', ''))}</h1>",
            f'<p class="sub">{len(df)} configurations, {n_ok} ok, {len(df) - n_ok} failed '
            f"&middot; final error against the {esc(df.attrs.get('reference', '?'))} "
            f"&middot; swept: {esc(', '.join(keys))}</p>"]
    base = df.attrs.get("base_hyper") or {}
    if base:
        body.append('<p class="help">base hyper-parameters: ' + esc(", ".join(
            f"{k} = {v}" for k, v in base.items())) + "</p>")
    body.append("<h2>Speed / fluctuation trade-off</h2>")
    body.append(_pareto_figure(df, keys, figs))
    if len(ax) == 2:
        others = [k for k in keys if k not in ax]
        body.append(f"<h2>Heatmaps over {esc(ax[0])} (columns) and {esc(ax[1])} (rows)</h2>")
        if others:
            body.append(f'<p class="help">cells: mean over {esc(", ".join(others))} of the '
                        "runs that succeeded; grey: none succeeded or no value.</p>")
        body.append('<p class="help">grid configurations only (random draws are in the '
                    "Pareto plot and the table).</p>")
        body.append('<div class="grid2">' + "".join(_heatmap(df, ax[0], ax[1], m)
                                                  for m in METRIC_INFO) + "</div>")
    body.append("<h2>All runs</h2>")
    cols = ["config_id", "source", *keys, "convergence_time", "converged_fraction",
            "final_error", "fluctuation", "pe_margin", "pareto", "status", "error",
            "runtime_s"]
    cols = [c for c in cols if c != "source" or "source" in df]
    rows = []
    for _, r in df.iterrows():
        cells = []
        for c in cols:
            v = r.get(c)
            if c == "status":
                cells.append(f'<span class="{"ok" if v == "ok" else "bad"}">{esc(v)}</span>')
            elif c == "source" and v == "baseline":
                cells.append("<b>baseline</b>")
            elif c == "pareto":
                cells.append("&#9733;" if bool(v) else "")
            elif c == "error":
                cells.append(f'<span class="help">{esc(v or "")}</span>')
            elif isinstance(v, int | float | np.number) and not isinstance(v, bool):
                cells.append(fnum(v))
            else:
                cells.append(esc(v))
        rows.append(cells)
    heads = {"convergence_time": "convergence_time [s]", "runtime_s": "runtime_s [s]",
             **{k: key_label(k) for k in keys}}
    body.append(table([esc(heads.get(c, c)) for c in cols], rows))
    return page(f"dsreplay sweep: {df.attrs.get('task', '')}", "\n".join(body), figs)


def comparison_html(results_list: Sequence[dict[str, Any]],
                    labels: Sequence[str] | None = None) -> str:
    """One page comparing several results.json: settings, per-segment outcome, Theta_final."""
    labels = list(labels) if labels else [
        str((r.get("input") or {}).get("path", f"run {i + 1}")) for i, r in
        enumerate(results_list)]
    figs: list[dict[str, Any]] = []
    hkeys = list(dict.fromkeys(k for r in results_list for k in (r.get("hyperparameters")
                                                                 or {})))
    body = [f"<h1>dsreplay comparison of {len(results_list)} result(s)</h1>",
            "<h2>Runs</h2>"]
    rows = []
    for lab, r in zip(labels, results_list, strict=True):
        inp = r.get("input") or {}
        segs = r.get("segments") or []
        conv = sum(1 for s in segs if s.get("converged"))
        n_pe = sum(1 for s in segs if (s.get("pe") or {}).get("satisfied"))
        hyp = r.get("hyperparameters") or {}
        rows.append([esc(lab), esc((r.get("task") or {}).get("kind", "")),
                     f"<code>{esc(str(inp.get('sha256', ''))[:12])}</code>",
                     str(len(segs)), str(conv), str(n_pe),
                     *[esc(hyp.get(k, "")) for k in hkeys],
                     esc(r.get("dsreplay_version", ""))])
    body.append(table(["run", "task", "sha256", "segments", "converged", "PE ok",
                       *[esc(key_label(k)) for k in hkeys], "dsreplay"], rows))
    body.append("<h2>Segments</h2>")
    srows = []
    for lab, r in zip(labels, results_list, strict=True):
        for k, s in enumerate(r.get("segments") or []):
            pe = s.get("pe") or {}
            ev = s.get("error_vs_truth") or {}
            err = ev.get("theta_end") or {}
            srows.append([esc(lab), str(k + 1),
                          f"{fnum(s.get('t_start'), '.2f')}-{fnum(s.get('t_end'), '.2f')}",
                          "yes" if s.get("converged") else "no",
                          fnum(s.get("convergence_time"), ".3g"),
                          f"{pe.get('rank', '-')}/{pe.get('size', '-')}",
                          fnum(pe.get("min_eigenvalue")),
                          esc(", ".join(f"{a} = {fnum(b)}" for a, b in err.items()))])
    body.append(table(["run", "#", "t [s]", "converged", "t_conv [s]", "PE rank",
                       "lambda_min", "error of Theta_end vs truth"], srows))
    groups = task_groups(results_list)
    if len(groups) > 1:
        body.append('<p class="bad">These results are of ' + str(len(groups)) + " different "
                    "tasks (" + esc("; ".join(g[0] for g in groups)) + "): Theta is compared "
                    "only within a task, in a section of its own below.</p>")
    for title, idx in groups:
        runs = [(labels[i], results_list[i], PALETTE[i % len(PALETTE)]) for i in idx]
        if len(groups) > 1:
            body.append(f"<hr><h2>Task {esc(title)}: {len(runs)} run(s)</h2>")
        body.append(theta_sections(runs, figs))
    return page("dsreplay comparison", "\n".join(body), figs)


def task_groups(results_list: Sequence[dict[str, Any]]) -> list[tuple[str, list[int]]]:
    """Runs grouped by task (kind, axes and parameter names): only these compare."""
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, r in enumerate(results_list):
        task = r.get("task") or {}
        key = (task.get("kind"), tuple(task.get("axes") or ()),
               tuple(r.get("param_names") or ()))
        groups.setdefault(key, []).append(i)
    return [(f"{k[0]} on {', '.join(k[1])}", v) for k, v in groups.items()]


def _bounds(r: dict[str, Any]) -> dict[str, tuple[float, float]]:
    out = {}
    for n, v in ((r.get("task") or {}).get("params") or {}).items():
        lo, hi = v.get("min"), v.get("max")
        if isinstance(lo, int | float) and isinstance(hi, int | float) and hi > lo:
            out[n] = (float(lo), float(hi))
    return out


def _strip(name: str, marks: list[tuple[str, str, float | None, float | None]],
           bounds: tuple[float, float] | None) -> str:
    """One parameter's row of a categorical strip chart: each run's value (and 95 % interval)
    placed between the parameter's bounds."""
    if bounds is None:
        return (f"<tr><th>{esc(name)}</th><td>no bounds</td><td></td></tr>")
    lo, hi = bounds
    lanes = []
    for k, (lab, color, v, ci) in enumerate(marks):
        if v is None or not math.isfinite(v):
            continue
        top = 4 + 9 * k
        pos = 100 * min(1.0, max(0.0, (v - lo) / (hi - lo)))
        tip = f"{lab}: {fnum(v)}" + (f" \u00b1 {fnum(ci)}" if ci else "")
        if ci is not None and math.isfinite(ci) and ci > 0:
            a = 100 * min(1.0, max(0.0, (v - ci - lo) / (hi - lo)))
            b = 100 * min(1.0, max(0.0, (v + ci - lo) / (hi - lo)))
            lanes.append(f'<span title="{esc(tip)}" style="position:absolute;left:{a:.2f}%;'
                         f"width:{max(b - a, 0.3):.2f}%;top:{top + 2}px;height:3px;"
                         f'background:{color};opacity:0.45"></span>')
        lanes.append(f'<span title="{esc(tip)}" style="position:absolute;left:calc({pos:.2f}% '
                     f"- 3px);top:{top}px;width:7px;height:7px;border-radius:50%;"
                     f'background:{color}"></span>')
    height = 8 + 9 * len(marks)
    return (f"<tr><th>{esc(name)}</th><td style=\"min-width:320px\"><div style=\"position:"
            f'relative;height:{height}px;background:#f3f3f3;border-left:1px solid #999;'
            f'border-right:1px solid #999">{"".join(lanes)}</div></td>'
            f"<td>{fnum(lo)} .. {fnum(hi)}</td></tr>")


def _strip_table(names: list[str], runs: list[tuple[str, str]],
                 values: list[dict[str, tuple[float | None, float | None]]],
                 bounds: dict[str, tuple[float, float]]) -> str:
    legend = " ".join(f'<span style="color:{c}">&#9679;</span> {esc(lab)}' for lab, c in runs)
    rows = [_strip(n, [(lab, c, *vals.get(n, (None, None))) for (lab, c), vals in
                       zip(runs, values, strict=True)], bounds.get(n)) for n in names]
    return (f'<p class="help">{legend}; each bar spans the parameter\'s bounds (min .. max, '
            "in its own units, from results.json task.params); a band: the 95 % interval."
            f'</p><table><thead><tr><th>parameter</th><th>value (min left, max right)</th>'
            f'<th>bounds</th></tr></thead><tbody>{"".join(rows)}</tbody></table>')


def _star_figure(runs: list[tuple[str, dict[str, Any], str]],
                 bounds: dict[str, tuple[float, float]], figs: list[dict[str, Any]]) -> str:
    """Theta* of every segment, normalised by the bounds, the runs side by side within each
    segment (x: the segment number), with the 95 % intervals; hover for run and parameter."""
    fid = "f_theta_cmp" if not any(f["id"] == "f_theta_cmp" for f in figs) else (
        f"f_theta_cmp_{len(figs)}")
    pts, rects = [], []
    width = 0.6 / max(1, len(runs))
    n_seg = max(len(r.get("segments") or []) for _, r, _ in runs)
    for i, (lab, r, color) in enumerate(runs):
        pn = list(r.get("param_names") or [])
        for k, seg in enumerate(r.get("segments") or []):
            star = seg.get("theta_star") or []
            ci = seg.get("theta_star_ci") or []
            x = k + 1 + i * width  # the first run on the segment number, the next beside
            for j, n in enumerate(pn):
                b = bounds.get(n)
                v = star[j] if j < len(star) else None
                if b is None or v is None:
                    continue
                span = b[1] - b[0]
                y = (float(v) - b[0]) / span
                e = ci[j] if j < len(ci) else None
                tip = f"{lab}: {n} = {fnum(v)}" + (f" \u00b1 {fnum(e)}" if e else "")
                pts.append({"x": x, "y": y, "color": color, "r": 3.5, "tip": tip})
                if e:
                    rects.append({"x0": x - 0.02, "x1": x + 0.02, "y0": y - float(e) / span,
                                  "y1": y + float(e) / span, "color": color, "opacity": 0.3})
    if not pts:
        return ""
    figs.append({"id": fid, "spec": {
        "kind": "xy", "equal": False, "height": 300,
        "title": "Theta* per segment, normalised by each parameter's bounds (runs side by "
                 "side; hover: run, parameter, value and 95 % interval)",
        "xlabel": "segment number", "ylabel": "Theta* (0 = min, 1 = max of its bounds)",
        "xrange": [0.7, n_seg + 0.8], "series": [], "points": pts, "rects": rects}})
    return f'<div class="fig" id="{fid}"></div>'


def theta_sections(runs: list[tuple[str, dict[str, Any], str]],
                   figs: list[dict[str, Any]] | None = None) -> str:
    """Theta* with its intervals per segment, the runs side by side; Theta_final per run;
    both as tables and on a categorical parameter axis."""
    names = list(dict.fromkeys(n for _, r, _ in runs for n in (r.get("param_names") or [])))
    if not names:
        return ""
    bounds: dict[str, tuple[float, float]] = {}
    for _, r, _ in runs:
        bounds = {**_bounds(r), **bounds}
    out = ["<h2>Theta* per segment (batch estimate, 95 % interval), side by side</h2>"]
    if figs is not None:
        out.append(_star_figure(runs, bounds, figs))
    n_seg = max(len(r.get("segments") or []) for _, r, _ in runs)
    for k in range(n_seg):
        head = ["parameter"]
        cols: list[dict[str, tuple[float | None, float | None]]] = []
        who: list[tuple[str, str]] = []
        for lab, r, color in runs:
            segs = r.get("segments") or []
            if k >= len(segs):
                continue
            seg = segs[k]
            pn = list(r.get("param_names") or [])
            star = seg.get("theta_star") or []
            ci = seg.get("theta_star_ci") or []
            cols.append({n: (star[j] if j < len(star) else None,
                             ci[j] if j < len(ci) else None) for j, n in enumerate(pn)})
            who.append((lab, color))
            head.append(f"{esc(lab)} ({fnum(seg.get('t_start'), '.1f')}-"
                        f"{fnum(seg.get('t_end'), '.1f')} s)")
        rows = []
        for n in names:
            cells = [esc(n)]
            for c in cols:
                v, e = c.get(n, (None, None))
                cells.append("-" if v is None else fnum(v) + (f" &plusmn; {fnum(e, '.2g')}"
                                                             if e is not None else ""))
            rows.append(cells)
        out.append(f"<h3>Segment {k + 1}</h3>")
        out.append(table(head, rows))
        out.append(_strip_table(names, who, cols, bounds))
    out.append("<h2>Theta at the end of each run</h2>")
    finals: list[dict[str, tuple[float | None, float | None]]] = []
    trows = []
    for lab, r, _ in runs:
        pn = list(r.get("param_names") or [])
        th = r.get("theta_final") or []
        vals: dict[str, tuple[float | None, float | None]] = {
            n: (th[j] if j < len(th) else None, None) for j, n in enumerate(pn)}
        finals.append(vals)
        trows.append([esc(lab), *[fnum(vals.get(n, (None, None))[0]) for n in names]])
    out.append(table(["run", *[esc(n) for n in names]], trows))
    out.append(_strip_table(names, [(lab, c) for lab, _, c in runs], finals, bounds))
    return "\n".join(out)




def write_comparison_report(results_list: Sequence[dict[str, Any]], path: str | Path,
                            labels: Sequence[str] | None = None) -> Path:
    """Write the comparison of several results.json dicts to ``path`` (an ``.html`` file, or a
    folder: then ``path/compare.html``), atomically."""
    target = Path(path)
    if target.suffix.lower() not in (".html", ".htm"):
        target = target / "compare.html"
    return write_text_atomic(target, comparison_html(results_list, labels))
