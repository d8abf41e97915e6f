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
    "pe_margin": ("PE margin lambda_min / delta", "", False),
}


def _color(v: float, lo: float, hi: float, lower_better: bool) -> str:
    """Green (good) to red (bad) on a log scale when the range spans decades."""
    if not math.isfinite(v):
        return "#e0e0e0"
    if lo > 0 and hi / lo > 20:
        x = (math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo)) if hi > lo else 0.5
    else:
        x = (v - lo) / (hi - lo) if hi > lo else 0.5
    x = min(1.0, max(0.0, x))
    if not lower_better:
        x = 1.0 - x
    r = round(60 + 180 * x)
    g = round(170 - 110 * x)
    b = round(90 - 30 * x)
    return f"rgb({r},{g},{b})"


def _heatmap(df: pd.DataFrame, xk: str, yk: str, metric: str) -> str:
    label, unit, lower = METRIC_INFO[metric]
    if "source" in df and (df["source"] == "grid").any():
        df = df[df["source"] == "grid"]  # random draws would scatter the axes
    ok = df[df["status"] == "ok"]
    xs = sorted(df[xk].dropna().unique().tolist())
    ys = sorted(df[yk].dropna().unique().tolist())
    piv = ok.groupby([yk, xk])[metric].mean() if len(ok) else pd.Series(dtype=float)
    vals = np.array([v for v in piv.to_numpy(dtype=float) if math.isfinite(v)])
    lo, hi = (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)
    rows = []
    for y in ys:
        cells = [f"<th>{esc(y)}</th>"]
        for x in xs:
            v = float(piv.get((y, x), math.nan)) if len(piv) else math.nan
            cells.append(f'<td style="background:{_color(v, lo, hi, lower)}" title="{esc(xk)} = '
                         f'{esc(x)}, {esc(yk)} = {esc(y)}: {fnum(v)}">{fnum(v, ".3g")}</td>')
        rows.append("<tr>" + "".join(cells) + "</tr>")
    head = f"<tr><th>{esc(yk)} \\ {esc(xk)}</th>" + "".join(f"<th>{esc(x)}</th>"
                                                            for x in xs) + "</tr>"
    return (f'<div class="heatwrap"><h3>{esc(label)}{" [" + esc(unit) + "]" if unit else ""}'
            f'</h3><table class="heat"><thead>{head}</thead><tbody>{"".join(rows)}</tbody>'
            "</table></div>")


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
        "xlabel": "convergence time [s]", "ylabel": "fluctuation", "series": series,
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
    cols = ["config_id", *keys, "convergence_time", "converged_fraction", "final_error",
            "fluctuation", "pe_margin", "pareto", "status", "error", "runtime_s"]
    rows = []
    for _, r in df.iterrows():
        cells = []
        for c in cols:
            v = r.get(c)
            if c == "status":
                cells.append(f'<span class="{"ok" if v == "ok" else "bad"}">{esc(v)}</span>')
            elif c == "pareto":
                cells.append("&#9733;" if bool(v) else "")
            elif c == "error":
                cells.append(f'<span class="help">{esc(v or "")}</span>')
            elif isinstance(v, int | float | np.number) and not isinstance(v, bool):
                cells.append(fnum(v))
            else:
                cells.append(esc(v))
        rows.append(cells)
    body.append(table([esc(c) for c in cols], rows))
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
                       *[esc(k) for k in hkeys], "dsreplay"], rows))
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
    names = list(dict.fromkeys(n for r in results_list for n in (r.get("param_names") or [])))
    if names:
        body.append("<h2>Theta at the end of each run</h2>")
        trows = []
        series = []
        for i, (lab, r) in enumerate(zip(labels, results_list, strict=True)):
            pn = list(r.get("param_names") or [])
            th = r.get("theta_final") or []
            vals = {n: th[j] for j, n in enumerate(pn) if j < len(th)}
            trows.append([esc(lab), *[fnum(vals.get(n)) for n in names]])
            lo = {n: v.get("min") for n, v in ((r.get("task") or {}).get("params") or {})
                  .items()}
            hi = {n: v.get("max") for n, v in ((r.get("task") or {}).get("params") or {})
                  .items()}
            ys = []
            for n in names:
                v, a, b = vals.get(n), lo.get(n), hi.get(n)
                if v is None or a is None or b is None or not float(b) > float(a):
                    ys.append(math.nan)
                else:
                    ys.append((float(v) - float(a)) / (float(b) - float(a)))
            series.append({"name": lab, "x": list(range(len(names))), "y": ys,
                           "color": PALETTE[i % len(PALETTE)], "width": 1.6})
        body.append(table(["run", *[esc(n) for n in names]], trows))
        figs.append({"id": "f_theta_cmp", "spec": {
            "kind": "xy", "equal": False, "height": 320,
            "title": "Theta_final, normalised by the bounds (x: parameter index: "
                     + ", ".join(f"{i} = {n}" for i, n in enumerate(names)) + ")",
            "xlabel": "parameter", "ylabel": "normalised", "series": series}})
        body.append('<div class="fig" id="f_theta_cmp"></div>')
    return page("dsreplay comparison", "\n".join(body), figs)


def write_comparison_report(results_list: Sequence[dict[str, Any]], path: str | Path,
                            labels: Sequence[str] | None = None) -> Path:
    """Write the comparison of several results.json dicts to ``path`` (an ``.html`` file, or a
    folder: then ``path/compare.html``), atomically."""
    target = Path(path)
    if target.suffix.lower() not in (".html", ".htm"):
        target = target / "compare.html"
    return write_text_atomic(target, comparison_html(results_list, labels))
