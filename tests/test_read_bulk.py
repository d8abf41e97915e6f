"""The bulk decoders' preallocated arrays and their checks, against the per-message path
(rosbags / mcap deserialising each message)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest_readers import T0, log_path, robot_topics

from dsreplay.readers import ReadRequest, open_log
from dsreplay.writers import TopicData, write_log


def _same(a: object, b: object) -> None:
    for name in ("columns", "frame_id", "kind", "msgtype"):
        assert getattr(a, name) == getattr(b, name), name
    np.testing.assert_array_equal(a.values, b.values)  # type: ignore[attr-defined]
    np.testing.assert_array_equal(a.t_ns, b.t_ns)  # type: ignore[attr-defined]
    assert a.stats.warnings == b.stats.warnings  # type: ignore[attr-defined]


@pytest.mark.parametrize("fmt", ["mcap", "ros1", "ros2-sqlite3"])
def test_frames_of_one_length_that_differ_are_not_merged(tmp_path: Path, fmt: str) -> None:
    """Two frame_ids of the same length alternating on one topic: every sample kept with
    its own stamp and values, the first frame named, the mix reported (as per message)."""
    rng = np.random.default_rng(2)
    n = 600
    t = T0 + np.arange(n) / 500.0
    a = TopicData("/w", "geometry_msgs/msg/WrenchStamped", t[::2],
                  {"force": rng.normal(size=(n // 2, 3))}, "sensor_a")
    b = TopicData("/w", "geometry_msgs/msg/WrenchStamped", t[1::2],
                  {"force": rng.normal(size=(n // 2, 3))}, "sensor_b")
    path = log_path(tmp_path, fmt)
    _write_alternating(path, fmt, a, b)
    with open_log(path) as log:
        bulk = log.read("/w")
        ref = log.read("/w", decoder="reference")
    assert bulk.n == n and bulk.frame_id == "sensor_a"
    _same(bulk, ref)
    assert any("several frame_ids" in w for w in bulk.stats.warnings)


def _write_alternating(path: Path, fmt: str, a: TopicData, b: TopicData) -> None:
    """Write ``a`` and ``b`` interleaved on one topic with the real libraries (mcap,
    rosbags)."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = fmt == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
    T = store.types
    mt = "geometry_msgs/msg/WrenchStamped"
    msgs = []
    for td in (a, b):
        for i, ti in enumerate(np.asarray(td.t).tolist()):
            ns = round(ti * 1e9)
            hdr = (T["std_msgs/msg/Header"](0, T["builtin_interfaces/msg/Time"](
                ns // 10**9, ns % 10**9), td.frame_id) if ros1 else
                   T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](
                       ns // 10**9, ns % 10**9), td.frame_id))
            f = td.fields["force"][i]
            v = T["geometry_msgs/msg/Vector3"]
            m = T[mt](hdr, T["geometry_msgs/msg/Wrench"](v(*map(float, f)), v(0.0, 0.0, 0.0)))
            msgs.append((ns, m))
    msgs.sort(key=lambda x: x[0])
    if fmt == "mcap":
        from mcap.writer import Writer

        text, _ = store.generate_msgdef(mt, ros_version=2)
        with path.open("wb") as fh:
            w = Writer(fh)
            w.start("ros2", "test")
            sid = w.register_schema(mt, "ros2msg", text.encode())
            cid = w.register_channel("/w", "cdr", sid)
            for ns, m in msgs:
                w.add_message(cid, log_time=ns, publish_time=ns,
                              data=bytes(store.serialize_cdr(m, mt)))
            w.finish()
        return
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        with Writer1(path) as w1:
            c = w1.add_connection("/w", mt, typestore=store)
            for ns, m in msgs:
                w1.write(c, ns, store.serialize_ros1(m, mt))
        return
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    with Writer2(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w2:
        c2 = w2.add_connection("/w", mt, typestore=store)
        for ns, m in msgs:
            w2.write(c2, ns, store.serialize_cdr(m, mt))


@pytest.mark.parametrize("fmt", ["mcap", "ros1", "ros2-sqlite3", "ros2-mcap"])
def test_counts_that_undercount_fall_back_to_arrays_of_their_own(tmp_path: Path,
                                                                 fmt: str) -> None:
    """The preallocated arrays are sized from the index's counts: a channel claiming fewer
    messages than it delivers (a damaged or foreign index) still reads every one."""
    path = write_log(log_path(tmp_path, fmt), robot_topics(3000, extras=False),
                     format=fmt)  # type: ignore[arg-type]
    with open_log(path) as log:
        want = log.read_many([ReadRequest("/robot/ee_pose"), ReadRequest("/robot/ft")])
    for claimed in (0, 1, 1500):
        with open_log(path) as log:
            for ch in log._source.channels:  # type: ignore[union-attr]
                ch.count = claimed
            got = log.read_many([ReadRequest("/robot/ee_pose"), ReadRequest("/robot/ft")])
        for g, w in zip(got, want, strict=True):
            assert g.stats.decoder == "bulk"
            _same(g, w)


@pytest.mark.parametrize("comp", ["bz2", "lz4"])
def test_compressed_ros1_chunks_inflated_ahead_equal_rosbags(tmp_path: Path, comp: str) -> None:
    """A bz2 / lz4 bag of many chunks (inflated in a worker thread ahead of the decoding):
    every topic as rosbags reads it, message by message."""
    path = write_log(tmp_path / f"c-{comp}.bag", robot_topics(20_000), format="ros1",
                     ros1_compression=comp)  # type: ignore[arg-type]
    with open_log(path) as bulk, open_log(path, container="reference") as ref:
        assert type(bulk._source).__name__ == "Ros1IndexSource"
        assert len(bulk._source._chunks) > 3  # type: ignore[union-attr]
        names = ["/robot/ee_pose", "/robot/ft", "/robot/ee_twist", "/dsreplay/theta"]
        got = bulk.read_many([ReadRequest(n) if n != "/dsreplay/theta"
                              else ReadRequest(n, "array") for n in names])
        want = [ref.read(n, None if n != "/dsreplay/theta" else "array",
                         decoder="reference") for n in names]
    for g, w in zip(got, want, strict=True):
        assert g.stats.decoder == "bulk" and w.stats.decoder == "per-message"
        for name in ("columns", "frame_id", "kind", "msgtype"):
            assert getattr(g, name) == getattr(w, name), name
        np.testing.assert_array_equal(g.values, w.values)
        np.testing.assert_array_equal(g.t_ns, w.t_ns)
