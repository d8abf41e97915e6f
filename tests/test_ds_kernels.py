"""One DS definition: dsreplay/ds/_kernels.py's formulas in their numpy, compiled and task forms."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import truthgen

from dsreplay.ds import _kernels, make_task
from dsreplay.ds.base import Mode, Task
from dsreplay.ds.polishing import PolishingDS

ROOT = Path(__file__).resolve().parents[1] / "dsreplay"


def _points(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    g = np.random.default_rng(seed)
    theta = g.uniform(truthgen.LOWER, truthgen.UPPER, (n, 5))
    x = theta[:, :2] + g.normal(0.0, 0.15, (n, 2))
    return x, theta


def test_polishing_kernel_equals_an_independent_eq3() -> None:
    """The library's Eq. 3 against tests/truthgen.py's own, written apart from dsreplay."""
    x, theta = _points(500)
    task = make_task("polishing")
    np.testing.assert_allclose(task.velocity(x, theta), truthgen.field_polishing(x, theta),
                               rtol=1e-12, atol=1e-15)


def test_compiled_and_numpy_forms_agree() -> None:
    x, theta = _points(300, seed=1)
    c = (truthgen.OMEGA, truthgen.RATE, truthgen.RADIUS, truthgen.VLIM)
    vec = np.stack(_kernels.polishing(x[:, 0], x[:, 1], *theta.T, *c), axis=-1)
    one = np.array([_kernels.polishing_jit(*xi, *th, *c) for xi, th in zip(x, theta, strict=True)])
    np.testing.assert_allclose(one, vec, rtol=1e-12, atol=1e-15)


def test_complex_step_through_the_kernel() -> None:
    """The numpy form stays complex-safe: a complex step gives the central difference."""
    ds = PolishingDS()
    x = np.array([-0.43, 0.05])
    th = np.array([-0.5, 0.0, 0.1, 0.13, 0.4])
    for j in range(5):
        e = np.zeros(5)
        e[j] = 1.0
        cs = np.imag(ds(x.astype(complex), th + 1e-30j * e)) / 1e-30
        fd = (ds(x, th + 1e-6 * e) - ds(x, th - 1e-6 * e)) / 2e-6
        np.testing.assert_allclose(cs, fd, rtol=1e-5, atol=1e-8)


def test_speed_scale_clips_to_the_limit() -> None:
    v = np.array([[3.0, 4.0], [0.03, 0.04], [0.0, 0.0]])
    out = v * _kernels.speed_scale(np.sum(v * v, axis=-1, keepdims=True), 0.2)
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), [0.2, 0.05, 0.0])
    assert _kernels.speed_scale(25.0, np.inf) == 1.0


def test_one_way_to_ask_a_task_its_ds_kinds() -> None:
    pol, pp, att = make_task("polishing"), make_task("pickplace"), make_task("attractor")
    assert pol.ds_kinds == ("polishing",)
    assert pp.ds_kinds == ("attractor",) * 3
    assert (pol.kernel, pp.kernel, att.kernel) == (_kernels.POLISHING, _kernels.ATTRACTOR,
                                                    _kernels.ATTRACTOR)

    @dataclass(frozen=True)
    class Faster(PolishingDS):  # a subclass may change the field: no compiled kernel
        def __call__(self, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
            return 2 * super().__call__(x, theta)

    sub = Task("faster", (Mode("faster", Faster(), tuple(range(5))),), (0,), pol.parameters)
    assert sub.kernel is None and sub.ds_kinds == ("polishing",)


def test_switching_rule() -> None:
    assert _kernels.switches(0.01, 1.0, 0.05, 10.0)
    assert not _kernels.switches(0.01, 12.0, 0.05, 10.0)  # pushed: stay
    assert not _kernels.switches(0.06, 1.0, 0.05, 10.0)  # not there yet
    task = make_task("pickplace")
    theta = task.parameters.init
    pick = theta[list(task.modes[0].index)]
    assert task.next_step(0, pick + 0.01, theta, 1.0, 10.0) == 1
    assert task.next_step(0, pick + 0.01, theta, 11.0, 10.0) == 0


def test_each_formula_is_written_once() -> None:
    """The limit cycle's radial term and the attractor's law appear in _kernels.py only."""
    needles = ("(1.0 - radius / r)", "(1.0 - r0 / r)", "-kp * (x")
    for path in ROOT.rglob("*.py"):
        if path.name == "_kernels.py":
            continue
        text = path.read_text()
        for n in needles:
            assert n not in text, f"{n!r} written again in {path}"


def _numpy_field(ds: PolishingDS, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The vectorised formula itself (what PolishingDS computes without numba)."""
    v0, v1 = _kernels.polishing(x[..., 0], x[..., 1], *(theta[..., i] for i in range(5)),
                                ds.omega, ds.convergence_rate, ds.radius, ds.velocity_limit)
    return np.stack((v0, v1), axis=-1)


def test_compiled_field_equals_the_numpy_formula_to_the_bit() -> None:
    """PolishingDS on large float64 inputs (the compiled loop of ds/_compiled.py, numba being
    loaded) gives the numpy formula's numbers exactly, over every broadcast the callers use,
    strided views and non-finite or degenerate points."""
    import numba  # noqa: F401  (the compiled loop is used where numba is loaded)

    from dsreplay.ds import polishing

    ds = PolishingDS(omega=1.3, convergence_rate=2.5, radius=0.9, velocity_limit=0.15)
    n = 3 * polishing.COMPILED_SIZE
    x, theta = _points(n, seed=4)
    x[3] = np.nan
    x[4, 0] = np.inf
    x[5] = theta[5, :2]  # at the centre (r floored)
    theta[6, 2] = 0.0
    theta[7, 4] = np.nan
    x[8] = [1e300, -1e300]
    wide = np.concatenate([x, x], axis=1)[:, ::2]  # a strided (n, 2) view
    cases = [(x, theta), (x, theta[0]), (x, np.broadcast_to(theta[1], theta.shape)),
             (x[:400], theta[:7, None, :]), (wide, theta), (x[::2], theta[::2]),
             (x[None, :, :], theta[:3, None, :])]
    for xi, th in cases:
        with np.errstate(all="ignore"):
            got = ds(xi, th)
            ref = _numpy_field(ds, xi, th)
        assert polishing._compiled_ok(xi, th)
        assert got.shape == ref.shape and got.dtype == np.float64
        assert np.array_equal(got, ref, equal_nan=True)


def test_one_parameter_set_loop_equals_the_numpy_formula_to_the_bit() -> None:
    """Points (n, 2) and one parameter set (the analysis' calls: ds/_compiled.py's
    polishing_points, at any size) give the numpy formula's numbers exactly: strided and
    read-only points, non-finite and degenerate points and parameters, integer constants."""
    import numba  # noqa: F401  (the compiled loop is used where numba is loaded)

    from dsreplay.ds import polishing

    x, theta = _points(700, seed=6)
    x[3] = np.nan
    x[4, 0] = np.inf
    x[5] = theta[0, :2]  # at the centre (r floored)
    x[8] = [1e300, -1e300]
    frozen = x.copy()
    frozen.flags.writeable = False
    wide = np.concatenate([x, x], axis=1)[:, ::2]
    sets = [theta[0], theta[1], np.array([0.1, -0.2, 0.0, 0.3, 0.5]),
            np.array([0.1, -0.2, 0.3, 0.3, np.nan])]
    for ds in (PolishingDS(omega=1.3, convergence_rate=2.5, radius=0.9, velocity_limit=0.15),
               PolishingDS(omega=2, convergence_rate=3, radius=1, velocity_limit=np.inf)):
        for xi in (x, x[::3], wide, frozen, x[:3], x[:0]):
            for th in sets:
                assert polishing._one_set(xi, th)
                with np.errstate(all="ignore"):
                    got = ds(xi, th)
                    ref = _numpy_field(ds, xi, th)
                assert got.shape == ref.shape and got.dtype == np.float64
                assert np.array_equal(got, ref, equal_nan=True)
    assert not polishing._one_set(x[None], theta[0])  # (1, n, 2): the general loop
    assert not polishing._one_set(x.astype(complex), theta[0])


def test_small_and_complex_inputs_stay_on_numpy() -> None:
    """Complex steps (and calls below COMPILED_SIZE) take the vectorised formula."""
    import numba  # noqa: F401

    from dsreplay.ds import polishing

    x, theta = _points(polishing.COMPILED_SIZE, seed=5)
    assert polishing._compiled_ok(x, theta)
    assert not polishing._compiled_ok(x.astype(complex), theta)
    assert not polishing._compiled_ok(x, theta + 0j)
    assert not polishing._compiled_ok(x[:10], theta[:10])
    ds = PolishingDS()
    cs = ds(x.astype(complex), theta + 1e-30j)
    assert np.array_equal(cs, _numpy_field(ds, x.astype(complex), theta + 1e-30j))
    np.testing.assert_allclose(np.real(cs), ds(x, theta), rtol=1e-12, atol=1e-15)
