"""The command line, end to end: real logs in, exit codes, messages, files out."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dsreplay.adaptation import Hyperparameters
from dsreplay.ds import make_task
from dsreplay.sim.kinematic import KinematicLog
from dsreplay.sim.logfile import write_streams_log

ROOT = Path(__file__).resolve().parent.parent


def run(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "dsreplay", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600, check=False)


@pytest.fixture(scope="module")
def polishing_mcap(polishing_log: KinematicLog, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("logs") / "polish.mcap"
    write_streams_log(path, make_task("polishing"), Hyperparameters(epsilon=1.0),
                      polishing_log.streams, polishing_log.truth)
    return path


def test_fit_needs_no_config_and_is_deterministic(polishing_mcap: Path, tmp_path: Path) -> None:
    a = run("fit", str(polishing_mcap), "--out", str(tmp_path / "a"), "--no-report")
    assert a.returncode == 0, a.stderr
    assert "1 interaction segment(s)" in a.stdout and "converged" in a.stdout
    b = run("fit", str(polishing_mcap), "--out", str(tmp_path / "b"), "--no-report", "-q")
    assert b.returncode == 0 and b.stdout == ""
    ra = json.loads((tmp_path / "a" / "results.json").read_text())
    rb = json.loads((tmp_path / "b" / "results.json").read_text())
    assert ra["input"]["format"] == "mcap" and len(ra["input"]["sha256"]) == 64
    assert ra["hyperparameters"]["epsilon"] == 1.0  # from the log's embedded config
    seg = ra["segments"][0]
    assert seg["error_vs_truth"]["theta_star"]["centre"] < 0.01
    assert ra["replay"]["robot_theta"] == "logged"
    for r in (ra, rb):
        r.pop("timing_s")
        r["provenance"].pop("command")
    assert ra == rb


def test_fit_set_override_and_bad_key(polishing_mcap: Path, tmp_path: Path) -> None:
    ok = run("fit", str(polishing_mcap), "--out", str(tmp_path / "o"), "--no-report", "-q",
             "--set", "adaptation.epsilon=0.5")
    assert ok.returncode == 0, ok.stderr
    res = json.loads((tmp_path / "o" / "results.json").read_text())
    assert res["hyperparameters"]["epsilon"] == 0.5
    bad = run("fit", str(polishing_mcap), "--out", str(tmp_path / "o"), "--set",
              "adaptation.epsilonn=0.5")
    assert bad.returncode == 2
    assert "adaptation.epsilonn" in bad.stderr and "Traceback" not in bad.stderr
    neg = run("fit", str(polishing_mcap), "--set", "adaptation.samples=0")
    assert neg.returncode == 2 and "adaptation.samples" in neg.stderr


def test_fit_bad_inputs_exit_2_without_traceback(tmp_path: Path) -> None:
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not a log at all" * 10)
    for path in (empty, junk, tmp_path / "missing.mcap"):
        r = run("fit", str(path), "--out", str(tmp_path / "x"))
        assert r.returncode == 2, (path, r.stderr)
        assert r.stderr.startswith("dsreplay: error:") and "Traceback" not in r.stderr
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[adaptation\nepsilon = 1")
    r = run("fit", str(empty), "--config", str(cfg))
    assert r.returncode == 2 and "not valid TOML" in r.stderr


def test_ambiguous_wrench_topics_list_candidates(polishing_log: KinematicLog,
                                                 tmp_path: Path) -> None:
    from dsreplay.writers import TopicData, write_log

    s = polishing_log.streams
    t = s.t + 100.0
    path = tmp_path / "two_wrenches.bag"
    write_log(path, [
        TopicData("/ee_pose", "geometry_msgs/msg/PoseStamped", t, {"position": s.position}),
        TopicData("/netft_data", "geometry_msgs/msg/WrenchStamped", t,
                  {"force": s.wrench[:, :3]}),
        TopicData("/forcetorque", "geometry_msgs/msg/WrenchStamped", t,
                  {"force": s.wrench[:, :3]}),
    ], format="ros1")
    r = run("fit", str(path), "--out", str(tmp_path / "o"), "--no-report")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "/netft_data" in r.stderr and "/forcetorque" in r.stderr
    assert "--wrench-topic" in r.stderr
    ok = run("fit", str(path), "--out", str(tmp_path / "o"), "--no-report", "-q",
             "--wrench-topic", "/netft_data", "--set", "adaptation.epsilon=1.0")
    assert ok.returncode == 0, ok.stderr
    res = json.loads((tmp_path / "o" / "results.json").read_text())
    assert res["input"]["streams"]["wrench"]["topic"] == "/netft_data"
    assert res["velocity"]["source"] != "measured"  # no twist: estimated from the pose
    assert len(res["segments"]) == 1


def test_inspect_lists_topics_and_choice(polishing_mcap: Path) -> None:
    r = run("inspect", str(polishing_mcap))
    assert r.returncode == 0, r.stderr
    assert "/lwr/ee_pose" in r.stdout and "geometry_msgs/msg/PoseStamped" in r.stdout
    j = run("inspect", str(polishing_mcap), "--json")
    info = json.loads(j.stdout)
    assert info["streams"]["pose"]["topic"] == "/lwr/ee_pose"
    assert "pose    <- /lwr/ee_pose" in r.stdout


def test_simulate_kinematic_round_trip(tmp_path: Path) -> None:
    log = tmp_path / "sim.bag"
    r = run("simulate", "--engine", "kinematic", "--task", "polishing", "--duration", "40",
            "--interactions", "3-37", "--intent", "cx=-0.46,cy=0.06", "--format", "ros1",
            "--out", str(log), "-q")
    assert r.returncode == 0, r.stderr
    f = run("fit", str(log), "--out", str(tmp_path / "o"), "--no-report", "-q")
    assert f.returncode == 0, f.stderr
    res = json.loads((tmp_path / "o" / "results.json").read_text())
    assert res["input"]["format"] == "ros1"
    assert res["ground_truth"]["segments"][0]["theta_star"][:2] == [-0.46, 0.06]
    assert res["segments"][0]["error_vs_truth"]["theta_star"]["centre"] < 0.01
    bad = run("simulate", "--engine", "kinematic", "--interactions", "30-10", "--out",
              str(tmp_path / "x.mcap"))
    assert bad.returncode == 2 and "--interactions" in bad.stderr


def test_sweep_report_and_view(polishing_mcap: Path, tmp_path: Path) -> None:
    import pandas as pd

    out = tmp_path / "sweep"
    r = run("sweep", str(polishing_mcap), "--grid", "adaptation.epsilon=0.5,1.0",
            "--grid", "adaptation.samples=1,10", "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    df = pd.read_parquet(out / "sweep.parquet")
    assert len(df) == 5 and set(df["status"]) == {"ok"}
    assert df["source"].tolist()[-1] == "baseline"  # the log's own hyper-parameters
    df = df[df["source"] == "grid"]
    assert sorted(df["adaptation.epsilon"].unique()) == [0.5, 1.0]
    assert (out / "sweep.csv").exists() and (out / "compare.html").stat().st_size > 1000
    # epsilon = 1 (what the robot used) ends closer to the truth than 0.5 with K = 10
    e = df.set_index(["adaptation.epsilon", "adaptation.samples"])["final_error"]
    assert e[(1.0, 10)] < e[(0.5, 10)]
    none = run("sweep", str(polishing_mcap), "--out", str(out))
    assert none.returncode == 2 and "nothing to sweep" in none.stderr
    a, b = tmp_path / "a", tmp_path / "b"
    for d, eps in ((a, "1.0"), (b, "0.5")):
        f = run("fit", str(polishing_mcap), "--out", str(d), "--no-report", "-q", "--set",
                f"adaptation.epsilon={eps}")
        assert f.returncode == 0, f.stderr
    cmp = run("report", str(a), str(b), "--out", str(tmp_path / "cmp.html"), "-q")
    assert cmp.returncode == 0, cmp.stderr
    assert (tmp_path / "cmp.html").stat().st_size > 1000
    again = run("report", str(a), "-q")
    assert again.returncode == 0, again.stderr
    assert (a / "report.html").exists() and (a / "recording.rrd").exists()
    missing = run("report", str(out))
    assert missing.returncode == 2 and "results.json" in missing.stderr
    view = run("view", str(b))
    assert view.returncode == 2 and "no recording" in view.stderr
