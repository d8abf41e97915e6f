"""Benchmark of the tf composition (dsreplay/streams/tf.py), beyond decoding: one hour of tf at
500 Hz, the pose of tool0 in base_link through a moving chain of 7 links and 2 static edges.

Run as ``python benchmarks/bench_tf.py`` (``--hours``, ``--rate``, ``--repeat``).

* the common case: every moving edge stamped on one clock (robot_state_publisher) -- no
  interpolation, composition only;
* every moving edge on its own clock (offset stamps): linear + slerp interpolation per edge;
* building the tree from decoded rows (grouping, sorting, de-duplication) for the same hour;
* baseline: 1 s for the hour ("well under a second beyond decoding"); ratio = baseline / time.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from dsreplay.streams.tf import Edge, TfTree, TransformRows, build_tree

BASELINE_S = 1.0
LINKS = ["base_link", *(f"link{i}" for i in range(1, 8))]


def _tree(n: int, rate: float, own_clocks: bool) -> TfTree:
    t0 = 1_700_000_000_000_000_000
    period = round(1e9 / rate)
    rng = np.random.default_rng(0)
    edges: dict[str, Edge] = {}
    for i in range(7):
        shift = (i * period) // 8 if own_clocks else 0
        t = t0 + shift + np.arange(n, dtype=np.int64) * period
        ang = 0.4 * np.sin(2e-9 * (i + 1) * (t - t0) + i)
        axis = np.eye(3)[i % 3]
        edges[LINKS[i + 1]] = Edge(LINKS[i], LINKS[i + 1], t,
                                   np.tile([0.05 * i, 0.0, 0.12], (n, 1)),
                                   Rotation.from_rotvec(ang[:, None] * axis), False, "/tf")
    for parent, child in (("link7", "tool0"), ("tool0", "ft_sensor")):
        edges[child] = Edge(parent, child, np.array([t0], dtype=np.int64),
                            rng.normal(size=(1, 3)) * 0.05,
                            Rotation.from_rotvec(rng.normal(size=(1, 3))), True, "/tf_static")
    tree = TfTree(edges)
    tree.lookup("tool0", "base_link", edges["link1"].t_ns[:10])  # compile the kernels
    return tree


def _best(fn: Callable[[], object], repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        w0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - w0)
    return float(best)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    n = int(a.hours * 3600 * a.rate)
    print(f"tf composition, {a.hours:g} h at {a.rate:g} Hz ({n} samples), 7 moving + 2 static "
          "edges; baseline "
          f"{BASELINE_S:g} s")
    for label, own in (("one clock (no interpolation)", False),
                       ("own clocks (slerp per edge)", True)):
        tree = _tree(n, a.rate, own)
        s = _best(lambda tree=tree: tree.lookup("tool0", "base_link"), a.repeat)  # type: ignore[misc]
        print(f"  lookup tool0 in base_link, {label:<30} {s:6.3f} s   "
              f"ratio {BASELINE_S / s:5.2f}x   ({n / s / 1e6:.1f} M poses/s)")
    tree = _tree(n, a.rate, False)
    rows = TransformRows()
    for e in tree.edges.values():  # the decoded rows of that hour (as read_tf collects them)
        code = rows.code(e.parent, e.child, e.static, e.topic)
        for t, v in zip(e.t_ns.tolist(), np.column_stack([e.translation, e.quat]).tolist(),
                        strict=True):
            rows.add(t, code, tuple(v))
    s = _best(lambda: build_tree(rows), a.repeat)
    print(f"  build the tree from {len(rows.t_ns)} decoded transforms         {s:6.3f} s   "
          f"ratio {BASELINE_S / s:5.2f}x")


if __name__ == "__main__":
    main()
