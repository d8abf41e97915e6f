"""The rerun recording: written atomically, read back with rerun's own RRD reader."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dsreplay.adaptation import Hyperparameters
from dsreplay.fitting.config import resolve
from dsreplay.fitting.pipeline import FitResult, fit_streams
from dsreplay.sim.kinematic import KinematicLog

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from dsreplay.outputs.html_report import desired_velocity  # noqa: E402
from dsreplay.outputs.rerun_rec import write_recording  # noqa: E402


def _fit(log: KinematicLog, hyper: Hyperparameters, task: str) -> FitResult:
    """The lead's fit pipeline (velocity filter, replay, analysis, results dict)."""
    cfg = resolve([{"task": {"kind": task}, "adaptation": hyper.as_dict()}])
    info = {"path": "sim.mcap", "format": "mcap", "sha256": "ab" * 32}
    return fit_streams(log.streams, cfg, load_info=info,
                       truth=log.truth, command=["dsreplay", "fit", "sim.mcap"])


@pytest.fixture(scope="module")
def polishing_fit(polishing_log: KinematicLog) -> FitResult:
    return _fit(polishing_log, Hyperparameters(epsilon=1.0), "polishing")


@pytest.fixture(scope="module")
def pickplace_fit(pickplace_log: KinematicLog) -> FitResult:
    return _fit(pickplace_log, Hyperparameters(epsilon=5.0, samples=1, window=0.0),
                "pickplace")


def _read(path: Path) -> tuple[dict[str, int], dict[str, list[Any]]]:
    """Temporal row counts per entity and the record batches of each entity."""
    rows: dict[str, int] = defaultdict(int)
    batches: dict[str, list[Any]] = defaultdict(list)
    for ch in RrdReader(path).stream():
        batches[ch.entity_path].append(ch.to_record_batch())
        if not ch.is_static:
            rows[ch.entity_path] += ch.num_rows
    return dict(rows), dict(batches)


def _write(fr: FitResult, out: Path) -> Path:
    return write_recording(fr.task, fr.streams, fr.replay, fr.analysis, fr.results, out)


def test_polishing_recording_entities_and_rows(polishing_fit: FitResult, tmp_path: Path) -> None:
    fr = polishing_fit
    path = _write(fr, tmp_path)
    assert path == tmp_path / "recording.rrd" and path.stat().st_size > 0
    assert [p.name for p in tmp_path.iterdir()] == ["recording.rrd"]  # no temp file left
    rows, batches = _read(path)
    n, U = fr.streams.n, fr.replay.t.size
    k = 10  # 500 Hz: per-sample series as a 20 ms min/max envelope, two rows per bucket
    for ent in ("signals/position", "signals/velocity/x", "signals/velocity/y",
                "signals/force"):
        assert rows["/" + ent] == 2 * (n // k) + n % k, ent
    for ent in ("adaptation/gate", "adaptation/error", "adaptation/cost",
                "adaptation/theta_normalized", "pe/eigenvalues", "pe/rank",
                *(f"adaptation/theta/{p}" for p in fr.task.param_names)):
        assert rows["/" + ent] == U, ent
    snaps = 1 + len(fr.analysis.segments)
    assert len(fr.analysis.segments) == 1
    for ent in ("plane/ds/field", "plane/ds/limit_cycle", "plane/ds/interaction",
                "plane/ds/theta_star", "plane/ds/truth"):
        assert rows["/" + ent] == snaps, ent
    assert rows["/plane/robot"] > 100
    assert "/plane/trajectory" in batches and "/summary" in batches
    assert rows["/events"] == 2 * len(fr.analysis.segments)
    assert RrdReader(path).blueprints(), "the default blueprint is stored"
    assert not any(e.startswith("/space") for e in rows)  # 2-D task: no 3-D view


def test_recorded_values_match(polishing_fit: FitResult, tmp_path: Path) -> None:
    fr = polishing_fit
    path = _write(fr, tmp_path / "rec.rrd")
    assert path == tmp_path / "rec.rrd"
    _, batches = _read(path)
    temporal = [b for b in batches["/signals/velocity/x"] if "time" in b.schema.names]
    t_ns = np.concatenate([b.column("time").cast("int64").to_numpy() for b in temporal])
    vals = [v for b in temporal for v in b.column("Scalars:scalars").to_pylist()]
    ts = fr.streams.t - fr.streams.t[0]
    arr = np.array(vals)
    n, k = fr.streams.n, 10
    nb = n // k
    assert arr.shape == (2 * nb + n % k, 3)  # real, desired, raw
    # the envelope: per 10-sample bucket its first and last time, its min and max in order
    tb = ts[: nb * k].reshape(nb, k)
    assert np.allclose(t_ns[: 2 * nb:2] * 1e-9, tb[:, 0], atol=1e-9)
    assert np.allclose(t_ns[1: 2 * nb:2] * 1e-9, tb[:, -1], atol=1e-9)
    assert np.allclose(t_ns[2 * nb:] * 1e-9, ts[nb * k:], atol=1e-9)
    for j, ref in enumerate((fr.streams.xdot[:, 0],
                             desired_velocity(fr.task, fr.streams, fr.replay)[:, 0])):
        b = ref[: nb * k].reshape(nb, k)
        pair = arr[: 2 * nb, j].reshape(nb, 2)
        np.testing.assert_array_equal(pair.min(axis=1), b.min(axis=1))
        np.testing.assert_array_equal(pair.max(axis=1), b.max(axis=1))
        min_first = b.argmin(axis=1) <= b.argmax(axis=1)
        np.testing.assert_array_equal(pair[:, 0] == b.min(axis=1), min_first | (
            b.min(axis=1) == b.max(axis=1)))
        np.testing.assert_array_equal(arr[2 * nb:, j], ref[nb * k:])
    # the field at the segment's end is f(grid; Theta_end), scaled
    field = [b for b in batches["/plane/ds/field"] if "time" in b.schema.names]
    vec = np.array(field[0].column("Arrows2D:vectors").to_pylist()[-1])
    org = np.array(field[0].column("Arrows2D:origins").to_pylist()[-1])
    f = fr.task.velocity(org, fr.analysis.segments[-1].theta_end, 0)
    ratio = np.linalg.norm(vec, axis=1) / np.maximum(np.linalg.norm(f, axis=1), 1e-12)
    assert np.allclose(ratio[np.linalg.norm(f, axis=1) > 1e-6], ratio.max(), rtol=1e-4)


def test_events_mark_each_interaction(pickplace_fit: FitResult, tmp_path: Path) -> None:
    """``events``: per segment a row at its start and one at its end (its verdict), INFO."""
    fr = pickplace_fit
    _, batches = _read(_write(fr, tmp_path))
    temporal = [b for b in batches["/events"] if "time" in b.schema.names]
    t = np.concatenate([b.column("time").cast("int64").to_numpy() for b in temporal]) * 1e-9
    text = [v for b in temporal for v in b.column("TextLog:text").to_pylist()]
    level = [v for b in temporal for v in b.column("TextLog:level").to_pylist()]
    segs = fr.analysis.segments
    want_t = [x for s in segs for x in (s.segment.t_start, s.segment.t_end)]
    np.testing.assert_allclose(t, want_t, atol=1e-9)
    assert text[0::2] == [[f"interaction {k + 1} starts"] for k in range(len(segs))]
    assert text[1::2] == [[f"interaction {k + 1} ends: converged={s.convergence.converged}, "
                           f"PE rank {s.pe.rank}/{s.pe.size}"] for k, s in enumerate(segs)]
    assert level == [["INFO"]] * (2 * len(segs))


def test_pickplace_recording_has_targets_and_3d(pickplace_fit: FitResult,
                                                tmp_path: Path) -> None:
    fr = pickplace_fit
    path = _write(fr, tmp_path)
    rows, batches = _read(path)
    snaps = 1 + len(fr.analysis.segments)
    assert len(fr.analysis.segments) >= 2
    for ent in ("plane/ds/field", "plane/ds/targets", "space/ds/field", "space/ds/targets",
                "plane/ds/star_targets", "plane/ds/truth_targets"):
        assert rows["/" + ent] == snaps, ent
    n = fr.streams.n
    assert rows["/signals/velocity/z"] == 2 * (n // 10) + n % 10  # the 500 Hz envelope
    assert rows["/space/robot"] == rows["/plane/robot"]
    targets = [b for b in batches["/space/ds/targets"] if "time" in b.schema.names]
    last = np.array(targets[0].column("Points3D:positions").to_pylist()[-1])
    np.testing.assert_allclose(last, fr.analysis.segments[-1].theta_end.reshape(3, 3))


def test_existing_file_is_replaced_atomically(polishing_fit: FitResult, tmp_path: Path) -> None:
    target = tmp_path / "recording.rrd"
    target.write_bytes(b"old")
    _write(polishing_fit, tmp_path)
    assert target.read_bytes()[:3] != b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["recording.rrd"]


def _content(path: Path) -> list[tuple[str, bool, list[str], Any]]:
    """Every chunk's entity, static flag, columns and values, in the order of the file; row
    ids, log_time and the stream's start time left out (rerun draws them from the clock)."""
    out = []
    for ch in RrdReader(path).stream():
        rb = ch.to_record_batch()
        keep = [n for n in rb.schema.names if "RowId" not in n
                and n not in ("RecordingInfo:start_time", "log_time")]  # rerun's clock
        out.append((ch.entity_path, ch.is_static, keep,
                    [_nan_free(rb.column(n).to_pylist()) for n in keep]))
    return out


def _nan_free(v: Any) -> Any:
    """``v`` with NaN as a string (NaN != NaN: a log10 of a zero eigenvalue would fail any
    comparison)."""
    if isinstance(v, list):
        return [_nan_free(x) for x in v]
    return "NaN" if isinstance(v, float) and math.isnan(v) else v


def test_pipe_sink_writes_the_stream_sinks_recording(polishing_fit: FitResult,
                                                     tmp_path: Path) -> None:
    """rerun's file sink into a pipe (the fast path) gives the recording the in-memory
    binary stream gives (the reference): the same chunks, columns and values, a footer, the
    blueprint."""
    import warnings

    from dsreplay.outputs import rerun_rec

    fr = polishing_fit
    args = (fr.task, fr.streams, fr.replay, fr.analysis, fr.results)
    assert rerun_rec._pipe_available()
    ref = write_recording(*args, tmp_path / "stream.rrd", sink="stream")
    fast = write_recording(*args, tmp_path / "pipe.rrd", sink="pipe")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a file without its footer warns
        a, b = _content(ref), _content(fast)
        assert RrdReader(fast).blueprints()
    assert [c[:3] for c in a] == [c[:3] for c in b]
    assert a == b
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe.rrd", "stream.rrd"]


def test_arrow_columns_give_reruns_own_columns(polishing_fit: FitResult, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """The time and scalar columns built once per clock (the fast path) give the recording
    rerun's own ``TimeColumn`` and ``Scalars.columns`` give (the reference), chunk for chunk,
    over several chunks per entity."""
    from dsreplay.outputs import rerun_rec

    fr = polishing_fit
    args = (fr.task, fr.streams, fr.replay, fr.analysis, fr.results)
    monkeypatch.setattr(rerun_rec, "CHUNK_ROWS", 997)  # several chunks, a partial last one
    monkeypatch.setattr(rerun_rec, "COLUMNS", "rerun")
    ref = write_recording(*args, tmp_path / "rerun.rrd")
    monkeypatch.setattr(rerun_rec, "COLUMNS", "arrow")
    fast = write_recording(*args, tmp_path / "arrow.rrd")
    a, b = _content(ref), _content(fast)
    assert sum(1 for c in a if c[0] == "/signals/force" and not c[1]) > 2
    assert a == b


def test_force_with_nan_and_inf_is_drawn_as_the_gate_counts_it(polishing_fit: FitResult,
                                                               tmp_path: Path) -> None:
    """A force with NaN holes and an inf: the recorded F_x, F_y, F_z are the envelope of the
    force with NaN as 0 and inf as the largest float (numpy's nan_to_num), |F_ext| that of
    Streams.force_norm; per 10-sample bucket the recorded pair holds the bucket's min and max."""
    from dataclasses import replace

    fr = polishing_fit
    s = fr.streams
    wrench = s.wrench.copy()
    wrench[::37, 0] = np.nan
    wrench[500:520, 1] = np.nan  # whole buckets
    wrench[777, 2] = np.inf
    streams = replace(s, wrench=wrench, extras=dict(s.extras))
    path = write_recording(fr.task, streams, fr.replay, fr.analysis, fr.results,
                           tmp_path / "nan.rrd")
    _, batches = _read(path)
    temporal = [b for b in batches["/signals/force"] if "time" in b.schema.names]
    arr = np.array([v for b in temporal for v in b.column("Scalars:scalars").to_pylist()])
    n, k = s.n, 10
    nb = n // k
    ref = np.column_stack([streams.force_norm, np.nan_to_num(wrench[:, :3])])
    assert arr.shape == (2 * nb + n % k, 4)
    b = ref[: nb * k].reshape(nb, k, 4)
    pair = arr[: 2 * nb].reshape(nb, 2, 4)
    np.testing.assert_array_equal(pair.min(axis=1), b.min(axis=1))
    np.testing.assert_array_equal(pair.max(axis=1), b.max(axis=1))
    np.testing.assert_array_equal(arr[2 * nb:], ref[nb * k:])
    assert np.isfinite(arr[:, 1:]).all() and arr[:, 3].max() == np.finfo(np.float64).max


def test_pipe_sink_full_disk_is_an_oserror(polishing_fit: FitResult, tmp_path: Path) -> None:
    """A file that cannot grow (RLIMIT_FSIZE, as a full disk) is an OSError of the call, the
    old file stays, no temporary is left, and rerun neither hangs nor writes to stderr."""
    import pickle
    import subprocess
    import sys

    fr = polishing_fit
    data = tmp_path / "fit.pkl"
    data.write_bytes(pickle.dumps((fr.task, fr.streams, fr.replay, fr.analysis, fr.results)))
    out = tmp_path / "out"
    out.mkdir()
    (out / "recording.rrd").write_bytes(b"old")
    code = (
        "import pickle, resource, signal, sys\n"
        "from pathlib import Path\n"
        "import rerun\n"
        "from dsreplay.outputs.rerun_rec import write_recording\n"
        f"args = pickle.loads(Path({str(data)!r}).read_bytes())\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "try:\n"
        f"    write_recording(*args, Path({str(out)!r}), sink='pipe')\n"
        "except OSError as err:\n"
        "    print('OSError', err.errno)\n"
        "    sys.exit(0)\n"
        "sys.exit(3)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("OSError 27"), r.stdout
    assert r.stderr == "", r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["recording.rrd"]
    assert (out / "recording.rrd").read_bytes() == b"old"


def test_pipe_sink_error_while_sending_leaves_the_old_file(polishing_fit: FitResult,
                                                           tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    """An error while the rows are sent is raised as it is; the pipe's copy ends (no hang),
    no temporary is left and the old recording stays."""
    from dsreplay.outputs import rerun_rec

    def broken(*_: Any) -> None:
        raise ValueError("a snapshot cannot be drawn")

    monkeypatch.setattr(rerun_rec, "_send_snapshots", broken)
    fr = polishing_fit
    (tmp_path / "recording.rrd").write_bytes(b"old")
    with pytest.raises(ValueError, match="snapshot"):
        write_recording(fr.task, fr.streams, fr.replay, fr.analysis, fr.results, tmp_path,
                        sink="pipe")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["recording.rrd"]
    assert (tmp_path / "recording.rrd").read_bytes() == b"old"


@pytest.mark.parametrize("splice", [True, False])
def test_pipe_copy_moves_every_byte(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                    splice: bool) -> None:
    """The pipe's copy to the file, by ``os.splice`` (the fast path) or read and written
    (the reference), gives the file every byte a writer put into the pipe, in order."""
    import os
    import threading

    from dsreplay.outputs import rerun_rec

    monkeypatch.setattr(rerun_rec, "SPLICE", splice)
    data = np.random.default_rng(0).integers(0, 256, (3 << 20) + 12345, np.uint8).tobytes()
    copy = rerun_rec._PipeCopy(tmp_path / "out.rrd")
    fd = os.open(copy.path, os.O_WRONLY)  # the write end opened by path, as rerun's sink does
    copy.close_write()

    def writer() -> None:
        with os.fdopen(fd, "wb") as f:
            for a in range(0, len(data), 100_000):  # many writes, a partial last one
                f.write(data[a:a + 100_000])

    thread = threading.Thread(target=writer)
    thread.start()
    copy.wait()
    thread.join()
    assert (tmp_path / "out.rrd").read_bytes() == data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.rrd"]


def test_splice_refused_by_the_file_moves_nothing(tmp_path: Path) -> None:
    """A file that takes no splice (opened to append: Linux refuses it with EINVAL) leaves
    the pipe as it was, for the read-and-write copy."""
    import os

    from dsreplay.outputs import rerun_rec

    r, w = os.pipe()
    os.write(w, b"rrd bytes")
    os.close(w)
    fd = os.open(tmp_path / "append", os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    copy = object.__new__(rerun_rec._PipeCopy)
    copy.read_fd = r
    try:
        assert copy._splice(fd) is False
        assert os.read(r, 100) == b"rrd bytes"
    finally:
        os.close(fd)
        os.close(r)
