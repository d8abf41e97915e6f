"""Start-up work of ``dsreplay fit`` done in a background thread while the log is read.

A fit needs numba's compiled kernels (velocity, replay; loaded from numba's on-disk cache),
scipy.linalg (the steady-state Kalman gains), scipy.special (the batch estimate's
intervals), pyarrow and rerun (the outputs). Imported on the main thread when each stage
first needs it they add up to about a second before the first result; here one daemon
thread imports them, stage by stage, while the main thread reads the log (decompression,
file reads and numpy decoding release the GIL, and a second core is there). The kernels are
loaded by running the real velocity filter and replay on a three-second synthetic log, so
exactly the signatures the fit uses are loaded (nothing compiles unless numba's cache is
cold); the stream and output stages' kernels by their modules' own ``warm()``
(:data:`STAGE_WARMERS`). With the kernels compiled ahead of time (:mod:`dsreplay.aot`) there is
nothing to load and no numba to import: the steps import the stages' modules only.

The first step (numba and the stream stage's kernels) needs no configuration: ``fit``
begins it on a thread of its own before it opens the log (:class:`ReadStep`), and the
thread waits for it. The main thread calls :meth:`Warmup.ready` before a later stage: it
waits until the thread has finished that stage's imports, so the two threads never import
the same module at the same time (no import-lock races), and a stage's time includes
whatever it still had to wait for; the stream stage, which asks for nothing, waits on the
import lock of ``dsreplay.streams._kernels`` (and numba's compiler lock) instead, holding
no other. On a long log (:data:`AFTER_READ`) the thread loads numba and the stream stage's
kernels during the read, then waits until the log is read and prepares only the analysis
and the outputs, the latter once the analysis's workers are forked; a fork waits for the
step under way (:data:`_STEP`).

Everything here is best effort: a failure is recorded and the stage imports what it needs
itself.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

STEPS = ("read", "velocity", "replay", "analysis", "tables", "outputs")
"""The stages in the order the thread prepares them; ``tables`` is the outputs' first part
(pyarrow, the output kernels: what results.json and the Parquet tables need), ``outputs``
the rest (rerun, for the recording): a caller can write the tables while rerun is imported
(``ready("tables")``, then :meth:`Warmup.join` before the views)."""

#: Modules of other stages whose ``warm()`` loads their compiled kernels (the stream
#: stage's are needed first, while the log is still being read), by step.
STAGE_WARMERS = {"read": ("dsreplay.streams._kernels",),
                 "tables": ("dsreplay.outputs._kernels",)}

#: From this many messages in the log the thread goes on after its first step (numba and the
#: stream stage's kernels, about 0.45 s of CPU, which the main thread then finds loaded when
#: the read is over) only once the log is read (:meth:`Warmup.read_done`). The later steps'
#: imports hold the GIL for about a second more (scipy, pyarrow, rerun): during a long read,
#: which hands chunks between the main thread and the readers' worker threads, every
#: hand-over then waits for the GIL (the hour's MCAP read in 3.5-5 s instead of 1.2-1.6 s,
#: same minute); a short log's read is over before that matters, and there the thread's head
#: start pays.
AFTER_READ = 200_000

#: The steps an ``after_read`` thread leaves to the main thread: their kernels are needed
#: at once after the read (handing them over costs more than loading them where they run).
MAIN_LOADS = frozenset({"velocity", "replay"})

_STEP = threading.RLock()
"""Held by the thread through each step; a fork (the analysis's worker processes) waits for
it (:func:`os.register_at_fork`), so that no child starts with an import or numba's compiler
lock half taken, and the analysis need not wait for the whole thread."""


_FORKS: list[float] = [0.0]
"""perf_counter of the latest fork of this process (0: none yet)."""

#: An ``after_read`` thread's tables step starts once the analysis has forked its workers and
#: no fork came for this long [s] (the parent then waits for them without the GIL), or when
#: the thread is joined.
FORK_QUIET_S = 0.05


def _release_step() -> None:
    _STEP.release()


def _forked() -> None:
    _FORKS[0] = time.perf_counter()
    _STEP.release()


os.register_at_fork(before=_STEP.acquire, after_in_parent=_forked,
                    after_in_child=_release_step)

#: The synthetic log the kernels are loaded on: samples and their rate [Hz].
SAMPLES, RATE = 1500, 500.0


def synthetic_streams(axes: tuple[str, ...], *, measured: bool = False) -> Any:
    """Three seconds of a slow circle with a push in the middle (for loading the kernels);
    ``measured``: with the circle's velocity as a measured one (a log with a twist)."""
    from dsreplay.streams.series import Streams

    t = np.arange(SAMPLES) / RATE
    position = np.zeros((SAMPLES, 3))
    position[:, 0] = -0.5 + 0.1 * np.cos(t)
    position[:, 1] = 0.1 * np.sin(t)
    position[:, 2] = 0.3
    velocity = None
    if measured:
        velocity = np.zeros((SAMPLES, 3))
        velocity[:, 0] = -0.1 * np.sin(t)
        velocity[:, 1] = 0.1 * np.cos(t)
    wrench = np.zeros((SAMPLES, 6))
    wrench[SAMPLES // 3: 2 * SAMPLES // 3, 0] = 20.0
    return Streams(t=t, position=position, wrench=wrench, velocity=velocity, axes=axes)


def logs_a_twist(log: Any) -> bool:
    """Whether ``log`` (a :class:`~dsreplay.readers.Log`) holds messages of a twist type: the
    fit then most likely filters a measured velocity (:attr:`Warmup.measured`)."""
    from dsreplay.readers.model import TWIST_TYPES

    return any(t.msgtype in TWIST_TYPES and t.count for t in log.topics)


def compiled_ahead() -> bool:
    """Whether the kernels run compiled ahead of time (:mod:`dsreplay.aot`): then no numba is
    imported and no kernel needs loading, only the stages' modules."""
    from dsreplay.aot import enabled

    return enabled()


BEFORE_TABLES: list[Callable[[], object]] = []
"""Run first in the tables step, by the warm-up's thread: ``dsreplay fit``'s process (one fit,
its outputs, its end) adds :func:`dsreplay.outputs.results.arrow_without_pandas` (pyarrow's
first conversion without pandas' 0.2-0.4 s import)."""


def _stage_warmers(step: str) -> None:
    """Each ``warm()`` of :data:`STAGE_WARMERS` for ``step`` that exists."""
    import importlib

    for name in STAGE_WARMERS.get(step, ()):
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        warm = getattr(module, "warm", None)
        if callable(warm):
            warm()


class ReadStep:
    """The thread's first step (numba and the stream stage's kernels, which need no
    configuration) begun on a thread of its own before the log is opened
    (:func:`start_read_step`): the log's opening and the configuration's resolution overlap
    it. :class:`Warmup` (``read_step=``) waits for it instead of doing that step itself."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="dsreplay-warmup-read",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        with _STEP:  # a fork waits for it, as for every step
            t0 = time.perf_counter()
            try:
                _stage_warmers("read")
            except Exception as exc:  # best effort: the stage imports what it needs
                self.error = exc
            finally:
                self.seconds = time.perf_counter() - t0

    def join(self, timeout: float | None = None) -> None:
        """Wait for the step to end."""
        self._thread.join(timeout)


def start_read_step() -> ReadStep:
    """:class:`ReadStep` started."""
    return ReadStep()


class Warmup:
    """The background thread; ``build_task`` and ``config`` are the fit's own.

    ``after_read``: after its first step the thread waits for :meth:`read_done` (a long log,
    :data:`AFTER_READ`). ``measured``: the log has a twist, whose measured velocity the fit
    filters (other kernels than a velocity estimated from the position). ``read_step``: the
    first step, begun before (:func:`start_read_step`).

    Attributes:
        seconds: time the thread spent on each step [s].
        errors: the exception of a step that failed, by step (the stage then does the work).
    """

    def __init__(self, config: Any, build_task: Callable[[], Any], *, views: bool,
                 after_read: bool = False, measured: bool = False,
                 read_step: ReadStep | None = None) -> None:
        self.config = config
        self.read_step = read_step
        self.after_read = after_read
        self.measured = measured
        self.build_task = build_task
        self.views = views
        self.seconds: dict[str, float] = {}
        self.errors: dict[str, BaseException] = {}
        self._done = {s: threading.Event() for s in STEPS}
        self._read_done = threading.Event()
        self._joining = threading.Event()
        self._cancelled = False
        self._t_start = time.perf_counter()
        self._streams: Any = None
        self._thread = threading.Thread(target=self._run, name="dsreplay-warmup", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        for step in STEPS:
            if self.after_read and step == "velocity":  # the read step done, during the read
                self._read_done.wait()
            if self.after_read and step == "tables":
                self._after_forks()
            if self._cancelled or (self.after_read and step in MAIN_LOADS):
                self._done[step].set()
                continue
            if step == "read" and self.read_step is not None:  # begun before the open
                self.read_step.join()
                self.seconds[step] = self.read_step.seconds
                if self.read_step.error is not None:
                    self.errors[step] = self.read_step.error
                self._done[step].set()
                continue
            with _STEP:
                t0 = time.perf_counter()
                try:
                    if step == "tables":
                        for hook in BEFORE_TABLES:
                            hook()
                    _stage_warmers(step)
                    getattr(self, f"_{step}", lambda: None)()
                except Exception as exc:  # best effort: the stage imports what it needs
                    self.errors[step] = exc
                finally:
                    self.seconds[step] = time.perf_counter() - t0
                    self._done[step].set()

    def _velocity(self) -> None:
        from dataclasses import replace

        import scipy.linalg  # noqa: F401  (the DARE of the steady-state gains)

        from dsreplay.velocity.api import fill_velocity

        velocity = self.config.velocity
        if not velocity.fast:  # filterpy's loop: nothing compiled to load, only slow
            return
        if compiled_ahead():  # nothing to load (the synthetic log's types may not be exported)
            import dsreplay.velocity._loops
            import dsreplay.velocity.steady  # noqa: F401
            return
        task = self.build_task()
        # the compiled path only (a noise estimate's optimiser is imported where it runs)
        streams = synthetic_streams(tuple(task.axes), measured=self.measured)
        self._streams = fill_velocity(streams, replace(velocity, estimate_noise=False))

    def _replay(self) -> None:
        from dsreplay.adaptation.replay import replay

        if compiled_ahead():
            import dsreplay.adaptation._fast  # noqa: F401
            return
        task = self.build_task()
        if self._streams is not None and task.kernel is not None:  # the compiled replay
            replay(task, self._streams, self.config.hyper, task.parameters)

    def _analysis(self) -> None:
        # the batch estimate's intervals and tests; its solver is numpy's (scipy.optimize, 0.4 s
        # with the scipy.spatial it imports, only where a fit stops on a bound: not here)
        import scipy.special  # noqa: F401

    def _tables(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet

        # pyarrow's own lazy import (its pandas shim, 0.2-0.4 s): pa.array of a numpy array
        # imports pandas (pyarrow asks pandas_api.is_categorical), and the tables call it
        pa.array(np.zeros(1))
        from dsreplay.fitting.pipeline import package_versions

        package_versions()

    def _outputs(self) -> None:
        if self.views:
            import rerun  # noqa: F401

    def _after_forks(self) -> None:
        """Wait until the analysis's workers are forked (:data:`FORK_QUIET_S`) or a join."""
        while not self._joining.is_set():
            last = _FORKS[0]
            if last > self._t_start and time.perf_counter() - last >= FORK_QUIET_S:
                return
            self._joining.wait(FORK_QUIET_S / 2 if last > self._t_start else 0.5)

    def read_done(self) -> None:
        """The log is read: an ``after_read`` thread goes on (see :data:`AFTER_READ`)."""
        self._read_done.set()

    def ready(self, step: str) -> float:
        """Wait until ``step``'s imports are done; the seconds waited.

        A stage that asks is past the read: an ``after_read`` thread still waiting for
        :meth:`read_done` is let go here, so a caller that never said so cannot hang. A stage
        that asks for the tables or the outputs is past the analysis too: no fork is coming,
        so the tables' step does not wait for one (a serial analysis never forks)."""
        t0 = time.perf_counter()
        self._read_done.set()
        if STEPS.index(step) > STEPS.index("analysis"):
            self._joining.set()  # what _after_forks waits for besides a fork
        self._done[step].wait()
        return time.perf_counter() - t0

    def before_analysis(self, samples: int) -> float:
        """:meth:`ready` for the analysis (``samples``: kept for the callers; a fork of the
        analysis waits for the step under way by itself); the seconds waited."""
        del samples
        return self.ready("analysis")

    def cancel(self) -> None:
        """The fit failed: the steps not begun are skipped; wait briefly for the thread."""
        self._cancelled = True
        self.join(timeout=5.0)

    def join(self, timeout: float | None = None) -> None:
        """Wait for the thread to end (all steps)."""
        self._read_done.set()
        self._joining.set()
        self._thread.join(timeout)
