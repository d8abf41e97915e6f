"""``write_log``: write topics as an MCAP file, a ROS 2 bag folder or a ROS 1 bag, atomically.

Formats:

- ``"mcap"`` (default, what ``dsreplay simulate`` writes): one ``.mcap`` file, profile
  ``ros2``, ``ros2msg`` schemas, CDR messages, zstd chunks with message indexes and a full
  summary, written with the ``mcap`` writer; metadata as MCAP Metadata records.
- ``"ros2-mcap"`` / ``"ros2-sqlite3"``: a ROS 2 bag folder written with ``rosbags``.
- ``"ros1"``: a ROS 1 ``.bag`` written with ``rosbags``.

Every format also stores the metadata as JSON in one std_msgs/String message on
``/dsreplay/metadata`` (bags have no metadata records), so
``open_log(path).metadata`` round-trips in all of them. Messages of all topics are written
interleaved in time order, as a recorder would. The log is written to a temporary
file/folder next to ``path`` and renamed into place, so a crash never leaves a partial log
under the final name.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from dsreplay._swap import exchange
from dsreplay.errors import DataError
from dsreplay.readers.errors import LogWriteError
from dsreplay.readers.log import METADATA_TOPIC
from dsreplay.writers.topics import TopicData, payloads, times_ns, validate

LogFormat = Literal["mcap", "ros2-mcap", "ros2-sqlite3", "ros1"]
McapCompression = Literal["zstd", "lz4", "none"]
Ros1Compression = Literal["none", "bz2", "lz4"]
FORMATS: tuple[LogFormat, ...] = ("mcap", "ros2-mcap", "ros2-sqlite3", "ros1")

_MCAP_CHUNK = 1 << 20


def _typestore(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)


def _metadata_topic(topics: Sequence[TopicData], metadata: dict[str, dict[str, str]] | None
                    ) -> list[TopicData]:
    if not metadata:
        return list(topics)
    for name, kv in metadata.items():
        if not isinstance(kv, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                               for k, v in kv.items()):
            raise DataError(f"metadata[{name!r}] must be a dict of str to str")
    starts = [float(np.min(td.t)) for td in topics if td.n]
    t0 = min(starts) if starts else 0.0
    doc = json.dumps(metadata, sort_keys=True)
    return [*topics, TopicData(METADATA_TOPIC, "std_msgs/msg/String", np.array([t0]),
                               {"data": [doc]})]


def _order(topics: Sequence[TopicData], ros1: bool) -> tuple[list[np.ndarray[Any, Any]],
                                                             np.ndarray[Any, Any],
                                                             np.ndarray[Any, Any],
                                                             np.ndarray[Any, Any]]:
    """All messages in time order: (per-topic ns, topic index, message index, time)."""
    ns = [times_ns(td, ros1=ros1) for td in topics]
    if not ns:
        e = np.zeros(0, dtype=np.int64)
        return ns, e, e, e
    t_all = np.concatenate(ns)
    k_all = np.concatenate([np.full(a.shape[0], k, dtype=np.int64) for k, a in enumerate(ns)])
    i_all = np.concatenate([np.arange(a.shape[0], dtype=np.int64) for a in ns])
    order = np.argsort(t_all, kind="stable")
    return ns, k_all[order], i_all[order], t_all[order]


def _write_mcap(path: Path, topics: Sequence[TopicData],
                metadata: dict[str, dict[str, str]] | None, compression: str) -> None:
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import CompressionType, Writer

    from dsreplay import __version__

    store = _typestore(False)
    data = [payloads(td, "cdr", store) for td in topics]
    _ns, kk, ii, tt = _order(topics, False)
    with path.open("wb") as fh:
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        w = Writer(fh, chunk_size=_MCAP_CHUNK, compression=comp)
        w.start(profile="ros2", library=f"dsreplay {__version__} (mcap writer)")
        schemas: dict[str, int] = {}
        chans: list[int] = []
        for td in topics:
            if td.msgtype not in schemas:
                text, _digest = store.generate_msgdef(td.msgtype, ros_version=2)
                schemas[td.msgtype] = w.register_schema(td.msgtype, SchemaEncoding.ROS2,
                                                        text.encode())
            chans.append(w.register_channel(td.topic, MessageEncoding.CDR, schemas[td.msgtype]))
        add = w.add_message
        for k, i, t in zip(kk.tolist(), ii.tolist(), tt.tolist(), strict=True):
            add(channel_id=chans[k], log_time=t, data=data[k][i], publish_time=t, sequence=i)
        for name in sorted(metadata or {}):
            w.add_metadata(name, dict((metadata or {})[name]))
        w.finish()  # type: ignore[no-untyped-call]


def _write_rosbags(path: Path, topics: Sequence[TopicData], fmt: LogFormat,
                   ros1_compression: Ros1Compression = "none") -> None:
    ros1 = fmt == "ros1"
    store = _typestore(ros1)
    encoding = "ros1" if ros1 else "cdr"
    data = [payloads(td, encoding, store) for td in topics]
    _ns, kk, ii, tt = _order(topics, ros1)
    writer: Any
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer = Writer1(path)
        if ros1_compression != "none":
            writer.set_compression({"bz2": Writer1.CompressionFormat.BZ2,
                                    "lz4": Writer1.CompressionFormat.LZ4}[ros1_compression])
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.MCAP if fmt == "ros2-mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer:
        conns: list[Any] = []
        seen: dict[tuple[str, str], Any] = {}
        for td in topics:
            key = (td.topic, td.msgtype)
            if key not in seen:
                seen[key] = writer.add_connection(td.topic, td.msgtype, typestore=store)
            conns.append(seen[key])
        write: Callable[..., None] = writer.write
        for k, i, t in zip(kk.tolist(), ii.tolist(), tt.tolist(), strict=True):
            write(conns[k], t, data[k][i])


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def write_log(path: str | Path, topics: Sequence[TopicData], *, format: LogFormat = "mcap",
              metadata: dict[str, dict[str, str]] | None = None,
              mcap_compression: McapCompression = "zstd",
              ros1_compression: Ros1Compression = "none") -> Path:
    """Write ``topics`` to ``path`` in ``format``; returns the path written.

    ``mcap_compression`` (``"zstd"``, ``"lz4"``, ``"none"``) sets the chunk compression of the
    ``mcap`` format (lz4 files are larger but decompress several times faster);
    ``ros1_compression`` (``"none"``, ``"bz2"``, ``"lz4"``) that of ``ros1`` bags.

    An existing log at ``path`` (a file for ``mcap``/``ros1``, a bag folder with
    ``metadata.yaml`` for the ROS 2 formats) is replaced; anything else there is refused.

    Raises:
        DataError: a topic's arrays do not fit its type (the message says which).
        LogWriteError: unknown format, a non-log in the way, or an I/O error.
    """
    if mcap_compression not in ("zstd", "lz4", "none"):
        raise LogWriteError(f"unknown mcap compression {mcap_compression!r}; choose zstd, lz4 "
                            "or none")
    if ros1_compression not in ("none", "bz2", "lz4"):
        raise LogWriteError(f"unknown ros1 compression {ros1_compression!r}; choose none, bz2 "
                            "or lz4")
    if format not in FORMATS:
        raise LogWriteError(f"unknown log format {format!r}; choose one of {', '.join(FORMATS)}")
    target = Path(path)
    names = [(td.topic, td.msgtype) for td in topics]
    if len(set(names)) != len(names):
        raise DataError("each (topic, msgtype) may appear only once in topics")
    for td in topics:
        validate(td)
        times_ns(td, ros1=format == "ros1")
    if any(td.topic == METADATA_TOPIC for td in topics) and metadata:
        raise DataError(f"{METADATA_TOPIC} is written from metadata=; do not pass it as a topic")
    all_topics = _metadata_topic(topics, metadata)
    folder = format in ("ros2-mcap", "ros2-sqlite3")
    if target.exists():
        if folder and not (target.is_dir() and (target / "metadata.yaml").exists()):
            raise LogWriteError(f"{target} exists and is not a ROS 2 bag folder; not replacing "
                                "it (remove it or choose another path)")
        if not folder and not target.is_file():
            raise LogWriteError(f"{target} exists and is not a file; not replacing it")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise LogWriteError(f"cannot create {target.parent}: {err.strerror}") from None
    _remove_stale(target)
    tmp = _tmp_name(target)
    try:
        if folder:
            tmp.mkdir()
            inner = tmp / target.name
            _write_rosbags(inner, all_topics, format)
            if target.exists() and exchange(inner, target):
                # one step: a crash leaves the old bag or the new one at target, never none
                shutil.rmtree(inner, ignore_errors=True)
            else:
                old = _tmp_name(target) if target.exists() else None
                if old is not None:
                    target.rename(old)
                inner.rename(target)
                if old is not None:
                    shutil.rmtree(old, ignore_errors=True)
            tmp.rmdir()
        elif format == "mcap":
            _write_mcap(tmp, all_topics, metadata, mcap_compression)
            os.replace(tmp, target)
        else:
            _write_rosbags(tmp, all_topics, format, ros1_compression)
            os.replace(tmp, target)
    except DataError:
        _cleanup(tmp)
        raise
    except Exception as err:  # rosbags WriterError, mcap errors, OSError ...
        _cleanup(tmp)
        raise LogWriteError(f"writing {target} failed: {type(err).__name__}: {err}") from err
    return target


def _remove_stale(target: Path) -> None:
    """Remove what a killed writer left beside ``target`` (``.NAME.tmp-PID-*`` of a process
    that no longer runs)."""
    for p in target.parent.glob(f".{target.name}.tmp-*"):
        try:
            pid = int(p.name[len(target.name) + 6:].split("-", 1)[0])
        except ValueError:
            continue
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            _cleanup(p)
        except OSError:
            continue


def _cleanup(tmp: Path) -> None:
    with contextlib.suppress(OSError):
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists():
            tmp.unlink()


__all__ = ["FORMATS", "LogFormat", "write_log"]
