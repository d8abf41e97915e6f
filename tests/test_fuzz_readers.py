"""Fuzz: truncated, bit-flipped and spliced logs raise only dsreplay errors and never hang."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from conftest_readers import log_path, write_robot_log
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dsreplay.errors import DsreplayError
from dsreplay.readers import ChildFrameError, natural_kind, open_log
from dsreplay.streams.load import load_streams

FUZZ_FORMATS = ("mcap", "ros1", "ros2-mcap", "ros2-sqlite3")


def _storage(path: Path) -> Path:
    """The file holding the bytes: the log itself, or the storage file of a bag folder."""
    if path.is_dir():
        return next(p for p in sorted(path.iterdir()) if p.suffix in (".mcap", ".db3"))
    return path


@pytest.fixture(scope="module")
def originals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, bytes, bytes]]:
    """Per format: the log path and the bytes of two different small logs."""
    root = tmp_path_factory.mktemp("fuzz")
    out = {}
    for fmt in FUZZ_FORMATS:
        a = write_robot_log(root, fmt, name="a", n=40, seed=1)
        b = write_robot_log(root, fmt, name="b", n=25, seed=2, extras=False)
        out[fmt] = (a, _storage(a).read_bytes(), _storage(b).read_bytes())
    return out


def _exercise(path: Path) -> None:
    """Everything a user does with a log; only dsreplay errors may come out."""
    try:
        log = open_log(path)
    except DsreplayError:
        return
    with log:
        _ = (log.topics, log.metadata, log.duration, log.warnings)
        for t in log.topics:
            kind = natural_kind(t.msgtype)
            if kind is None:
                continue
            try:
                log.read(t.topic, kind)
                log.read(t.topic, kind, decoder="reference", time_source="log")
            except ChildFrameError:
                pass
            except DsreplayError as err:
                assert "unexpected" not in str(err), str(err)
    try:
        load_streams(path)
    except DsreplayError as err:
        assert "unexpected" not in str(err), str(err)


def _mutated(tmp: Path, fmt: str, orig: Path, data: bytes) -> Path:
    """A copy of ``orig`` whose storage bytes are ``data``."""
    target = log_path(tmp, fmt, "m")
    if target.exists():
        shutil.rmtree(target) if target.is_dir() else target.unlink()
    if orig.is_dir():
        shutil.copytree(orig, target)
        _storage(target).write_bytes(data)
    else:
        target.write_bytes(data)
    return target


# DSREPLAY_FUZZ_EXAMPLES=1000 for a long run; the default keeps the test near 20 s.
FUZZ = settings(max_examples=int(os.environ.get("DSREPLAY_FUZZ_EXAMPLES", "40")),
                deadline=None, database=None, derandomize=True,  # the same cases every run
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


@pytest.mark.timeout(60)
@pytest.mark.parametrize("fmt", FUZZ_FORMATS)
@FUZZ
@given(data=st.data())
def test_damaged_logs_raise_only_dsreplay_errors(
        originals: dict[str, tuple[Path, bytes, bytes]], tmp_path: Path, fmt: str,
        data: st.DataObject) -> None:
    orig, a, b = originals[fmt]
    kind = data.draw(st.sampled_from(["truncate", "flip", "splice"]))
    if kind == "truncate":
        cut = data.draw(st.integers(0, len(a) - 1))
        blob = a[:cut]
    elif kind == "flip":
        buf = bytearray(a)
        for pos in data.draw(st.lists(st.integers(0, len(a) - 1), min_size=1, max_size=8)):
            buf[pos] ^= 1 << data.draw(st.integers(0, 7))
        blob = bytes(buf)
    else:
        i = data.draw(st.integers(0, len(a)))
        j = data.draw(st.integers(0, len(b)))
        blob = a[:i] + b[j:]
    _exercise(_mutated(tmp_path, fmt, orig, blob))
