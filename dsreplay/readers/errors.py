"""Errors raised by the readers and writers.

Each names the problem and what would fix it. All derive from :mod:`dsreplay.errors`, so the
CLI reports them as one line; a library exception escaping :mod:`dsreplay.readers` is a bug.
"""

from __future__ import annotations

from dsreplay.errors import DataError, LogError, StreamSelectionError


class LogFormatError(LogError):
    """The path is not a log dsreplay can read (unknown format, bad magic, damaged index)."""


class EmptyLogError(LogError):
    """The log is a zero-byte file or holds no messages."""


class UnsupportedEncodingError(LogError):
    """A topic uses a serialization format dsreplay cannot decode (e.g. ``wrong_format``)."""


class TopicNotFoundError(LogError):
    """A requested topic is not in the log."""


class DecodeError(LogError):
    """Messages cannot be decoded: missing or unparsable definition, or damaged payloads."""


class FieldPathError(DecodeError):
    """A ``field_path`` does not resolve in the message, or resolves to an unusable value."""


class ChildFrameError(StreamSelectionError):
    """A tf topic needs a child frame and none (or an unknown one) was given."""


class EmptyStreamError(DataError):
    """A topic has no usable samples (no messages, or all dropped as non-finite)."""


class LogWriteError(LogError):
    """A log cannot be written (bad target path, existing non-log data, I/O failure)."""


__all__ = [
    "ChildFrameError",
    "DecodeError",
    "EmptyLogError",
    "EmptyStreamError",
    "FieldPathError",
    "LogFormatError",
    "LogWriteError",
    "TopicNotFoundError",
    "UnsupportedEncodingError",
]
