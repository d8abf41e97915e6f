"""A ROS 2 bag folder replaced by a new one while the writer is killed with SIGKILL at random
moments: the path always holds a complete bag (the old one or the new one), never none."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dsreplay.readers import open_log
from dsreplay.writers import TopicData, write_log

WRITER = """
import sys
import numpy as np
from dsreplay.writers import TopicData, write_log
n = int(sys.argv[2])
while True:
    t = np.arange(n) * 0.01
    write_log(sys.argv[1], [TopicData("/p", "geometry_msgs/msg/PoseStamped", t,
                                      {"position": np.zeros((n, 3))})], format="ros2-sqlite3")
    print("w", flush=True)
"""


@pytest.mark.parametrize("fmt", ["ros2-sqlite3"])
def test_kill_9_while_replacing_a_bag_folder_leaves_a_bag(tmp_path: Path, fmt: str) -> None:
    bag = tmp_path / "bag"
    write_log(bag, [TopicData("/p", "geometry_msgs/msg/PoseStamped", np.arange(5) * 0.01,
                              {"position": np.zeros((5, 3))})], format=fmt)  # type: ignore[arg-type]
    rng = np.random.default_rng(0)
    for _ in range(8):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(bag), "2000"],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        proc.stdout.readline()  # one replacement done: the next is under way
        time.sleep(float(rng.uniform(0.0, 0.15)))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert (bag / "metadata.yaml").exists(), sorted(p.name for p in tmp_path.iterdir())
        with open_log(bag) as log:
            counts = {tp.topic: tp.count for tp in log.topics}
        assert counts.get("/p") in (5, 2000), counts
    write_log(bag, [TopicData("/p", "geometry_msgs/msg/PoseStamped", np.arange(5) * 0.01,
                              {"position": np.zeros((5, 3))})], format=fmt)  # type: ignore[arg-type]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]  # killed runs' leftovers gone
