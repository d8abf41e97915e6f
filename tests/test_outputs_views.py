"""The views ``dsreplay fit`` draws are the ones ``dsreplay report DIR`` draws later (issue 10
item 3): fit draws them from its tables in memory, rounded as stored (float32 where they are
float32-precise), instead of reading the Parquet files back; ``report DIR`` reads the files.
The real writers and readers on both sides: pyarrow's Parquet, rerun's RRD reader."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dsreplay.adaptation import Hyperparameters
from dsreplay.fitting.config import resolve
from dsreplay.fitting.pipeline import FitResult, fit_streams
from dsreplay.outputs.folder import load_folder, views_from_tables
from dsreplay.outputs.results import (
    finish_results,
    staged_views,
    stored_tables,
    write_results,
    write_views,
)
from dsreplay.sim.kinematic import KinematicLog

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

CASES = {"polishing": (Hyperparameters(epsilon=1.0), "polishing"),
         "pickplace": (Hyperparameters(epsilon=5.0, samples=1, window=0.0), "pickplace")}


def _fit(log: KinematicLog, hyper: Hyperparameters, task: str) -> FitResult:
    cfg = resolve([{"task": {"kind": task}, "adaptation": hyper.as_dict()}])
    info = {"path": "sim.mcap", "format": "mcap", "sha256": "cd" * 32}
    return fit_streams(log.streams, cfg, load_info=info, truth=log.truth,
                       command=["dsreplay", "fit", "sim.mcap"])


@pytest.fixture(scope="module", params=sorted(CASES))
def fitted(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
           ) -> tuple[FitResult, Path]:
    """A fit and its folder, written as ``dsreplay fit`` writes it."""
    log = request.getfixturevalue(f"{request.param}_log")
    fr = _fit(log, *CASES[request.param])
    out = tmp_path_factory.mktemp(request.param)
    t0 = time.perf_counter()
    write_results(fr, out, json_file=False)
    write_views(fr, out)
    finish_results(fr, out, t0)
    return fr, out


def _arrays(fr: FitResult) -> dict[str, Any]:
    s, r = fr.streams, fr.replay
    out = {"t": s.t, "t0": s.t0, "position": s.position, "velocity": s.velocity,
           "wrench": s.wrench, "x": s.x, "xdot": s.xdot, "force_norm": s.force_norm,
           "replay.t": r.t, "theta": r.theta, "theta0": r.theta0, "error": r.error,
           "cost": r.cost, "gate": r.gate, "mode": r.mode}
    out.update({f"extras.{k}": v for k, v in s.extras.items()})
    out.update({f"pe.{k}": v for k, v in fr.analysis.pe_series.items()})
    return out


def test_memory_gives_the_arrays_the_files_give(fitted: tuple[FitResult, Path]) -> None:
    fr, out = fitted
    tables = stored_tables(fr)
    mem = views_from_tables(fr, {k: c for k, (c, _) in tables.items()}, tables["streams"][1])
    disk = load_folder(out)
    a, b = _arrays(mem), _arrays(disk)
    assert a.keys() == b.keys()
    assert "extras.velocity_raw" in a  # the raw velocity is drawn too
    for k in a:
        assert np.array_equal(np.asarray(a[k]), np.asarray(b[k]), equal_nan=True), k
    # float32 storage did round something (else this test could not tell memory from disk)
    assert not np.array_equal(mem.streams.position, fr.streams.position)
    assert [s.as_dict() for s in mem.analysis.segments] == \
        [s.as_dict() for s in disk.analysis.segments]


def _content(path: Path) -> dict[tuple[str, bool], dict[str, list[Any]]]:
    """Per entity (and static or not), its rows' columns, the chunks joined in their order
    (rerun's batcher cuts chunks by timing), without what rerun stamps at writing: row
    ids, the ``log_time``/``log_tick`` of ``rec.log`` and the start time where the log has
    none."""
    out: dict[tuple[str, bool], dict[str, list[Any]]] = {}
    for ch in RrdReader(path).stream():
        batch = ch.to_record_batch()
        keep = [n for n in batch.schema.names if "RowId" not in n and "row_id" not in n
                and n not in ("RecordingInfo:start_time", "log_time", "log_tick")]
        rows = out.setdefault((ch.entity_path, ch.is_static), {})
        for name, values in batch.select(keep).to_pydict().items():
            rows.setdefault(name, []).extend(_nan_free(values))
    return out


def _nan_free(v: Any) -> Any:
    """``v`` with NaN as a string (NaN != NaN would fail any comparison)."""
    if isinstance(v, dict):
        return {k: _nan_free(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_nan_free(x) for x in v]
    return "NaN" if isinstance(v, float) and math.isnan(v) else v


def test_report_dir_draws_the_same_page_and_recording(fitted: tuple[FitResult, Path],
                                                      tmp_path: Path) -> None:
    _, out = fitted
    again = tmp_path / "again"
    again.mkdir()
    write_views(load_folder(out), again)  # what report DIR does: the views of the folder
    assert (again / "report.html").read_bytes() == (out / "report.html").read_bytes()
    a, b = _content(out / "recording.rrd"), _content(again / "recording.rrd")
    assert a.keys() == b.keys() and len(a) > 10
    for ent in a:
        assert a[ent] == b[ent], ent


def test_views_of_a_force_with_holes_are_the_folders(polishing_log: KinematicLog,
                                                     tmp_path: Path) -> None:
    """A force with NaN holes and an inf, stored as float32: the views fit draws from its
    lean streams (the stored float32 arrays, only what the views draw widened) are the
    ones drawn from the folder read back (every column widened to float64)."""
    from dataclasses import replace

    from dsreplay.outputs import _kernels
    from dsreplay.outputs.folder import views_from_tables

    compiled = _kernels.KERNELS.compiled  # ahead of time: the lean arrays' layouts exported
    fr = _fit(polishing_log, *CASES["polishing"])
    wrench = fr.streams.wrench.copy()
    wrench[::37, 0] = np.nan
    wrench[500:520, 1] = np.nan
    wrench[777, 2] = np.inf
    wrench[900, 4] = np.nan
    fr = replace(fr, streams=replace(fr.streams, wrench=wrench, extras=dict(fr.streams.extras)))
    tables = stored_tables(fr)
    assert tables["streams"][0]["fx"].dtype == np.float32  # stored as float32, holes and all
    mem = views_from_tables(fr, {k: c for k, (c, _) in tables.items()}, tables["streams"][1])
    assert mem.streams.wrench.dtype == np.float32  # lean: as stored
    out = tmp_path / "fit"
    out.mkdir()
    t0 = time.perf_counter()
    write_results(fr, out, json_file=False)
    write_views(fr, out)
    finish_results(fr, out, t0)
    disk = load_folder(out)
    assert disk.streams.wrench.dtype == np.float64
    # lean: x and xdot as stored (float32 views, read-only, no copy), widened the folder's
    for k, block in (("x", mem.streams.position), ("xdot", mem.streams.velocity)):
        a, b = getattr(mem.streams, k), getattr(disk.streams, k)
        assert a.dtype == block.dtype and b.dtype == np.float64 and not a.flags.writeable, k
        assert block.dtype == np.float64 or np.shares_memory(a, block), k
        assert a.astype(np.float64).tobytes() == b.tobytes(), k
    assert mem.streams.xdot.dtype == np.float32  # (polishing's z is not float32-precise)
    a, b = mem.streams.force_norm, disk.streams.force_norm  # widened in chunks: the same bits
    assert a.dtype == b.dtype == np.float64 and a.tobytes() == b.tobytes()
    assert np.isnan(wrench[:, :3]).any() and fr.streams.n > 1  # the definition's NaN branch
    again = tmp_path / "again"
    again.mkdir()
    write_views(disk, again)
    assert (again / "report.html").read_bytes() == (out / "report.html").read_bytes()
    a, b = _content(out / "recording.rrd"), _content(again / "recording.rrd")
    assert a.keys() == b.keys()
    for ent in a:
        assert a[ent] == b[ent], ent
    assert _kernels.KERNELS.compiled == compiled  # no kernel fell back to numba's JIT


def test_results_values_are_the_json_read_back(fitted: tuple[FitResult, Path]) -> None:
    """results_values gives what results.json's text read back gives: a fit's results, and
    numpy values, NaN and inf, tuples and keys that are not strings."""
    import json

    from dsreplay.outputs.results import results_json, results_values

    fr, _ = fitted
    odd = {"a": (np.float32(0.1), np.int64(3), np.bool_(True), np.nan, -np.inf, -0.0),
           "b": {1: np.arange(3.0), 2.5: [np.float64(1e300), None, "s"]}, "c": np.eye(2)}
    for res in (fr.results, odd):
        got, want = results_values(res), json.loads(results_json(res))
        assert json.dumps(got) == json.dumps(want)
        assert got == want


def test_modes_read_back_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    """The updates' modes from their names: each name's index, any other value's str's
    index or 0, as ``index.get(str(m), 0)``."""
    from types import SimpleNamespace

    from dsreplay.outputs.folder import _replay

    task = SimpleNamespace(modes=[SimpleNamespace(name=n) for n in ("go", "None", "3")],
                           axes=("x",), parameters=None)
    names = np.array(["go", "3", np.str_("None"), None, 3, "gone", b"go", "go"], dtype=object)
    n = names.size
    cols = {"t": np.arange(n, dtype=float), "p": np.zeros(n), "e_x": np.zeros(n),
            "cost": np.zeros(n), "gate": np.zeros(n, dtype=bool), "mode": names}
    index = {m.name: i for i, m in enumerate(task.modes)}
    want = [index.get(str(m), 0) for m in names]
    monkeypatch.setattr("dsreplay.outputs.folder.coordinate_scale", lambda *_: np.ones(1))
    got = _replay(cols, {"param_names": ["p"], "theta0": [0.0]}, task,
                  SimpleNamespace())  # type: ignore[arg-type]
    assert got.mode.tolist() == want == [0, 2, 1, 1, 2, 0, 0, 0]


def test_the_hook_before_the_recording_runs_once_the_views_are_made(
        fitted: tuple[FitResult, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``write_views(before_recording=...)`` (``dsreplay fit``: the warm-up joined there) is
    called once, after the views' arrays and before rerun is used."""
    from dsreplay.outputs import html_report, rerun_rec

    fr, _ = fitted
    calls: list[str] = []
    real_desired, real_start = html_report.desired_velocity, rerun_rec.start_recording
    monkeypatch.setattr(html_report, "desired_velocity",
                        lambda *a: calls.append("views") or real_desired(*a))
    monkeypatch.setattr(rerun_rec, "start_recording",
                        lambda *a, **k: calls.append("recording") or real_start(*a, **k))
    t0 = time.perf_counter()
    write_results(fr, tmp_path, json_file=False)
    write_views(fr, tmp_path, before_recording=lambda: calls.append("hook"))
    finish_results(fr, tmp_path, t0)
    assert calls[:3] == ["views", "hook", "recording"] and calls.count("hook") == 1
    assert (tmp_path / "recording.rrd").stat().st_size > 0


def test_staged_views_let_the_fits_streams_go_and_draw_the_same(
        fitted: tuple[FitResult, Path], request: pytest.FixtureRequest, tmp_path: Path) -> None:
    """``dsreplay fit``'s order: the tables staged, the fit replaced by its staged views
    (``staged_views``), which the views and results.json are drawn from; the fit's own
    streams object is then free (its arrays too, but for the float64 columns the tables store
    as they are), and the folder is the one the fit itself gives."""
    import gc
    import weakref

    case = fitted[1].name.rstrip("0123456789")
    log = request.getfixturevalue(f"{case}_log")
    fr = _fit(log, *CASES[case])
    t0 = time.perf_counter()
    write_results(fr, tmp_path, json_file=False)
    src = staged_views(fr, tmp_path)
    assert src is not fr and src.results is fr.results
    assert src.streams is not fr.streams  # rounded as stored (float32 where precise)
    assert staged_views(src, tmp_path) is src  # staged once: its own source
    streams = weakref.ref(fr.streams)
    del fr
    gc.collect()
    assert streams() is None  # nothing holds the fit's float64 streams any more
    write_views(src, tmp_path)
    finish_results(src, tmp_path, t0)
    out = fitted[1]
    assert (tmp_path / "report.html").read_bytes() == (out / "report.html").read_bytes()
    a, b = _content(out / "recording.rrd"), _content(tmp_path / "recording.rrd")
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)
    for name in ("streams.parquet", "theta.parquet"):
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes()
