"""Log writers: the simulator's output and the tests' input.

``write_log(path, topics, format=..., metadata=...)`` writes :class:`TopicData` (arrays per
topic) as an MCAP file (default), a ROS 2 bag folder (mcap or sqlite3 storage) or a ROS 1
bag, atomically. Imports only :mod:`dsreplay.readers` (types, layouts) and errors.
"""

from dsreplay.writers.log import FORMATS, LogFormat, write_log
from dsreplay.writers.topics import SUPPORTED_TYPES, TopicData

__all__ = ["FORMATS", "SUPPORTED_TYPES", "LogFormat", "TopicData", "write_log"]
