"""Comparison reports that compare (issue 11 item 6): a baseline run in sweeps, colours that
show the size of a difference, units on the axes, theta_final one column per parameter, and
results of different tasks in sections of their own."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from dsreplay.adaptation import Hyperparameters
from dsreplay.ds import make_task
from dsreplay.outputs.compare_report import _color, comparison_html, key_label
from dsreplay.outputs.sweep import run_sweep, write_sweep_outputs
from dsreplay.sim.kinematic import KinematicLog

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def swept(polishing_log: KinematicLog) -> pd.DataFrame:
    base = Hyperparameters(epsilon=1.0)
    return run_sweep(make_task("polishing"), polishing_log.streams, base,
                     {"adaptation.epsilon": [0.5, 2.0], "adaptation.window": [2.5, 5.0]},
                     workers=1, ground_truth=polishing_log.truth, baseline=True)


def test_sweep_has_a_baseline_row_with_the_base_hyperparameters(swept: pd.DataFrame) -> None:
    assert len(swept) == 5 and swept["source"].tolist()[-1] == "baseline"
    base = swept[swept["source"] == "baseline"].iloc[0]
    assert base["adaptation.epsilon"] == 1.0 and base["adaptation.window"] == 5.0
    assert base["status"] == "ok"


def test_sweep_files_theta_final_per_parameter_and_baseline_colours(swept: pd.DataFrame,
                                                                    tmp_path: Path) -> None:
    paths = write_sweep_outputs(swept, tmp_path)
    csv = pd.read_csv(paths["csv"])
    back = pd.read_parquet(paths["parquet"])
    names = ["cx", "cy", "a", "b", "phi"]
    for frame in (csv, back):
        assert "theta_final" not in frame
        assert [c for c in frame.columns if c.startswith("theta_final.")] == [
            f"theta_final.{n}" for n in names]
    assert csv["theta_final.cx"].tolist() == pytest.approx(
        [v[0] for v in swept["theta_final"]], rel=1e-9)
    import pyarrow.parquet as pq

    units = json.loads(pq.read_schema(paths["parquet"]).metadata[b"dsreplay.units"])
    assert units["adaptation.window"] == "s" and units["convergence_time"] == "s"
    html = paths["html"].read_text()
    assert "relative to the baseline run" in html and "<b>baseline</b>" in html
    assert "adaptation.window [s]" in html and "adaptation.epsilon [1]" in html


def test_colour_scale_shows_the_size_of_a_difference() -> None:
    def rgb(c: str) -> tuple[int, ...]:
        return tuple(int(v) for v in re.findall(r"\d+", c))

    same, tiny, big = (rgb(_color(v, 1.0, lower_better=True)) for v in (1.0, 1.01, 10.0))
    assert same == (255, 255, 255)
    assert min(tiny) > 245  # 1 % worse: nearly white (a min-max scale made it full red)
    assert big == (220, 60, 50)  # 10x worse: full red
    assert rgb(_color(0.1, 1.0, lower_better=True)) == (60, 170, 90)  # 10x better: green
    assert key_label("adaptation.force_threshold") == "adaptation.force_threshold [N]"


def test_results_of_different_tasks_are_compared_only_within_a_task() -> None:
    def load(name: str) -> dict[str, object]:
        # the keys of results.json the comparison reads (real ones: the test below)
        return {"task": {"kind": name, "axes": ["x", "y"],
                         "params": {"p": {"min": 0.0, "max": 1.0, "init": 0.5, "adapt": True}}},
                "param_names": ["p"], "theta_final": [0.25],
                "segments": [{"t_start": 1.0, "t_end": 2.0, "theta_star": [0.3],
                              "theta_star_ci": [0.05], "converged": True,
                              "pe": {"rank": 1, "size": 1}}],
                "input": {"path": f"{name}.mcap"}}

    one = comparison_html([load("polishing"), load("polishing")], ["a", "b"])
    assert "different tasks" not in one and one.count("<h3>Segment 1</h3>") == 1
    two = comparison_html([load("polishing"), load("pickplace")], ["a", "b"])
    assert "2 different tasks" in two
    assert "Task polishing on x, y: 1 run(s)" in two and "Task pickplace on x, y: 1 run(s)" in two
    assert two.count("<h3>Segment 1</h3>") == 2  # one section per task, never side by side
    assert "0.3 &plusmn; 0.05" in two


def test_report_of_two_real_results(tmp_path: Path) -> None:
    import subprocess
    import sys

    out = tmp_path / "fleet"
    r = subprocess.run([sys.executable, "-m", "dsreplay", "fit",
                        str(ROOT / "datasets" / "polishing.mcap"),
                        str(ROOT / "datasets" / "pickplace.mcap"), "--out", str(out),
                        "--no-report", "-q"], cwd=ROOT, capture_output=True, text=True,
                       timeout=600, check=False)
    assert r.returncode == 0, r.stderr
    page = (out / "compare.html").read_text()
    assert "2 different tasks" in page
    res = json.loads((out / "polishing" / "results.json").read_text())
    ci = res["segments"][0]["theta_star_ci"][0]
    assert f"&plusmn; {ci:.2g}" in page
