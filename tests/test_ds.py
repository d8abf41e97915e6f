"""Dynamical systems: Eq. 3 polishing ellipse, attractors, canonical forms, registry."""

from __future__ import annotations

import numpy as np
import pytest

from dsreplay.ds import (
    DynamicalSystem,
    PolishingDS,
    available_tasks,
    ellipse_errors,
    make_task,
    register_ds,
)
from dsreplay.errors import ConfigError

THETA = np.array([-0.45, 0.08, 0.10, 0.14, 0.5])


def test_limit_cycle_is_the_ellipse_and_invariant() -> None:
    ds = PolishingDS(velocity_limit=np.inf)
    pts = ds.limit_cycle(THETA, 64)
    v = ds(pts, THETA)
    # on the ellipse the field is tangent: zero component along the quadratic form's gradient
    Q = ds.quadratic_form(THETA)
    d = pts - THETA[:2]
    assert np.allclose(np.einsum("ni,ij,nj->n", d, Q, d), 1.0)
    grad = d @ Q
    assert np.max(np.abs(np.einsum("ni,ni->n", grad, v))) < 1e-12
    assert np.all(np.linalg.norm(v, axis=1) > 0.05)
    # points off the cycle are attracted toward it
    inside = THETA[:2] + 0.5 * d
    outside = THETA[:2] + 1.5 * d
    assert np.all(np.einsum("ni,ni->n", inside - THETA[:2], ds(inside, THETA)) > 0)
    assert np.all(np.einsum("ni,ni->n", outside - THETA[:2], ds(outside, THETA)) < 0)


def test_field_unchanged_under_symmetries_and_canonical_form() -> None:
    ds = PolishingDS()
    rng = np.random.default_rng(0)
    x = THETA[:2] + rng.normal(0, 0.1, (200, 2))
    twin = np.array([THETA[0], THETA[1], THETA[3], THETA[2], THETA[4] + np.pi / 2])
    flip = THETA + np.array([0, 0, 0, 0, np.pi])
    assert np.allclose(ds(x, THETA), ds(x, twin), atol=1e-14)
    assert np.allclose(ds(x, THETA), ds(x, flip), atol=1e-14)
    c = ds.canonical(twin)
    assert c[2] >= c[3] and -np.pi / 2 < c[4] <= np.pi / 2
    assert np.allclose(ds(x, c), ds(x, THETA), atol=1e-14)
    assert np.allclose(ds.quadratic_form(c), ds.quadratic_form(THETA))
    e = ellipse_errors(twin, THETA)
    assert e["centre"] == 0 and e["axes"] < 1e-15 and e["phi"] < 1e-12


def test_velocity_limit_and_broadcasting() -> None:
    ds = PolishingDS(velocity_limit=0.2)
    x = np.array([[0.5, 0.5], [-0.45, 0.2]])
    v = ds(x, THETA)
    assert np.all(np.linalg.norm(v, axis=1) <= 0.2 + 1e-12)
    sets = np.stack([THETA, THETA + 0.01, THETA - 0.01])
    out = ds(x[:, None, :], sets[None, :, :])
    assert out.shape == (2, 3, 2)
    assert np.allclose(out[:, 1], ds(x, THETA + 0.01))


def test_pickplace_task_cycle_and_switching() -> None:
    task = make_task("pickplace")
    assert task.param_names[:3] == ("pick.x", "pick.y", "pick.z")
    assert [task.modes[c].name for c in task.cycle] == ["pick", "via", "place", "via"]
    th = task.parameters.init
    assert not task.parameters.adapt[3:6].any()
    at_pick = th[0:3] + 0.01
    assert task.next_step(0, at_pick, th, 0.0, 10.0) == 1
    assert task.next_step(0, at_pick, th, 20.0, 10.0) == 0  # the human blocks the switch
    assert task.next_step(0, th[0:3] + 0.2, th, 0.0, 10.0) == 0
    assert task.next_step(3, th[3:6], th, 0.0, 10.0) == 0  # via -> pick closes the cycle
    v = task.velocity(np.zeros(3), th, 0)
    assert np.isclose(np.linalg.norm(v), 0.2)  # clipped at the paper's 0.2 m/s


def test_registry_user_ds_goes_through_the_same_path() -> None:
    @register_ds("test-spiral", defaults={"k": {"init": 1.0, "min": 0.1, "max": 3.0}})
    class Spiral(DynamicalSystem):
        param_names = ("k",)
        dim = 2

        def __call__(self, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
            k = theta[..., 0:1]
            rot = np.stack((-x[..., 1], x[..., 0]), axis=-1)
            return -k * x + rot

    assert "test-spiral" in available_tasks()
    assert {"polishing", "pickplace"} <= set(available_tasks())
    task = make_task("test-spiral")
    assert task.param_names == ("k",)
    assert np.allclose(task.velocity(np.array([1.0, 0.0]), np.array([2.0])), [-2.0, 1.0])


def test_registry_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match=r"task\.kind"):
        make_task("nope")
    with pytest.raises(ConfigError, match=r"task\.ds\.omegaa"):
        make_task("polishing", {"omegaa": 1.0})
    with pytest.raises(ConfigError, match=r"task\.ds\.omega"):
        make_task("polishing", {"omega": -1.0})
    with pytest.raises(ConfigError, match=r"streams\.axes"):
        make_task("polishing", axes=("x", "y", "z"))


def test_attractor_task_is_one_linear_attractor() -> None:
    task = make_task("attractor", {"kp": 1.5})
    assert task.param_names == ("target.x", "target.y") and task.mode_names == ("target",)
    x = np.array([[0.3, -0.1], [0.0, 0.2]])
    target = np.array([0.1, 0.05])
    assert np.allclose(task.velocity(x, target), -1.5 * (x - target))  # xdot = -kp (x - g)
    fast = task.velocity(np.array([10.0, 0.0]), np.zeros(2))
    assert np.isclose(np.linalg.norm(fast), 1.0)  # the 1 m/s default velocity limit
    assert make_task("attractor", axes=("x", "y", "z")).p == 3
    with pytest.raises(ConfigError, match=r"task\.ds\.omega"):
        make_task("attractor", {"omega": 1.0})


def test_attractor_targets_from_the_config() -> None:
    from dsreplay.fitting import resolve

    cfg = resolve([{"task": {"kind": "attractor", "targets": {
        "target": {"init": [0.1, 0.2], "min": [-0.5, -0.5], "max": [0.5, 0.5]}}}}])
    p = cfg.build_task().parameters
    assert list(p.init) == [0.1, 0.2] and list(p.lower) == [-0.5, -0.5]


def test_unknown_task_names_the_ways_to_add_one() -> None:
    with pytest.raises(ConfigError, match=r"--plugin.*dsreplay\.tasks"):
        make_task("no-such-task")
