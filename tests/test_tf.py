"""tf trees: the pose composed through /tf and /tf_static, a biased wrench in the sensor frame.

The logs are written by rosbags (ROS 1 and ROS 2) from the bundled polishing sample by
datasets/tf/make_tf_log.py: its base-frame pose and force re-expressed as a robot would record
them -- the tool pose only in tf (a moving chain base_link -> link1 -> ... -> link7, static
link7 -> tool0 -> ft_sensor, a second tree odom -> base_footprint), the force in ft_sensor
axes with a bias. The truth is composed with plain 4x4 matrix products (the script's and the
test's own algebra: no scipy, nothing from dsreplay.streams).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from dsreplay.cli.main import app
from dsreplay.errors import DataError
from dsreplay.readers import open_log
from dsreplay.streams.load import inspect_log, load_streams
from dsreplay.streams.select import StreamConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "datasets" / "tf"))
from make_tf_log import BIAS, LINKS, quat_to_matrix, read_source, write_tf_log

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "datasets" / "polishing.mcap"
STEP = 2  # keep every 2nd sample of the 250 Hz sample (125 Hz)


def sample() -> dict[str, Any]:
    """The bundled sample, its force without its own quiet-period offset (the simulated
    sensor's bias), so that "bias-free" has one meaning."""
    d = read_source(SAMPLE, STEP)
    truth = json.loads(d["meta"]["dsreplay.ground_truth"]["json"])
    rel = (d["wrench_t"] - d["wrench_t"][0]) / 1e9
    quiet = np.ones(rel.shape[0], dtype=bool)
    for seg in truth["segments"]:
        quiet &= (rel < seg["t_start"] - 1.0) | (rel > seg["t_end"] + 1.0)
    d["wrench"] = d["wrench"] - np.median(d["wrench"][quiet], axis=0)
    return d


@pytest.fixture(scope="module", params=["ros2", "ros1"])
def tf_log(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
           ) -> tuple[Path, dict[str, Any]]:
    d = tmp_path_factory.mktemp(f"tf-{request.param}")
    path = d / ("log.bag" if request.param == "ros1" else "log")
    truth = write_tf_log(path, sample(), request.param)
    return path, truth


# -- tests ----------------------------------------------------------------------------------
def test_chain_matches_own_matrix_product(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, truth = tf_log
    # the truth two ways: the pose the tree was built to hold, and the product of its links
    T = truth["T"]
    prod = np.tile(np.eye(4), (truth["t_ns"].shape[0], 1, 1))
    for name in [*LINKS, "tool0"]:
        prod = prod @ T[name]
    np.testing.assert_allclose(prod, truth["tool"], atol=1e-9)
    s, rep = load_streams(path, StreamConfig(pose_frame="tool0", base_frame="base_link",
                                             wrench="/ft", wrench_bias="auto"))
    k = np.searchsorted(truth["t_ns"], np.round((s.t + s.t0) * 1e9).astype(np.int64))
    np.testing.assert_allclose(s.position, truth["tool"][k, :3, 3], atol=1e-9)
    assert s.orientation is not None
    np.testing.assert_allclose(quat_to_matrix(s.orientation), truth["tool"][k, :3, :3],
                               atol=1e-9)
    # base-frame, bias-free force and torque
    np.testing.assert_allclose(s.wrench[:, :3], truth["force"][k], atol=0.05)
    np.testing.assert_allclose(s.wrench[:, 3:], truth["torque"][k], atol=0.01)
    w = s.info["wrench"]
    assert w["rotated"] and w["frame_logged"] == "ft_sensor" and w["frame"] == "base_link"
    np.testing.assert_allclose(w["bias"][:3], BIAS, atol=0.05)
    assert any("rotated from 'ft_sensor'" in x for x in rep.notes)
    assert any("bias" in x and "auto" in x for x in rep.notes)


def test_interpolates_between_stamps_with_slerp(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, truth = tf_log
    from dsreplay.streams.tf import read_tf

    with open_log(path) as log:
        tree = read_tf(log)
    assert tree.edges["tool0"].static and not tree.edges["link3"].static
    assert tree.root("ft_sensor") == "base_link" and tree.root("base_footprint") == "odom"
    t = truth["t_ns"]
    mid = (t[100:110] + t[101:111]) // 2
    _t, p, q = tree.lookup("tool0", "base_link", mid)
    # halfway between two samples: close to both neighbours' mean (smooth motion)
    ref = 0.5 * (truth["tool"][100:110, :3, 3] + truth["tool"][101:111, :3, 3])
    np.testing.assert_allclose(p, ref, atol=1e-5)
    R = quat_to_matrix(q)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.tile(np.eye(3), (10, 1, 1)),
                               atol=1e-12)
    rows = {r["frame"]: r for r in tree.describe()}
    assert rows["tool0"]["parent"] == "link7" and rows["tool0"]["static"]
    assert rows["link1"]["rate"] == pytest.approx(125.0, rel=0.01)


def test_no_path_names_the_frames(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, _truth = tf_log
    with pytest.raises(DataError, match=r"different trees.*odom: base_footprint, odom"):
        load_streams(path, StreamConfig(pose_frame="tool0", base_frame="odom", wrench="/ft"))
    with pytest.raises(DataError, match=r"no frame 'tool9'.*base_link: .*ft_sensor"):
        load_streams(path, StreamConfig(pose_frame="tool9", wrench="/ft"))


def test_bias_warning_names_the_key(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, _truth = tf_log
    _s, rep = load_streams(path, StreamConfig(pose_frame="tool0", wrench="/ft"))
    assert any("streams.wrench_bias" in w and "above the gate" in w for w in rep.warnings)
    assert any("root of 'tool0'" in x for x in rep.notes)  # base defaulted to the root


def test_inspect_lists_the_tree(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, _truth = tf_log
    info = inspect_log(path)
    frames = {r["frame"]: r for r in info["tf"]}
    assert frames["ft_sensor"]["parent"] == "tool0" and frames["ft_sensor"]["static"]
    assert frames["base_footprint"]["parent"] == "odom"
    assert "--pose-frame" in info["selection_error"]


def test_fit_cli_finds_the_segments(tf_log: tuple[Path, dict[str, Any]], tmp_path: Path
                                    ) -> None:
    import pandas as pd

    path, truth = tf_log
    ref_dir, out = tmp_path / "ref", tmp_path / "tf"
    r0 = CliRunner().invoke(app, ["fit", str(SAMPLE), "--no-report", "-q", "--out",
                                  str(ref_dir)])
    assert r0.exit_code == 0, r0.output
    r = CliRunner().invoke(app, ["fit", str(path), "--pose-frame", "tool0", "--base-frame",
                                 "base_link", "--wrench-topic", "/ft", "--set",
                                 "streams.wrench_bias=auto", "--no-report", "-q", "--out",
                                 str(out)])
    assert r.exit_code == 0, r.output
    ref = json.loads((ref_dir / "results.json").read_text())
    res = json.loads((out / "results.json").read_text())
    assert len(res["segments"]) == len(ref["segments"]) >= 1
    for a, b in zip(res["segments"], ref["segments"], strict=True):
        assert a["t_start"] == pytest.approx(b["t_start"], abs=0.1)
        assert a["t_end"] == pytest.approx(b["t_end"], abs=0.1)
        np.testing.assert_allclose(a["theta_star"], b["theta_star"], atol=0.01)
    df = pd.read_parquet(out / "streams.parquet")
    pos = truth["tool"][:, :3, 3]
    off = int(np.argmin(np.linalg.norm(pos - df[["x", "y", "z"]].to_numpy()[0], axis=1)))
    n = len(df)
    np.testing.assert_allclose(df[["x", "y", "z"]].to_numpy(), pos[off:off + n], atol=1e-9)
    np.testing.assert_allclose(df[["fx", "fy", "fz"]].to_numpy(), truth["force"][off:off + n],
                               atol=0.05)
    assert res["segments"][0]["t_start"] > 1.0  # the bias no longer holds the gate open


def test_kernels_agree_with_scipy() -> None:
    """The compiled slerp and composition against scipy's Slerp and Rotation (reference)."""
    from scipy.spatial.transform import Rotation, Slerp

    from dsreplay.streams.tf import Edge, TfTree

    rng = np.random.default_rng(4)
    n = 500
    t = np.cumsum(rng.integers(1_000_000, 9_000_000, size=n)).astype(np.int64)
    ra, rb = Rotation.random(n, random_state=1), Rotation.random(n, random_state=2)
    pa, pb = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    rs = Rotation.random(1, random_state=3)
    ps = rng.normal(size=(1, 3))
    tree = TfTree({
        "a": Edge("base", "a", t, pa, ra, False, "/tf"),
        "b": Edge("a", "b", t + 1_500_000, pb, rb, False, "/tf"),  # its own clock
        "s": Edge("b", "s", t[:1], ps, rs, True, "/tf_static"),
        "o": Edge("base", "o", t, pb, rb, False, "/tf"),
    })
    tq = np.sort(rng.integers(t[5], t[-5], size=300)).astype(np.int64)
    x = tq.astype(float)
    sa = Slerp(t.astype(float), ra)(x)
    sb = Slerp((t + 1_500_000).astype(float), rb)(x)
    lin_a = np.column_stack([np.interp(x, t.astype(float), pa[:, j]) for j in range(3)])
    lin_b = np.column_stack([np.interp(x, (t + 1_500_000).astype(float), pb[:, j])
                             for j in range(3)])
    r_ref = sa * sb * rs
    p_ref = lin_a + sa.apply(lin_b) + (sa * sb).apply(np.repeat(ps, len(tq), axis=0))
    _t, p, q = tree.lookup("s", "base", tq)
    np.testing.assert_allclose(p, p_ref, atol=1e-12)
    assert np.abs((Rotation.from_quat(q) * r_ref.inv()).magnitude()).max() < 1e-9
    # through a common ancestor: o <- base -> a -> b -> s
    so = Slerp(t.astype(float), rb)(x)
    lin_o = np.column_stack([np.interp(x, t.astype(float), pb[:, j]) for j in range(3)])
    _t, p2, q2 = tree.lookup("s", "o", tq)
    np.testing.assert_allclose(p2, so.inv().apply(p_ref - lin_o), atol=1e-12)
    assert np.abs((Rotation.from_quat(q2) * (so.inv() * r_ref).inv()).magnitude()).max() < 1e-9


def test_cli_errors_are_one_line(tf_log: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    path, _truth = tf_log
    r = CliRunner().invoke(app, ["fit", str(path), "--pose-frame", "tool9", "--wrench-topic",
                                 "/ft", "--no-report", "-q", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert "no frame 'tool9' (--pose-frame)" in r.output and "odom: base_footprint" in r.output
    r = CliRunner().invoke(app, ["fit", str(path), "--pose-frame", "tool0", "--wrench-topic",
                                 "/ft", "--set", "streams.wrench_bias=maybe", "--no-report",
                                 "-q", "--out", str(tmp_path / "y")])
    assert r.exit_code == 2 and "streams.wrench_bias" in r.output


def test_inspect_previews_the_tf_pose(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, _truth = tf_log
    r = CliRunner().invoke(app, ["inspect", str(path), "--pose-frame", "tool0",
                                 "--base-frame", "base_link", "--wrench-topic", "/ft"])
    assert r.exit_code == 0, r.output
    assert "pose    <- /tf+/tf_static" in r.output and "cannot choose" not in r.output
    assert "tool0" in r.output and "static" in r.output


def test_child_frame_with_a_base_frame_composes(tf_log: tuple[Path, dict[str, Any]]) -> None:
    path, truth = tf_log
    cfg = StreamConfig(child_frame="tool0", base_frame="base_link", wrench="/ft")
    assert cfg.pose_frame == "tool0" and cfg.child_frame is None
    s, _rep = load_streams(path, cfg)
    k = np.searchsorted(truth["t_ns"], np.round((s.t + s.t0) * 1e9).astype(np.int64))
    np.testing.assert_allclose(s.position, truth["tool"][k, :3, 3], atol=1e-9)
