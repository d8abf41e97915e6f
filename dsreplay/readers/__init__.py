"""Readers: open ROS 1/2 bags, MCAP files and tables, and read topics as time series.

``open_log(path)`` detects the format and returns a :class:`Log`; ``Log.read(topic, kind)``
returns a :class:`Series` (absolute times, values, columns, provenance and read statistics).
This layer imports nothing from dsreplay but :mod:`dsreplay.errors`.
"""

from dsreplay.readers.errors import (
    ChildFrameError,
    DecodeError,
    EmptyLogError,
    EmptyStreamError,
    FieldPathError,
    LogFormatError,
    LogWriteError,
    TopicNotFoundError,
    UnsupportedEncodingError,
)
from dsreplay.readers.log import METADATA_TOPIC, Log, ReadRequest, open_log
from dsreplay.readers.model import (
    POSE_COLUMNS,
    TWIST_COLUMNS,
    WRENCH_COLUMNS,
    Kind,
    ReadStats,
    Series,
    TimeSource,
    TopicInfo,
    kinds_for,
    natural_kind,
    normalise_msgtype,
)

__all__ = [
    "METADATA_TOPIC",
    "POSE_COLUMNS",
    "TWIST_COLUMNS",
    "WRENCH_COLUMNS",
    "ChildFrameError",
    "DecodeError",
    "EmptyLogError",
    "EmptyStreamError",
    "FieldPathError",
    "Kind",
    "Log",
    "LogFormatError",
    "LogWriteError",
    "ReadRequest",
    "ReadStats",
    "Series",
    "TimeSource",
    "TopicInfo",
    "TopicNotFoundError",
    "UnsupportedEncodingError",
    "kinds_for",
    "natural_kind",
    "normalise_msgtype",
    "open_log",
]
