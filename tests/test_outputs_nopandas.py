"""The outputs without pandas (:func:`dsreplay.outputs.results.arrow_without_pandas`): pyarrow
told so before its first conversion writes the same files, imports no pandas, and still
gives pandas to what asks pyarrow for it."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import pytest
from test_rerun import _nan_free

from dsreplay.adaptation import Hyperparameters
from dsreplay.fitting.config import resolve
from dsreplay.fitting.pipeline import fit_streams
from dsreplay.sim.kinematic import KinematicLog

pytest.importorskip("rerun")

_WRITE = """
import pickle, sys, time
from pathlib import Path
if {told}:
    from dsreplay.outputs.results import arrow_without_pandas
    assert arrow_without_pandas()
from dsreplay.outputs import results as res
fr = pickle.loads(Path({data!r}).read_bytes())
out = Path({out!r})
t0 = time.perf_counter()
res.write_results(fr, out, json_file=False)
res.write_views(fr, out)
res.finish_results(fr, out, t0)
print("pandas" in sys.modules)
"""


def _write(data: Path, out: Path, told: bool) -> str:
    out.mkdir()
    code = _WRITE.format(told=told, data=str(data), out=str(out))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout.strip()


def test_outputs_without_pandas_are_the_same_files(polishing_log: KinematicLog,
                                                   tmp_path: Path) -> None:
    """A fresh process told before its outputs imports no pandas and writes the Parquet
    files and the page byte for byte, and the recording chunk for chunk, as one that
    imports pandas (pyarrow's default)."""
    from rerun.chunk import RrdReader

    cfg = resolve([{"task": {"kind": "polishing"},
                    "adaptation": Hyperparameters(epsilon=1.0).as_dict()}])
    fr = fit_streams(polishing_log.streams, cfg, load_info={
        "path": "sim.mcap", "format": "mcap", "sha256": "ab" * 32}, truth=polishing_log.truth,
        command=["dsreplay", "fit", "sim.mcap"])
    data = tmp_path / "fit.pkl"
    data.write_bytes(pickle.dumps(fr))
    assert _write(data, tmp_path / "told", True) == "False"  # no pandas
    assert _write(data, tmp_path / "default", False) == "True"  # pyarrow imported it
    for name in ("streams.parquet", "theta.parquet", "report.html"):
        assert (tmp_path / "told" / name).read_bytes() == (
            tmp_path / "default" / name).read_bytes(), name

    def chunks(path: Path) -> list[tuple[str, bool, list[object]]]:
        out = []
        for ch in RrdReader(path).store().stream():
            rb = ch.to_record_batch()
            keep = [n for n in rb.schema.names if "RowId" not in n
                    and n not in ("RecordingInfo:start_time", "log_time")]  # rerun's clock
            out.append((ch.entity_path, ch.is_static,
                        [_nan_free(rb.column(n).to_pylist()) for n in keep]))
        return out

    told, default = (chunks(tmp_path / d / "recording.rrd") for d in ("told", "default"))
    assert len(told) > 20
    assert told == default


def test_pandas_still_there_for_what_asks_for_it() -> None:
    """After the call, Table.from_pandas and to_pandas import pandas and work as usual (a
    categorical column stays a dictionary), and a later call says pandas is imported."""
    code = (
        "import sys\n"
        "from dsreplay.outputs.results import arrow_without_pandas\n"
        "assert arrow_without_pandas()\n"
        "import numpy as np, pyarrow as pa, rerun\n"
        "pa.array(np.zeros(3)); pa.array(['a', 'b']); rerun.SeriesLines(names=['a'])\n"
        "assert 'pandas' not in sys.modules\n"
        "import pandas as pd\n"
        "t = pa.Table.from_pandas(pd.DataFrame({'c': pd.Categorical(['x', 'y', 'x'])}))\n"
        "assert str(t.schema.field('c').type).startswith('dictionary'), t.schema\n"
        "assert list(t.to_pandas()['c']) == ['x', 'y', 'x']\n"
        "assert str(pa.array(pd.Series(pd.Categorical(['x']))).type).startswith('dict')\n"
        "assert arrow_without_pandas() is False\n"
        "print('ok')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, check=False)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stdout + r.stderr
