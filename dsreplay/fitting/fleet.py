"""A fleet of logs: ``dsreplay fit LOG [LOG ...]`` (or a folder, or a quoted glob).

Every log is a full :func:`~dsreplay.fitting.pipeline.fit` with its own result folder,
run locally in worker processes or on a Dask cluster (``executor="dask"`` and a scheduler
address, as ``dsreplay sweep`` does). The job run per log (fit + write its folder) is passed
in as ``job``, a picklable top-level function of a later layer
(:func:`dsreplay.outputs.results.fleet_job`). A log that fails is reported with its error
and does not stop the others. :func:`dataset_rows` turns the summaries into the dataset
table: one row per segment (a failed log, or one without segments, gets one row).
"""

from __future__ import annotations

import contextlib
import functools
import glob
import json
import os
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dsreplay.errors import ConfigError

LOG_SUFFIXES = (".mcap", ".bag", ".db3", ".csv", ".parquet")

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class FleetOptions:
    """What every log of the fleet is fitted with (the ``fit`` command's options)."""

    config_layers: tuple[Mapping[str, Any], ...] = ()
    task: str | None = None
    sets: Mapping[str, Any] = field(default_factory=dict)
    report: bool = True
    command: tuple[str, ...] = ()


def _is_bag_folder(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").exists()


def _logs_in(folder: Path) -> list[Path]:
    """Log files and ROS 2 bag folders under ``folder`` (not the files inside a bag)."""
    out: list[Path] = []
    for p in sorted(folder.iterdir()):
        if p.name.startswith("."):
            continue
        if _is_bag_folder(p):
            out.append(p)
        elif p.is_dir():
            out.extend(_logs_in(p))
        elif p.suffix.lower() in LOG_SUFFIXES:
            out.append(p)
    return out


def expand_logs(items: Iterable[str | Path]) -> list[Path]:
    """The logs named by ``items``: files and bag folders as given, a folder's logs, a
    glob's matches (``*``, ``?``, ``[``), in order, each once. A name that matches nothing
    is kept (its fit fails and is reported in the table)."""
    out: list[Path] = []
    for item in items:
        text = str(item)
        p = Path(text)
        if any(c in text for c in "*?[") and not p.exists():
            found = [Path(m) for m in sorted(glob.glob(text, recursive=True))]
            if not found:
                raise ConfigError("LOG", f"{text!r} matches no file")
            for m in found:
                out.extend(_logs_in(m) if m.is_dir() and not _is_bag_folder(m) else [m])
        elif p.is_dir() and not _is_bag_folder(p):
            inside = _logs_in(p)
            if not inside:
                raise ConfigError("LOG", f"{p} holds no logs ({', '.join(LOG_SUFFIXES)} "
                                  "files or ROS 2 bag folders)")
            out.extend(inside)
        else:
            out.append(p)
    seen: set[Path] = set()
    unique = []
    for p in out:
        key = p.resolve() if p.exists() else p
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def is_fleet(items: Sequence[str | Path]) -> bool:
    """Several logs, a folder that is not a bag, or a glob."""
    if len(items) > 1:
        return True
    p = Path(str(items[0])) if items else None
    return p is not None and ((p.is_dir() and not _is_bag_folder(p))
                              or (any(c in str(p) for c in "*?[") and not p.exists()))


def folder_names(paths: Sequence[Path]) -> list[str]:
    """One result folder name per log: its name without the suffix, made unique with the
    parent folders' names where two logs share a name."""
    def stem(p: Path) -> str:
        name = p.name
        for suffix in LOG_SUFFIXES:
            if name.lower().endswith(suffix):
                name = name[: -len(suffix)]
        return name or "log"

    names = [stem(p) for p in paths]
    depth = 0
    while len(set(names)) < len(names) and depth < 8:
        depth += 1
        counts = {n: names.count(n) for n in names}
        names = [("_".join([*p.parts[-1 - depth:-1], stem(p)]) if counts[n] > 1 else n)
                 for p, n in zip(paths, names, strict=True)]
    if len(set(names)) < len(names):
        names = [f"{i:03d}_{n}" for i, n in enumerate(names)]
    return names


@dataclass
class FleetResult:
    """Per log, in input order: the job's summary (``status`` "ok" or "failed")."""

    summaries: list[dict[str, Any]]

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [s for s in self.summaries if s.get("status") != "ok"]


Job = Callable[[str, str, FleetOptions], dict[str, Any]]


def run_fleet(paths: Sequence[Path], out_root: str | Path, job: Job,
              options: FleetOptions | None = None, *, executor: str = "local",
              scheduler: Any = None, workers: int = 2,
              progress: Progress | None = None, tune: bool = True,
              warm: bool = False) -> FleetResult:
    """Run ``job(log, out_dir, options)`` for every log, ``out_dir`` = ``out_root/<name>``.

    ``executor``: ``"local"`` (``workers`` processes; ``workers <= 1``: in this process) or
    ``"dask"`` (a ``dask.distributed`` cluster at ``scheduler``, an address or a Client;
    the workers must see the logs and ``out_root`` at the same paths, e.g. a shared disk).
    ``tune`` (Dask): :func:`worker_plugin` is registered on the cluster for the run (each
    worker's profiler paused, its malloc thresholds set; with ``warm``, warmed once before
    the first log: off by default, as it costs more CPU than the first log's imports it
    replaces, 0.2-0.4 s a worker, and on a cold numba cache compiles the synthetic log's
    kernels too, which the fleet's logs may not use).
    """
    opts = options or FleetOptions()
    root = Path(out_root)
    names = folder_names(list(paths))
    todo = [(str(p), str(root / n)) for p, n in zip(paths, names, strict=True)]
    results: list[dict[str, Any] | None] = [None] * len(todo)
    done = 0

    def collect(i: int, summary: dict[str, Any]) -> None:
        nonlocal done
        results[i] = summary
        done += 1
        if progress:
            progress(f"{done}/{len(todo)} logs", done / max(1, len(todo)))

    if executor == "dask":
        if scheduler is None:
            raise ConfigError("--scheduler", "--executor dask needs a scheduler address")
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed

        client = scheduler if isinstance(scheduler, Client) else Client(scheduler)  # type: ignore[no-untyped-call]
        try:
            with tuned_workers(client, job, opts, warm=warm, tune=tune):
                futures = [client.submit(json_job, job, log, out, opts,
                                         key=f"dsreplay-fit-{i}-{out}", pure=False)
                           for i, (log, out) in enumerate(todo)]
                index = {f.key: i for i, f in enumerate(futures)}
                for fut in dask_completed(futures):  # type: ignore[no-untyped-call]
                    i = index[fut.key]
                    try:
                        collect(i, json.loads(fut.result()))
                    except Exception as err:  # a worker died: the log is reported, not fatal
                        collect(i, _failure(todo[i], err))
        finally:
            if not isinstance(scheduler, Client):
                client.close()  # type: ignore[no-untyped-call]
    elif executor == "local":
        if workers <= 1 or len(todo) == 1:
            for i, (log, out) in enumerate(todo):
                collect(i, job(log, out, opts))
        else:
            with ProcessPoolExecutor(min(workers, len(todo)), mp_context=_mp_context()) as pool:
                futs = {pool.submit(job, log, out, opts): i for i, (log, out) in
                        enumerate(todo)}
                for fut in as_completed(futs):
                    i = futs[fut]
                    try:
                        collect(i, fut.result())
                    except Exception as err:  # the worker process died (memory, signal)
                        collect(i, _failure(todo[i], err))
    else:
        raise ConfigError("--executor", f"must be local or dask, got {executor!r}")
    return FleetResult([r if r is not None else _failure(t, RuntimeError("not run"))
                        for r, t in zip(results, todo, strict=True)])


#: The prefix of the names the fleet's worker plugin is registered under (one name per run,
#: so that two runs on one cluster do not remove each other's plugin; a second run's warm-up
#: is a no-op in a worker already warmed).
PLUGIN_NAME = "dsreplay-fleet"

#: The synthetic log a worker's warm-up fits: seconds and rate [Hz].
WARM_SECONDS, WARM_RATE = 4.0, 500.0

_WARMED: dict[tuple[str, str, bool], float] = {}
"""This process's warm-ups, by (job module, job name, report): their seconds."""
_WARM_LOCK = threading.Lock()


def warm_log(path: Path) -> Path:
    """A short synthetic MCAP log at ``path``: pose and wrench at :data:`WARM_RATE` on a slow
    circle, a 20 N push over its middle half (one interaction segment)."""
    import numpy as np

    from dsreplay.writers import TopicData, write_log

    n = int(WARM_SECONDS * WARM_RATE)
    t = 1_700_000_000.0 + np.arange(n) / WARM_RATE
    s = np.arange(n) / WARM_RATE
    position = np.stack([-0.45 + 0.12 * np.cos(s), 0.05 + 0.09 * np.sin(s),
                         np.full(n, 0.1)], 1)
    position += np.random.default_rng(0).normal(0, 2e-4, position.shape)
    force = np.zeros((n, 3))
    force[n // 4: 3 * n // 4, 2] = -20.0
    return write_log(path, [
        TopicData("/warm/pose", "geometry_msgs/msg/PoseStamped", t, {"position": position},
                  "base"),
        TopicData("/warm/wrench", "geometry_msgs/msg/WrenchStamped", t,
                  {"force": force, "torque": np.zeros((n, 3))}, "base")])


def warm_worker(job: Job, options: FleetOptions | None = None) -> float:
    """Run ``job`` once on :func:`warm_log` in a temporary folder, so that this process has
    imported every module and loaded every compiled kernel a fit and its outputs use before
    its first real log (numba's on-disk cache; nothing compiles unless it is cold). Once per
    process and (job, ``options.report``); best effort (a failure is left to the real logs).
    Returns the seconds it took (0 when already done)."""
    opts = options or FleetOptions()
    key = (getattr(job, "__module__", ""), getattr(job, "__qualname__", repr(job)),
           opts.report)
    with _WARM_LOCK:
        if key in _WARMED:
            return 0.0
        t0 = time.perf_counter()
        # the fit's own options but not its configuration: the synthetic log is polishing
        warm_opts = FleetOptions(report=opts.report, command=("dsreplay", "warm-up"))
        with contextlib.suppress(Exception), tempfile.TemporaryDirectory(
                prefix="dsreplay-warm-") as tmp:
            job(str(warm_log(Path(tmp) / "warm.mcap")), str(Path(tmp) / "out"), warm_opts)
        _WARMED[key] = time.perf_counter() - t0
        return _WARMED[key]


#: glibc's mallopt parameters, and the thresholds a fleet's Dask worker runs with: arrays
#: up to 4 MiB from the heap, which is trimmed past 8 MiB free at its top.
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_ARENA_MAX = -1, -3, -8
FLEET_MMAP_THRESHOLD, FLEET_TRIM_THRESHOLD = 4 << 20, 8 << 20
_GLIBC_MMAP_THRESHOLD = 128 << 10
"""glibc's initial mmap threshold, fixed once any threshold is set (as Dask's is)."""
FIT_MMAP_THRESHOLD, FIT_TRIM_THRESHOLD = 64 << 20, 128 << 20
"""The thresholds of a ``dsreplay fit`` process (set by the command line): arrays up to
64 MiB from the heap, trimmed past 128 MiB free. glibc's own rule maps every block above
its dynamic threshold (at most 32 MiB) anew and unmaps it on free, so each of the hour
log's many 14-43 MB temporaries is a fresh, zeroed mapping: 225-255 k page faults and
1.4-2.7 s of system time per fit, against 138-147 k and 0.6-0.8 s with these, for 90-140 MB
more peak RSS (1.28-1.33 GB). Blocks above 64 MiB (an 8 h log's arrays) are mapped as before."""


def malloc_thresholds(mmap_threshold: int, trim_threshold: int, *, arenas: int = 0) -> bool:
    """Set glibc's ``M_MMAP_THRESHOLD`` and ``M_TRIM_THRESHOLD`` (mallopt(3)) in this
    process, and with ``arenas`` > 0 ``M_ARENA_MAX``; False where there is no glibc mallopt
    or it refused. One arena (a fit: its threads' tables, envelopes and Parquet buffers
    from the one heap the thresholds keep, not fresh arenas of their own): peak RSS on the
    hour 1.01-1.03 -> 0.91 GB, page faults 127-130 k -> 95-107 k, system time 0.1-0.2 s
    less, user time the same (H28, interleaved)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    ok = bool(mallopt(M_MMAP_THRESHOLD, mmap_threshold)) and bool(
        mallopt(M_TRIM_THRESHOLD, trim_threshold))
    return ok and (arenas <= 0 or bool(mallopt(M_ARENA_MAX, arenas)))


@contextlib.contextmanager
def tuned_workers(client: Any, job: Job | None = None, options: FleetOptions | None = None,
                  *, warm: bool = False, tune: bool = True) -> Iterator[str | None]:
    """:func:`worker_plugin` registered on ``client``'s cluster for the ``with`` block (every
    worker, and any that joins meanwhile) under a name of its own (:data:`PLUGIN_NAME` and a
    random suffix: two runs on one cluster do not remove each other's), then unregistered:
    the workers' profilers run again and their thresholds are Dask's (a shared cluster is
    left as found). Yields the name, or None when ``tune`` is False or the registration failed
    (best effort: the work runs without it)."""
    name: str | None = None
    if tune:
        candidate = f"{PLUGIN_NAME}-{uuid.uuid4().hex[:12]}"
        with contextlib.suppress(Exception):
            client.register_plugin(worker_plugin(job, options, warm=warm), name=candidate)
            name = candidate
    try:
        yield name
    finally:
        if name is not None:
            with contextlib.suppress(Exception):
                client.unregister_worker_plugin(name)


def worker_plugin(job: Job | None = None, options: FleetOptions | None = None, *,
                  warm: bool = False) -> Any:
    """A Dask ``WorkerPlugin`` for a fleet run or a sweep (``job`` None: nothing to warm), on
    each worker (and any that joins later):

    - its statistical profiler paused (``distributed.worker.profile``: it samples the running
      task's stack every 10 ms);
    - where the nanny started it with ``MALLOC_TRIM_THRESHOLD_`` (Dask's default, 64 KiB):
      that setting also fixes glibc's mmap threshold at 128 KiB, so every array above it is
      mapped and unmapped anew (ten times the page faults of a plain process: 0.8-1.1 s more
      system time per 50 short logs); :data:`FLEET_MMAP_THRESHOLD` and
      :data:`FLEET_TRIM_THRESHOLD` instead;
    - with ``warm``, :func:`warm_worker` run in the worker's thread pool (the event loop keeps
      answering).

    On removal the profiler runs again and the thresholds are Dask's again."""
    from distributed.diagnostics.plugin import WorkerPlugin

    if warm and job is None:
        raise ValueError("worker_plugin(warm=True) needs the job to warm the workers with")

    class FleetPlugin(WorkerPlugin):  # type: ignore[misc]
        idempotent = False

        def __init__(self) -> None:
            self.job, self.options, self.warm = job, options, warm
            self.seconds = 0.0

        def __reduce__(self) -> Any:  # sent to the workers as its arguments
            return functools.partial(worker_plugin, warm=self.warm), (self.job, self.options)

        async def setup(self, worker: Any) -> None:
            import asyncio

            tune_worker(worker)
            if self.warm and self.job is not None:
                loop = asyncio.get_running_loop()
                self.seconds = await loop.run_in_executor(None, warm_worker, self.job,
                                                          self.options)

        def teardown(self, worker: Any) -> None:
            untune_worker(worker)

    return FleetPlugin()


@dataclass
class _Tuning:
    """What :func:`tune_worker` changed in one worker, and how many fleet runs hold it."""

    runs: int = 0
    paused: list[str] = field(default_factory=list)
    trim: int | None = None


_TUNED: dict[int, _Tuning] = {}
"""Per worker (``id`` of the Dask ``Worker``) of this process: its tuning's holders."""


def tune_worker(worker: Any) -> None:
    """Pause ``worker``'s profiler and set its malloc thresholds (see :func:`worker_plugin`)
    for one more fleet run: the first run to hold the worker changes it, later ones count."""
    state = _TUNED.setdefault(id(worker), _Tuning())
    state.runs += 1
    if state.runs > 1:
        return
    for name in ("profile", "profile-cycle"):
        pc = worker.periodic_callbacks.get(name)
        if pc is not None and pc.is_running():
            pc.stop()
            state.paused.append(name)
    trim = os.environ.get("MALLOC_TRIM_THRESHOLD_", "")
    if trim.isdigit() and malloc_thresholds(FLEET_MMAP_THRESHOLD, FLEET_TRIM_THRESHOLD):
        state.trim = int(trim)


def untune_worker(worker: Any) -> None:
    """One fleet run lets go of ``worker``: the last one restores what
    :func:`tune_worker` changed (two runs on one cluster: the profiler stays paused until
    both are done)."""
    state = _TUNED.get(id(worker))
    if state is None:
        return
    state.runs -= 1
    if state.runs > 0:
        return
    del _TUNED[id(worker)]
    for name in state.paused:
        pc = worker.periodic_callbacks.get(name)
        if pc is not None and not pc.is_running():
            pc.start()
    if state.trim is not None:
        malloc_thresholds(_GLIBC_MMAP_THRESHOLD, state.trim)


def json_job(job: Job, log: str, out_dir: str, options: FleetOptions) -> str:
    """``job``'s summary as one JSON string: what a Dask worker sends back (the scheduler
    and the worker's event loop then size and frame one string, not a nested dict of the
    segments: about 20 ms less of the worker's CPU per log)."""
    return json.dumps(job(log, out_dir, options))


def _mp_context() -> Any:
    """``fork`` when this process runs one thread and the platform has it, else ``spawn``."""
    import multiprocessing
    import threading

    if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


def _failure(item: tuple[str, str], err: BaseException) -> dict[str, Any]:
    return {"log": item[0], "out": item[1], "status": "failed",
            "error": f"{type(err).__name__}: {str(err)[:300]}", "results": None}


def dataset_rows(summaries: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The dataset table: one row per segment of every log (log, t_start, t_end, Theta_end,
    Theta*, its 95 % half-widths, convergence, PE); failed logs and logs without segments
    get one row with ``segment`` = -1 and the error."""
    rows: list[dict[str, Any]] = []
    for s in summaries:
        base = {"log": s.get("log"), "out": s.get("out"), "status": s.get("status"),
                "error": s.get("error", "")}
        res = s.get("results") or {}
        segs = res.get("segments") or []
        if s.get("status") != "ok" or not segs:
            rows.append({**base, "segment": -1, "format": (res.get("input") or {}).get(
                "format"), "task": (res.get("task") or {}).get("kind")})
            continue
        names = list(res.get("param_names") or [])
        for k, seg in enumerate(segs):
            pe = seg.get("pe") or {}
            row: dict[str, Any] = {
                **base, "segment": k, "format": (res.get("input") or {}).get("format"),
                "task": (res.get("task") or {}).get("kind"),
                "t_start": seg.get("t_start"), "t_end": seg.get("t_end"),
                "adapted": ",".join(seg.get("adapted") or []),
                "converged": seg.get("converged"),
                "convergence_time": seg.get("convergence_time"),
                "pe_satisfied": pe.get("satisfied"), "pe_rank": pe.get("rank"),
                "pe_min_eigenvalue": pe.get("min_eigenvalue"),
            }
            end = seg.get("theta_end") or []
            star = seg.get("theta_star") or []
            ci = seg.get("theta_star_ci") or []
            for j, n in enumerate(names):
                row[f"theta_end.{n}"] = end[j] if j < len(end) else None
                row[f"theta_star.{n}"] = star[j] if j < len(star) else None
                row[f"theta_star_ci.{n}"] = ci[j] if j < len(ci) else None
            rows.append(row)
    return rows


__all__ = ["PLUGIN_NAME", "FleetOptions", "FleetResult", "dataset_rows", "expand_logs",
           "folder_names", "is_fleet", "json_job", "run_fleet", "tuned_workers", "warm_log",
           "warm_worker", "worker_plugin"]
