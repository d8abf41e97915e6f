"""Logs other projects recorded (../shared/external): custom field paths end to end.

The Franka bag carries ``franka_msgs/FrankaState`` (definition embedded in the bag):
``O_T_EE`` a column-major 4x4 transform, ``O_F_ext_hat_K`` the estimated external wrench.
Values are checked against what rosbags decodes on its own.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest_readers import EXTERNAL, needs_external
from typer.testing import CliRunner

from dsreplay.cli.main import app
from dsreplay.streams.load import load_streams
from dsreplay.streams.select import StreamConfig

FRANKA = EXTERNAL / "sebtiburzio_dlo_parameter_id/calibrations/calib_0308/calib_0308.bag"


def _rosbags_franka() -> tuple[np.ndarray, np.ndarray]:
    from rosbags.highlevel import AnyReader

    pos, force = [], []
    with AnyReader([FRANKA]) as reader:
        conns = [c for c in reader.connections if c.msgtype.endswith("FrankaState")]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            pos.append(np.asarray(msg.O_T_EE, dtype=float)[12:15])
            force.append(np.asarray(msg.O_F_ext_hat_K, dtype=float)[:3])
    return np.array(pos), np.array(force)


@needs_external
def test_franka_fits_with_field_flags(tmp_path: Path) -> None:
    if not FRANKA.exists():
        pytest.skip("Franka bag absent")
    out = tmp_path / "franka"
    r = CliRunner().invoke(app, ["fit", str(FRANKA), "--pose-field", "O_T_EE",
                                 "--wrench-field", "O_F_ext_hat_K", "--no-report", "-q",
                                 "--out", str(out)])
    assert r.exit_code == 0, r.output
    df = pd.read_parquet(out / "streams.parquet")
    pos, force = _rosbags_franka()
    assert len(df) == pos.shape[0]
    # streams.parquet stores float32 where that loses < 1 % of the noise (outputs/results.py)
    np.testing.assert_allclose(df[["x", "y", "z"]].to_numpy(), pos, rtol=2**-23, atol=0)
    np.testing.assert_allclose(df[["fx", "fy", "fz"]].to_numpy(), force, rtol=2**-23,
                               atol=1e-30)
    s, _rep = load_streams(FRANKA, StreamConfig(pose_field="O_T_EE",
                                                wrench_field="O_F_ext_hat_K"))
    np.testing.assert_array_equal(s.position, pos)  # the streams themselves: exactly equal
    np.testing.assert_array_equal(s.wrench[:, :3], force)
    res = json.loads((out / "results.json").read_text())
    st = res["input"]["streams"]
    assert st["pose"]["field_path"] == "O_T_EE" and st["wrench"]["field_path"] == (
        "O_F_ext_hat_K")


@needs_external
def test_franka_inspect_lists_fields_and_previews_a_choice() -> None:
    if not FRANKA.exists():
        pytest.skip("Franka bag absent")
    r = CliRunner().invoke(app, ["inspect", str(FRANKA)])
    assert r.exit_code == 0, r.output
    assert "O_T_EE" in r.output and "16" in r.output and "--pose-field" in r.output
    r = CliRunner().invoke(app, ["inspect", str(FRANKA), "--set",
                                 "streams.pose_field=O_T_EE", "--wrench-field",
                                 "O_F_ext_hat_K"])
    assert r.exit_code == 0, r.output
    assert "pose    <- /franka_state_controller/franka_states" in r.output
    assert "cannot choose" not in r.output


NAV2 = EXTERNAL / "MichaelGrupp_evo/test/data/nav2_turtlebot.mcap"
EVO_TF = EXTERNAL / "MichaelGrupp_evo/test/data/tf_example"


@needs_external
def test_nav2_tf_chain_composes_like_its_edges() -> None:
    """A camera frame in map through 2 moving and 5 static transforms of a real robot, against
    its edges read one by one through the readers (child_frame), interpolated with scipy's
    Slerp and composed with 4x4 matrices here."""
    import sys

    from scipy.spatial.transform import Rotation, Slerp

    from dsreplay.readers import open_log
    from dsreplay.streams.tf import read_tf

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "datasets" / "tf"))
    from make_tf_log import homog, quat_to_matrix

    chain = ["odom", "base_link", "shell_link", "oakd_camera_bracket", "oakd_link",
             "oakd_rgb_camera_frame", "oakd_rgb_camera_optical_frame"]
    with open_log(NAV2) as log:
        tree = read_tf(log)
        edges = {}
        for c in chain:
            topic = "/tf_static" if c not in ("odom", "base_link") else "/tf"
            edges[c] = log.read(topic, "pose", child_frame=c)
    t, p, q = tree.lookup(chain[-1], "map")
    assert t.shape[0] > 100
    T = np.tile(np.eye(4), (t.shape[0], 1, 1))
    for c in chain:
        s = edges[c]
        if s.n == 1:
            M = homog(quat_to_matrix(s.values[:, 3:]), s.values[:, :3])
        else:
            x, xp = t.astype(float), s.t_ns.astype(float)
            pos = np.column_stack([np.interp(x, xp, s.values[:, j]) for j in range(3)])
            rot = Slerp(xp, Rotation.from_quat(s.values[:, 3:]))(x).as_quat()
            M = homog(quat_to_matrix(rot), pos)
        T = T @ M
    np.testing.assert_allclose(p, T[:, :3, 3], atol=1e-9)
    np.testing.assert_allclose(quat_to_matrix(q), T[:, :3, :3], atol=1e-9)


@needs_external
def test_tf_ros1_and_ros2_bags_compose_the_same() -> None:
    from dsreplay.readers import open_log
    from dsreplay.streams.tf import read_tf

    out = []
    for path in (EVO_TF.with_suffix(".bag"), EVO_TF):
        with open_log(path) as log:
            out.append(read_tf(log).lookup("base_link", "odom"))
    for a, b in zip(out[0], out[1], strict=True):
        np.testing.assert_array_equal(a, b)
    assert out[0][0].shape[0] == 517


@needs_external
@pytest.mark.parametrize("rel", ["MichaelGrupp_evo/test/data/nav2_turtlebot.mcap",
                                 "MichaelGrupp_evo/test/data/tf_example.bag",
                                 "MichaelGrupp_evo/test/data/tf_example",
                                 "cruise-automation_rosbag.js/fixtures/example-lz4.bag"])
def test_bulk_tf_decoding_equals_the_reference(rel: str, monkeypatch: pytest.MonkeyPatch
                                               ) -> None:
    from dsreplay.readers import open_log
    from dsreplay.streams import tf

    trees = []
    for bulk in (True, False):
        monkeypatch.setattr(tf, "BULK", bulk)
        with open_log(EXTERNAL / rel) as log:
            trees.append(tf.read_tf(log))
    a, b = trees
    assert sorted(a.edges) == sorted(b.edges) and a.edges
    for k, e in a.edges.items():
        f = b.edges[k]
        assert (e.parent, e.static) == (f.parent, f.static)
        np.testing.assert_array_equal(e.t_ns, f.t_ns)
        np.testing.assert_array_equal(e.translation, f.translation)
        np.testing.assert_array_equal(e.quat, f.quat)
