"""CSV tables: rows whose time is unusable are dropped, and counted in a warning."""

from __future__ import annotations

from pathlib import Path

from dsreplay.readers import open_log


def test_rows_with_a_bad_time_are_counted(tmp_path: Path) -> None:
    path = tmp_path / "bad.csv"
    rows = ["t,x,y,z,fx,fy,fz"] + [f"{0.01 * i:.2f},{i},0,0,0,0,0" for i in range(8)]
    rows[3] = "abc,2,0,0,0,0,0"  # file line 4
    rows[6] = ",5,0,0,0,0,0"  # file line 7
    path.write_text("\n".join(rows) + "\n")
    with open_log(path) as log:
        warnings = list(log.warnings)
    assert any("2 of 8 rows have no usable time 't'" in w and "lines 4, 7" in w
               for w in warnings), warnings
