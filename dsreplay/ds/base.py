"""Parameterized dynamical systems f(x; Theta) and tasks built from them (Sec. II-B).

A :class:`DynamicalSystem` is a vector field evaluated vectorised over many points and many
parameter sets at once: ``ds(x, theta)`` broadcasts ``x[..., m]`` against ``theta[..., q]`` so
that the adaptation law evaluates all 2q+1 perturbed parameter sets at all K window points in
one call. A :class:`Task` strings one or more DS instances ("modes") together over a single
parameter vector with a switching rule (pick -> via -> place -> via for pick-and-place).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dsreplay.ds import _kernels
from dsreplay.ds.params import Parameters
from dsreplay.errors import ConfigError

Array = NDArray[Any]

Switching = Literal["none", "attractor"]


def compiled_ready() -> bool:
    """The compiled loops of :mod:`dsreplay.ds._compiled` cost no start-up here: numba is in
    the process already, or the kernels compiled ahead of time are loaded
    (:mod:`dsreplay.aot`; no numba). Elsewhere (the configuration, ``report``, a process
    without either) the numpy formulas run."""
    import sys

    if "numba" in sys.modules:
        return True
    from dsreplay import aot

    return aot.enabled()


def limit_norm(v: Array, limit: float) -> Array:
    """Clip the norm of the last axis of ``v`` to ``limit`` (the paper's 0.2 m/s).

    Complex-safe (for complex-step differentiation): the comparison uses the real part.
    """
    if not np.isfinite(limit):
        return v
    return np.asarray(v * _kernels.speed_scale(np.sum(v * v, axis=-1, keepdims=True), limit))


class DynamicalSystem(ABC):
    """A parameterized DS f(x; Theta): R^m -> R^m (Eq. 3 for the transformed built-ins).

    Subclasses set :attr:`param_names` and :attr:`dim` and implement :meth:`__call__`, which
    must broadcast: ``x`` of shape (..., dim) and ``theta`` of shape (..., len(param_names))
    give (..., dim). Plain numpy ufuncs broadcast by themselves; keep the arithmetic
    complex-safe (no ``abs``/``maximum`` on values) if you want complex-step gradient checks.

    Register your own with :func:`dsreplay.ds.register_ds` to use it from the CLI.
    """

    #: Short name used in configs and reports.
    name: ClassVar[str] = "ds"
    param_names: tuple[str, ...]
    dim: int

    @abstractmethod
    def __call__(self, x: Array, theta: Array) -> Array:
        """Desired velocity f(x; theta), broadcast over leading axes."""

    def canonical(self, theta: ArrayLike) -> NDArray[np.float64]:
        """A canonical representative of theta (same vector field); identity by default."""
        return np.asarray(theta, dtype=np.float64).copy()

    def constants(self) -> dict[str, float]:
        """The DS's fixed constants, for reports."""
        return {}

    def compiled_kernel(self) -> int | None:
        """The kind of :mod:`dsreplay.ds._kernels` that computes exactly this DS, or None
        (a DS of your own, or a subclass of a built-in: the vectorised path)."""
        return None


@dataclass(frozen=True)
class Mode:
    """One DS instance of a task and where its parameters sit in the task's Theta."""

    name: str
    ds: DynamicalSystem
    index: tuple[int, ...]


@dataclass(frozen=True)
class Task:
    """A set of DS modes over one parameter vector, cycled by a switching rule.

    Attributes:
        kind: registry name ("polishing", "pickplace", or a user DS).
        modes: the DS instances; ``modes[i].index`` selects its parameters from Theta.
        cycle: order in which modes run, e.g. (pick, via, place, via) as mode indices.
        parameters: names, init, bounds and adapt flags of the whole Theta.
        switching: ``"none"`` (one DS) or ``"attractor"``: move to the next mode when
            ||x - xbar|| < switch_radius and ||F_ext|| < force_threshold (the paper's
            post-condition), xbar being the active mode's parameters.
        switch_radius: delta_p of Sec. II-B-2 [m].
        axes: the position axes the DS lives on.
    """

    kind: str
    modes: tuple[Mode, ...]
    cycle: tuple[int, ...]
    parameters: Parameters
    switching: Switching = "none"
    switch_radius: float = 0.05
    axes: tuple[str, ...] = ("x", "y")
    settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        dims = {m.ds.dim for m in self.modes}
        if len(dims) != 1:
            raise ConfigError("task", f"all modes must share one dimension, got {dims}")
        if len(self.axes) != self.dim:
            raise ConfigError("streams.axes", f"task {self.kind!r} needs {self.dim} axes, "
                              f"got {list(self.axes)}")
        if not self.cycle or any(not 0 <= c < len(self.modes) for c in self.cycle):
            raise ConfigError("task.cycle", f"invalid mode cycle {self.cycle}")

    @property
    def dim(self) -> int:
        return self.modes[0].ds.dim

    @property
    def param_names(self) -> tuple[str, ...]:
        return self.parameters.names

    @property
    def p(self) -> int:
        return self.parameters.p

    @property
    def mode_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.modes)

    @property
    def ds_kinds(self) -> tuple[str, ...]:
        """The kind (``DynamicalSystem.name``) of each mode's DS: what the task is made of."""
        return tuple(m.ds.name for m in self.modes)

    @property
    def kernel(self) -> int | None:
        """The compiled kernel all modes share (``dsreplay.ds._kernels.POLISHING`` or
        ``ATTRACTOR``), or None: the law then runs on the vectorised reference path."""
        kinds = {m.ds.compiled_kernel() for m in self.modes}
        return kinds.pop() if len(kinds) == 1 else None

    def default_parameters(self) -> Parameters:
        return self.parameters

    def with_parameters(self, parameters: Parameters) -> Task:
        if parameters.names != self.parameters.names:
            raise ConfigError("task.params", f"expected parameters {self.param_names}, got "
                              f"{parameters.names}")
        return Task(self.kind, self.modes, self.cycle, parameters, self.switching,
                    self.switch_radius, self.axes, self.settings)

    def velocity(self, x: Array, theta: Array, mode: int = 0) -> Array:
        """f(x; Theta) of mode ``mode``; ``theta`` is the whole task vector (..., p)."""
        m = self.modes[mode]
        return m.ds(np.asarray(x), np.asarray(theta)[..., list(m.index)])

    def velocity_modes(self, x: Array, theta: Array, modes: NDArray[np.int_]) -> Array:
        """f at each sample with its own mode: x (N, m), theta (N, p) or (p,), modes (N,)."""
        x = np.asarray(x)
        theta = np.asarray(theta)
        modes = np.asarray(modes)
        if modes.size and np.all(modes == modes[0]):
            return self.velocity(x, theta, int(modes[0]))
        theta = np.broadcast_to(theta, (x.shape[0], self.p))
        out = np.zeros(x.shape, dtype=np.result_type(x, theta))
        for i in np.unique(modes):
            sel = modes == i
            out[sel] = self.velocity(x[sel], theta[sel], int(i))
        return out

    def next_step(self, step: int, x: Array, theta: Array, force_norm: float,
                  force_threshold: float) -> int:
        """Position in :attr:`cycle` after checking the switching post-condition."""
        if self.switching == "none" or len(self.cycle) == 1:
            return step
        mode = self.modes[self.cycle[step]]
        target = np.asarray(theta)[list(mode.index)]
        dist = float(np.linalg.norm(np.asarray(x) - target))
        if _kernels.switches(dist, force_norm, self.switch_radius, force_threshold):
            return (step + 1) % len(self.cycle)
        return step

    def canonical(self, theta: ArrayLike) -> NDArray[np.float64]:
        """Theta with each mode's parameters in canonical form."""
        out = np.asarray(theta, dtype=np.float64).copy()
        for m in self.modes:
            out[list(m.index)] = m.ds.canonical(out[list(m.index)])
        return out

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "axes": list(self.axes),
            "modes": [m.name for m in self.modes],
            "cycle": [self.modes[c].name for c in self.cycle],
            "switching": self.switching,
            "switch_radius": self.switch_radius,
            "constants": {m.name: m.ds.constants() for m in self.modes},
            "params": self.parameters.as_dict(),
        }


def single_mode_task(kind: str, ds: DynamicalSystem, parameters: Parameters,
                     axes: Sequence[str]) -> Task:
    """A task with one DS and no switching (polishing, most user systems)."""
    return Task(kind, (Mode(kind, ds, tuple(range(len(ds.param_names)))),), (0,),
                parameters, "none", 0.0, tuple(axes))
