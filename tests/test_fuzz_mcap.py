"""MCAP integrity and bounds: a CRC-damaged chunk is reported and not used, decompression
stops at the declared size, a message index cut short is re-walked from its chunk. The truth
is the ``mcap`` library's own reader (its CRC check, its message counts)."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zstandard
from conftest_readers import robot_topics
from mcap.reader import make_reader

from dsreplay.readers import open_log
from dsreplay.readers.mcapfile import MAX_CHUNK_BYTES, ChunkBoundError, decompress
from dsreplay.writers import write_log

ROOT = Path(__file__).resolve().parent.parent


def _chunks(path: Path) -> list[tuple[int, int, int]]:
    """(start offset, record length, message end time) of each chunk, from the summary."""
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    return [(c.chunk_start_offset, c.chunk_length, c.message_end_time)
            for c in summary.chunk_indexes]


def _library_rejects(path: Path) -> bool:
    with path.open("rb") as fh:
        try:
            for _ in make_reader(fh, validate_crcs=True).iter_messages():
                pass
        except Exception:  # the library raises its own CRC error types
            return True
    return False


@pytest.fixture(scope="module")
def plain_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An MCAP with uncompressed chunks (a flipped bit changes the data, not the framing)."""
    path = tmp_path_factory.mktemp("mcap") / "plain.mcap"
    write_log(path, robot_topics(n=6000, extras=False), mcap_compression="none")
    assert len(_chunks(path)) >= 2
    return path


def test_crc_damaged_chunk_is_reported_and_dropped(plain_mcap: Path, tmp_path: Path) -> None:
    start, length, _end = _chunks(plain_mcap)[0]
    data = bytearray(plain_mcap.read_bytes())
    data[start + length // 2] ^= 0x08  # inside a payload: still parses, values change
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    assert _library_rejects(bad) and not _library_rejects(plain_mcap)
    with open_log(plain_mcap) as log:
        full = log.read("/robot/ee_pose", "pose").n
    with open_log(bad) as log:
        s = log.read("/robot/ee_pose", "pose")
        warnings = [*log.warnings, *s.stats.warnings]
    assert any(f"chunk at byte {start} fails its CRC check" in w for w in warnings), warnings
    with bad.open("rb") as fh:  # the library's count of what the damaged chunk held
        reader = make_reader(fh)
        in_chunk = sum(1 for _s, ch, m in reader.iter_messages(topics=["/robot/ee_pose"])
                       if m.log_time <= _chunks(plain_mcap)[0][2] and ch.topic)
    assert s.n == full - in_chunk


def _zeros_zstd(n: int) -> bytes:
    cobj = zstandard.ZstdCompressor(level=1).compressobj()
    block = bytes(1 << 20)
    parts = [cobj.compress(block) for _ in range(n >> 20)]
    return b"".join([*parts, cobj.flush()])


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _string(s: str) -> bytes:
    return struct.pack("<I", len(s)) + s.encode()


def _bomb_mcap(path: Path, usize: int, payload: bytes) -> None:
    body = (struct.pack("<QQQI", 0, 1, usize, 0) + _string("zstd")
            + struct.pack("<Q", len(payload)) + payload)
    path.write_bytes(b"\x89MCAP0\r\n" + _record(0x01, _string("ros2") + _string("bomb"))
                     + _record(0x06, body))


def test_decompression_stops_at_the_declared_size() -> None:
    bomb = _zeros_zstd(64 << 20)  # 64 MiB of zeros in a few KB
    assert len(bomb) < 1 << 16
    with pytest.raises(ChunkBoundError, match="inflates past"):
        decompress("zstd", bomb, 1 << 20)
    with pytest.raises(ChunkBoundError, match="MiB a chunk may hold"):
        decompress("zstd", bomb, MAX_CHUNK_BYTES + 1)
    assert len(decompress("zstd", bomb, 64 << 20)) == 64 << 20  # honest sizes still work
    import lz4.frame  # type: ignore[import-untyped]

    lz = lz4.frame.compress(bytes(8 << 20))
    with pytest.raises(ChunkBoundError):
        decompress("lz4", lz, 1 << 20)


def test_a_zstd_bomb_chunk_costs_no_memory(tmp_path: Path) -> None:
    """A 1.28 GB-inflating chunk declared as 1 MiB: refused, peak memory barely moves."""
    path = tmp_path / "bomb.mcap"
    _bomb_mcap(path, 1 << 20, _zeros_zstd(1280 << 20))
    code = ("import resource, sys; from dsreplay.readers import open_log\n"
            "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
            "try:\n    log = open_log(sys.argv[1], allow_empty=True); w = log.warnings\n"
            "except Exception as e:\n    w = [str(e)]\n"
            "after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
            "print((after - before) // 1024); print(' | '.join(w))")
    r = subprocess.run([sys.executable, "-c", code, str(path)], check=False, cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    grew_mb, notes = r.stdout.splitlines()[:2]
    assert int(grew_mb) < 100, r.stdout
    assert "inflates past its declared 1048576 bytes" in notes, notes


def test_message_index_cut_short_is_rewalked(tmp_path: Path) -> None:
    log_path = tmp_path / "k.mcap"
    r = subprocess.run([sys.executable, "-m", "dsreplay", "simulate", "--engine", "kinematic",
                        "--duration", "20", "--log-rate", "100", "--out", str(log_path), "-q"],
                       check=False, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    chunks = _chunks(log_path)
    assert len(chunks) >= 2
    start, length, end_time = chunks[0]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log_path.read_bytes()[: start + length + 40])  # inside its message index
    with log_path.open("rb") as fh:
        truth = sum(1 for _s, _c, m in make_reader(fh).iter_messages(topics=["/lwr/ee_pose"])
                    if m.log_time <= end_time)
    with open_log(cut) as log:
        s = log.read("/lwr/ee_pose", "pose")
    assert truth > 1000 and s.n == truth
    assert np.all(np.diff(s.t) > 0)
