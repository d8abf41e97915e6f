"""results.json and the Parquet tables of a fit, written atomically."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dsreplay.fitting.pipeline import FitResult
from dsreplay.outputs.atomic import write_atomic, write_text_atomic

#: Keys that change from run to run with the same input (left out of comparisons).
TIMING_KEYS = ("timing_s",)


def _clean(value: Any) -> Any:
    """JSON-safe: numpy scalars/arrays to Python, NaN/inf to None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def results_json(results: dict[str, Any]) -> str:
    return json.dumps(_clean(results), indent=2, sort_keys=False, allow_nan=False) + "\n"


def streams_frame(fr: FitResult) -> pd.DataFrame:
    s = fr.streams
    cols: dict[str, Any] = {"t": s.t - s.t[0]}
    for j, a in enumerate("xyz"):
        cols[a] = s.position[:, j]
    if s.velocity is not None:
        for j, a in enumerate("xyz"):
            cols[f"v{a}"] = s.velocity[:, j]
    raw = s.extras.get("velocity_raw")
    if raw is not None:
        for j, a in enumerate("xyz"):
            cols[f"v{a}_raw"] = np.asarray(raw)[:, j]
    for j, name in enumerate(("fx", "fy", "fz", "tx", "ty", "tz")):
        cols[name] = s.wrench[:, j]
    cols["force_norm"] = s.force_norm
    cols["gate"] = s.force_norm > fr.replay.hyper.force_threshold
    return pd.DataFrame(cols)


def theta_frame(fr: FitResult) -> pd.DataFrame:
    r = fr.replay
    cols: dict[str, Any] = {"t": r.t}
    u = r.parameters.normalize(r.theta)
    for j, n in enumerate(r.param_names):
        cols[n] = r.theta[:, j]
    for j, n in enumerate(r.param_names):
        cols[f"{n}_normalized"] = u[:, j]
    for j, a in enumerate(fr.task.axes):
        cols[f"e_{a}"] = r.error[:, j]
    cols["cost"] = r.cost
    cols["gate"] = r.gate
    cols["mode"] = [fr.task.modes[int(m)].name for m in r.mode]
    return pd.DataFrame(cols)


def write_results(fr: FitResult, out_dir: str | Path) -> dict[str, Path]:
    """results.json, streams.parquet and theta.parquet in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "streams": write_atomic(out / "streams.parquet",
                                lambda p: streams_frame(fr).to_parquet(p, index=False)),
        "theta": write_atomic(out / "theta.parquet",
                              lambda p: theta_frame(fr).to_parquet(p, index=False)),
    }
    paths["results"] = write_text_atomic(out / "results.json", results_json(fr.results))
    return paths


def load_results(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    return json.loads(p.read_text(encoding="utf-8"))  # type: ignore[no-any-return]
