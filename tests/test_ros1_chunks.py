"""ROS 1 chunks are decompressed to at most the size their header declares: a chunk whose
data inflates to another size is named and dropped, on both the indexed bulk path and the
record-walking scan; the other chunks are still read."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from dsreplay.readers import open_log
from dsreplay.readers.ros1scan import ChunkSizeError, inflate
from dsreplay.writers import TopicData, write_log


def bag(path: Path, comp: str) -> Path:
    n = 20000
    t = 1.0 + np.arange(n) * 0.01
    return write_log(path, [TopicData("/p", "geometry_msgs/msg/PoseStamped", t,
                                      {"position": np.column_stack([t, t, t])})],
                     format="ros1", ros1_compression=comp)  # type: ignore[arg-type]


def shrink_first_chunk_size(path: Path) -> int:
    """Lower the first chunk header's declared uncompressed size by 100 bytes."""
    raw = bytearray(path.read_bytes())
    at = raw.index(b"op=\x05")  # the first chunk record's header
    at = raw.index(b"size=", at - 64) + 5
    (size,) = struct.unpack_from("<I", raw, at)
    struct.pack_into("<I", raw, at, size - 100)
    path.write_bytes(bytes(raw))
    return int(size)


@pytest.mark.parametrize("comp", ["bz2", "lz4", "none"])
def test_a_chunk_that_does_not_match_its_declared_size_is_dropped(tmp_path: Path,
                                                                  comp: str) -> None:
    path = bag(tmp_path / f"b-{comp}.bag", comp)
    with open_log(path) as log:
        whole = log.read("/p", "pose").t.shape[0]
    assert whole > 19900
    shrink_first_chunk_size(path)
    with open_log(path) as log:
        series = log.read("/p", "pose")
        got = series.t.shape[0]
        said = " ".join([*log.warnings, *series.stats.warnings])
    assert 0 < got < whole, (got, whole)  # the first chunk is dropped, the others read
    assert "declared" in said and "chunk at byte" in said, said


def test_inflate_is_bounded_by_the_declared_size() -> None:
    import bz2

    payload = bytes(1 << 20)
    comp = bz2.compress(payload)
    assert inflate(b"bz2", comp, len(payload)) == payload
    with pytest.raises(ChunkSizeError, match="inflates past"):
        inflate(b"bz2", comp, 1000)  # a 1 MiB bomb declared as 1000 bytes
    with pytest.raises(ChunkSizeError, match="declares"):
        inflate(b"none", b"abc", 4)
    assert inflate(b"bz2", comp[: len(comp) // 2], len(payload), cut=True) == payload[
        : len(inflate(b"bz2", comp[: len(comp) // 2], len(payload), cut=True))]
