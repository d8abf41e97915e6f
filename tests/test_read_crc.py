"""The MCAP reader's CRC-32 (ISA-L's, :data:`dsreplay.readers.mcapfile.crc32`) is zlib's
checksum, and the data section's CRC is checked from the file through a reused buffer
(:func:`~dsreplay.readers.mcapfile.file_crc`) on files the ``mcap`` library writes."""

from __future__ import annotations

import os
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from dsreplay.readers import mcapfile, open_log
from dsreplay.readers.mcapfile import crc32, file_crc


def test_crc32_is_isal_and_equals_zlib() -> None:
    import isal.isal_zlib

    assert crc32 is isal.isal_zlib.crc32  # the dependency is installed and used
    rng = np.random.default_rng(7)
    for n in (0, 1, 15, 16, 17, 63, 64, 4095, 4096, 65537, (1 << 20) + 3):
        data = rng.bytes(n)
        assert crc32(data) == zlib.crc32(data), n
        assert crc32(memoryview(data)[1:]) == zlib.crc32(data[1:]), n
        assert crc32(data, 0xDEADBEEF) == zlib.crc32(data, 0xDEADBEEF), n  # running value


def test_file_crc_equals_zlib_of_the_prefix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                            ) -> None:
    monkeypatch.setattr(mcapfile, "_CRC_BLOCK", 1000)  # several blocks and a short last one
    data = np.random.default_rng(3).bytes(5321)
    path = tmp_path / "f.bin"
    path.write_bytes(data)
    fd = os.open(path, os.O_RDONLY)
    try:
        for end in (0, 1, 999, 1000, 1001, 5320, 5321):
            assert file_crc(fd, end) == zlib.crc32(data[:end]), end
        assert file_crc(fd, 9000) == zlib.crc32(data)  # past the end: what there is
    finally:
        os.close(fd)


def _write(path: Path, *, chunked: bool) -> None:
    with path.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD if chunked else CompressionType.NONE,
                   use_chunking=chunked, enable_data_crcs=True, chunk_size=4096)
        w.start(profile="", library="test")
        sid = w.register_schema("t", "jsonschema", b"{}")
        cid = w.register_channel("/a", "json", sid)
        for i in range(2000):
            w.add_message(cid, log_time=1_000 + i, publish_time=1_000 + i,
                          data=b'{"v": %d}' % i)
        w.finish()


@pytest.mark.parametrize("chunked", [False, True])
def test_data_section_crc_checked(tmp_path: Path, chunked: bool) -> None:
    path = tmp_path / "a.mcap"
    _write(path, chunked=chunked)
    with open_log(path) as log:
        assert not [w for w in log.warnings if "CRC" in w], log.warnings
        assert log.message_count == 2000
    raw = bytearray(path.read_bytes())
    at = raw.index(b'{"v": 1234}') if not chunked else len(raw) // 3
    raw[at + 6] ^= 0x01  # one bit of the data section
    path.write_bytes(bytes(raw))
    with open_log(path, allow_empty=True) as log:
        assert any("the data section" in w and "fails its CRC check" in w
                   for w in log.warnings), log.warnings
