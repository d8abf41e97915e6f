"""Writers: byte-equality with the libraries' serializers, standard tools read the logs back."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest_readers import FORMATS, T0, log_path, robot_topics, write_robot_log

from dsreplay.errors import DataError
from dsreplay.readers import LogWriteError, open_log
from dsreplay.writers import SUPPORTED_TYPES, TopicData, write_log
from dsreplay.writers.topics import payloads, reference_message


def _stores() -> tuple[Any, Any]:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY), get_typestore(Stores.ROS1_NOETIC)


def _all_types(n: int = 12) -> list[TopicData]:
    rng = np.random.default_rng(7)
    t = T0 + np.arange(n) * 0.002
    return [
        *robot_topics(n, seed=7),
        TopicData("/js", "sensor_msgs/msg/JointState", t,
                  {"name": ["j1", "j2"], "position": rng.normal(size=(n, 2)),
                   "velocity": rng.normal(size=(n, 2))}, "base"),
        TopicData("/arr", "std_msgs/msg/Float64MultiArray", t, {"data": rng.normal(size=(n, 5))}),
        TopicData("/empty_arr", "std_msgs/msg/Float64MultiArray", t,
                  {"data": np.zeros((n, 0)), "label": "none"}),
        TopicData("/txt", "std_msgs/msg/String", t, {"data": [f"m{i}é" for i in range(n)]}),
    ]


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
def test_bulk_encoding_equals_rosbags_serializer(encoding: str) -> None:
    ros2, ros1 = _stores()
    store = ros1 if encoding == "ros1" else ros2
    for td in _all_types():
        got = payloads(td, encoding, store)
        for i in range(td.n):
            msg = reference_message(td, i, store, encoding == "ros1")
            ref = (store.serialize_ros1(msg, td.msgtype) if encoding == "ros1"
                   else store.serialize_cdr(msg, td.msgtype))
            assert got[i] == bytes(ref), (td.topic, i)


def _mcap_ros2_payloads(td: TopicData) -> list[bytes]:
    """The same messages serialized by the mcap_ros2 writer (from dicts)."""
    from mcap.stream_reader import StreamReader
    from mcap_ros2.writer import Writer

    ros2, _ = _stores()
    text, _ = ros2.generate_msgdef(td.msgtype, ros_version=2)
    bio = io.BytesIO()
    w = Writer(bio)
    schema = w.register_msgdef(td.msgtype, text)
    for i in range(td.n):
        w.write_message(td.topic, schema, _as_dict(reference_message(td, i, ros2, False)),
                        log_time=i + 1)
    w.finish()
    return [r.data for r in StreamReader(io.BytesIO(bio.getvalue())).records
            if type(r).__name__ == "Message"]


def _as_dict(obj: Any) -> Any:
    if hasattr(obj, "__dataclass_fields__"):
        return {k: _as_dict(getattr(obj, k)) for k in obj.__dataclass_fields__}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, list):
        return [_as_dict(x) for x in obj]
    return obj


def test_bulk_encoding_equals_mcap_ros2_serializer() -> None:
    ros2, _ = _stores()
    for td in _all_types(6):
        if td.msgtype == "sensor_msgs/msg/JointState":
            continue  # covered by the rosbags comparison (empty effort arrays)
        assert payloads(td, "cdr", ros2) == _mcap_ros2_payloads(td), td.topic


@pytest.mark.parametrize("fmt", FORMATS)
def test_standard_tools_read_back(tmp_path: Path, fmt: str) -> None:
    """rosbags (and the mcap reader for MCAP) decode what was written, values equal."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    topics = _all_types(20)
    path = write_log(log_path(tmp_path, fmt), topics, format=fmt,  # type: ignore[arg-type]
                     metadata={"m": {"k": "v"}})
    by_topic = {td.topic: td for td in topics}
    seen: dict[str, int] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as reader:
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            td = by_topic.get(conn.topic)
            i = seen.get(conn.topic, 0)
            seen[conn.topic] = i + 1
            if td is None:
                assert conn.topic == "/dsreplay/metadata"
                assert '"m": {"k": "v"}' in msg.data
                continue
            _check(td, i, msg)
    assert {k: v for k, v in seen.items() if k in by_topic} == {k: v.n for k, v in
                                                                by_topic.items()}
    if fmt == "mcap":
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with path.open("rb") as fh:
            reader2 = make_reader(fh, decoder_factories=[DecoderFactory()])
            md = {m.name: m.metadata for m in reader2.iter_metadata()}
            assert md == {"m": {"k": "v"}}
            count = 0
            for _s, ch, _m, dec in reader2.iter_decoded_messages(topics=["/robot/ee_pose"]):
                td = by_topic[ch.topic]
                np.testing.assert_array_equal(
                    [dec.pose.position.x, dec.pose.position.y, dec.pose.position.z],
                    td.fields["position"][count])
                count += 1
            assert count == 20


def _check(td: TopicData, i: int, msg: Any) -> None:
    f = td.fields
    if td.msgtype.endswith("PoseStamped"):
        p = msg.pose.position
        np.testing.assert_array_equal([p.x, p.y, p.z], f["position"][i])
        assert msg.header.frame_id == td.frame_id
        st = msg.header.stamp
        assert abs(st.sec + st.nanosec * 1e-9 - td.t[i]) < 1e-6
    elif td.msgtype.endswith("WrenchStamped"):
        np.testing.assert_array_equal([msg.wrench.torque.x, msg.wrench.torque.y,
                                       msg.wrench.torque.z], f["torque"][i])
    elif td.msgtype.endswith("TwistStamped"):
        np.testing.assert_array_equal([msg.twist.linear.x, msg.twist.linear.y,
                                       msg.twist.linear.z], f["linear"][i])
    elif td.msgtype == "std_msgs/msg/Float64MultiArray":
        np.testing.assert_array_equal(msg.data, f["data"][i])
        label = f.get("label", "")
        assert [d.label for d in msg.layout.dim] == ([label] if label else [])
    elif td.msgtype in {"std_msgs/msg/Int32", "std_msgs/msg/String"}:
        assert msg.data == f["data"][i]
    elif td.msgtype == "sensor_msgs/msg/JointState":
        assert list(msg.name) == f["name"]
        np.testing.assert_array_equal(msg.position, f["position"][i])
        assert len(msg.effort) == 0


@pytest.mark.parametrize("fmt", FORMATS)
def test_metadata_round_trips(tmp_path: Path, fmt: str) -> None:
    md = {"dsreplay.config": {"json": '{"a": [1, 2]}'}, "other": {"x": "1", "y": "ü"}}
    path = write_log(log_path(tmp_path, fmt), robot_topics(10), format=fmt,  # type: ignore[arg-type]
                     metadata=md)
    with open_log(path) as log:
        assert {k: log.metadata[k] for k in md} == md


@pytest.mark.parametrize("fmt", FORMATS)
def test_atomic_write_and_replace(tmp_path: Path, fmt: str) -> None:
    path = write_robot_log(tmp_path, fmt, n=30)
    write_robot_log(tmp_path, fmt, n=10, seed=1)  # replaces the log in place
    with open_log(path) as log:
        assert log.topic("/robot/ee_pose").count == 10
        assert log.metadata["dsreplay.test"]["seed"] == "1"
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temp leftovers


def test_refuses_to_replace_non_logs_and_bad_targets(tmp_path: Path) -> None:
    folder = tmp_path / "important"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me")
    with pytest.raises(LogWriteError, match="not a ROS 2 bag folder"):
        write_log(folder, robot_topics(5), format="ros2-mcap")
    with pytest.raises(LogWriteError, match="not a file"):
        write_log(folder, robot_topics(5), format="mcap")
    assert (folder / "notes.txt").read_text() == "keep me"
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(LogWriteError, match="cannot create"):
        write_log(blocker / "sub" / "log.mcap", robot_topics(5))
    with pytest.raises(LogWriteError, match="unknown log format"):
        write_log(tmp_path / "x.mcap", robot_topics(5), format="zip")  # type: ignore[arg-type]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "important"]


@pytest.mark.parametrize(("td", "words"), [
    (TopicData("/p", "geometry_msgs/msg/PoseStamped", np.arange(3.0),
               {"position": np.zeros((2, 3))}), "shape"),
    (TopicData("/p", "geometry_msgs/msg/PoseStamped", np.arange(3.0), {}), "position"),
    (TopicData("/p", "geometry_msgs/msg/PoseStamped", np.array([0.0, np.nan]),
               {"position": np.zeros((2, 3))}), "NaN"),
    (TopicData("/p", "geometry_msgs/msg/PoseStamped", np.array([-1.0]),
               {"position": np.zeros((1, 3))}), r"\[0,"),
    (TopicData("/p", "geometry_msgs/msg/PoseStamped", np.array([0.0]),
               {"position": np.zeros((1, 3)), "velocity": np.zeros((1, 3))}), "unknown fields"),
    (TopicData("/p", "nav_msgs/msg/Odometry", np.array([0.0]), {}), "cannot write"),
    (TopicData("/i", "std_msgs/msg/Int32", np.array([0.0]), {"data": np.array([0.5])}),
     "integer"),
    (TopicData("/s", "std_msgs/msg/String", np.array([0.0]), {"data": ["a", "b"]}), "list of 1"),
    (TopicData("/j", "sensor_msgs/msg/JointState", np.array([0.0]),
               {"name": ["a"], "position": np.zeros((1, 2))}), "joint names"),
])
def test_validation_errors(tmp_path: Path, td: TopicData, words: str) -> None:
    with pytest.raises(DataError, match=words):
        write_log(tmp_path / "x.mcap", [td])
    assert not list(tmp_path.iterdir())


def test_duplicate_topics_and_bad_metadata(tmp_path: Path) -> None:
    td = robot_topics(5)[0]
    with pytest.raises(DataError, match="only once"):
        write_log(tmp_path / "x.mcap", [td, td])
    with pytest.raises(DataError, match="str to str"):
        write_log(tmp_path / "x.mcap", [td], metadata={"a": {"b": 1}})  # type: ignore[dict-item]
    with pytest.raises(DataError, match="2\\^32"):
        write_log(tmp_path / "x.bag", [TopicData("/p", "geometry_msgs/msg/PoseStamped",
                                                 np.array([5e9]), {"position": np.zeros((1, 3))})],
                  format="ros1")


def test_supported_types_all_round_trip(tmp_path: Path) -> None:
    topics = _all_types(8)
    assert {td.msgtype for td in topics} == set(SUPPORTED_TYPES)
    path = write_log(tmp_path / "all.mcap", topics)
    with open_log(path) as log:
        js = log.read("/js", "joint_state")
        vel = log.read("/js", "joint_state", field_path="velocity")
        empty = log.read("/empty_arr")
    np.testing.assert_array_equal(js.values, topics[-4].fields["position"])
    np.testing.assert_array_equal(vel.values, topics[-4].fields["velocity"])
    assert js.columns == ("j1", "j2") and empty.values.shape == (8, 0)


@pytest.mark.parametrize("comp", ["zstd", "lz4", "none"])
def test_mcap_compressions(tmp_path: Path, comp: str) -> None:
    from mcap.stream_reader import StreamReader

    path = write_log(tmp_path / "c.mcap", robot_topics(50), mcap_compression=comp)  # type: ignore[arg-type]
    with path.open("rb") as fh:
        chunks = {r.compression for r in StreamReader(fh, emit_chunks=True).records
                  if type(r).__name__ == "Chunk"}
    assert chunks == {"" if comp == "none" else comp}
    with open_log(path) as log:
        np.testing.assert_array_equal(log.read("/robot/ee_pose").values[:, :3],
                                      robot_topics(50)[0].fields["position"])
    with pytest.raises(LogWriteError, match="compression"):
        write_log(tmp_path / "d.mcap", robot_topics(5), mcap_compression="gzip")  # type: ignore[arg-type]


def test_writing_many_messages_round_trips(tmp_path: Path) -> None:
    """A long topic goes through the bulk encoder and back intact (the speed of writing is
    measured in benchmarks/bench_read.py, not here)."""
    n = 300_000
    t = T0 + np.arange(n) / 500.0
    force = np.random.default_rng(0).normal(size=(n, 3))
    td = TopicData("/w", "geometry_msgs/msg/WrenchStamped", t,
                   {"force": force, "torque": np.zeros((n, 3))}, "ft")
    write_log(tmp_path / "big.mcap", [td])
    with open_log(tmp_path / "big.mcap") as log:
        s = log.read("/w")
        assert np.array_equal(s.values[:, :3], force)
        assert log.read("/w").n == n
