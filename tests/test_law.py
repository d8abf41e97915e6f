"""The law (Eqs. 4-7): gradients against complex-step derivatives, validation, gating."""

from __future__ import annotations

import numpy as np
import pytest

from dsreplay.adaptation import Hyperparameters, Parameters, law_step, window_gradient
from dsreplay.adaptation.law import coordinate_scale
from dsreplay.ds import make_task
from dsreplay.errors import ConfigError


def _window(task_kind: str, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    if task_kind == "polishing":
        s = np.linspace(0, 4, 10)
        x = np.stack([-0.45 + 0.12 * np.cos(s), 0.08 + 0.09 * np.sin(s)], axis=1)
        v = np.stack([-0.12 * np.sin(s), 0.09 * np.cos(s)], axis=1) + rng.normal(0, 0.01, (10, 2))
    else:
        x = np.array([[-0.55, -0.15, 0.45]]) + rng.normal(0, 0.05, (10, 3))
        v = rng.normal(0, 0.05, (10, 3))
    return x, v


def _cost(task, theta, x, v, cost):  # type: ignore[no-untyped-def]
    E = task.velocity(x, theta, 0) - v
    if cost == "mean-error":
        e = E.mean(axis=0)
        return 0.5 * np.sum(e * e)
    return 0.5 * np.sum(E * E) / x.shape[0]


@pytest.mark.parametrize("kind", ["polishing", "pickplace"])
@pytest.mark.parametrize("cost", ["per-sample", "mean-error"])
@pytest.mark.parametrize("normalize", [True, False])
def test_gradient_matches_complex_step(kind: str, cost: str, normalize: bool) -> None:
    task = make_task(kind, {"velocity_limit": 10.0})
    params = task.parameters
    hyper = Hyperparameters(h=1e-4 if normalize else 1e-5, cost=cost,  # type: ignore[arg-type]
                            normalize=normalize)
    x, v = _window(kind)
    theta = params.init.copy()
    if kind == "polishing":
        theta = np.array([-0.47, 0.05, 0.11, 0.09, 0.3])
    scale = coordinate_scale(params, hyper)
    r = window_gradient(task, theta, 0, x, v, params, hyper, scale)
    cols = [i for i in task.modes[0].index if params.adapt[i]]
    for i in cols:
        step = 1e-30
        th = theta.astype(complex)
        th[i] += 1j * step * scale[i]
        exact = np.imag(_cost(task, th, x, v, cost)) / step  # dJ/du_i by complex step
        assert r.grad[i] == pytest.approx(exact, rel=1e-6, abs=1e-12)
        # Eq. 6 central difference against the complex-step derivative of f itself
        df = np.imag(task.velocity(x, th, 0)) / step
        assert np.allclose(r.S[:, i], df.mean(axis=0), rtol=1e-6, atol=1e-10)
    # the information matrix is symmetric PSD; S^T S for mean-error
    assert np.allclose(r.info, r.info.T)
    assert np.linalg.eigvalsh(r.info).min() > -1e-12
    if cost == "mean-error":
        assert np.allclose(r.info, r.S.T @ r.S)


def test_central_difference_error_is_second_order() -> None:
    task = make_task("polishing", {"velocity_limit": 10.0})
    x, v = _window("polishing")
    theta = np.array([-0.47, 0.05, 0.11, 0.09, 0.3])
    exact = np.imag(task.velocity(x, theta + 1j * 1e-30 * np.eye(5)[4], 0)) / 1e-30
    errs = []
    for h in (1e-2, 5e-3):
        hp = Hyperparameters(h=h, normalize=False)
        r = window_gradient(task, theta, 0, x, v, task.parameters, hp, np.ones(5))
        errs.append(np.abs(r.S[:, 4] - exact.mean(axis=0)).max())
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.1)


def test_step_follows_eq7_and_gate() -> None:
    task = make_task("polishing")
    params = task.parameters
    hyper = Hyperparameters(epsilon=0.5, dt=0.05)
    x, v = _window("polishing")
    scale = coordinate_scale(params, hyper)
    off = law_step(task, params.init, 0, x, v, False, params, hyper, scale)
    assert np.array_equal(off.theta, params.init)  # gate off: Theta does not move
    on = law_step(task, params.init, 0, x, v, True, params, hyper, scale)
    expected = np.clip(params.init - 0.5 * on.grad * 0.05 * params.span, params.lower,
                       params.upper)
    assert np.allclose(on.theta, expected)
    assert not np.allclose(on.theta, params.init)


def test_per_update_step_has_no_dt_factor() -> None:
    """Eq. 7 per-update (the authors' code): u <- u - epsilon * dJ/du, no dt; it equals
    per-second with epsilon / dt, and epsilon's rate per second is epsilon / dt."""
    task = make_task("polishing")
    params = task.parameters
    x, v = _window("polishing")
    per_update = Hyperparameters(epsilon=0.1, dt=0.05, step="per-update")
    per_second = Hyperparameters(epsilon=0.1 / 0.05, dt=0.05)
    scale = coordinate_scale(params, per_update)
    a = law_step(task, params.init, 0, x, v, True, params, per_update, scale)
    b = law_step(task, params.init, 0, x, v, True, params, per_second, scale)
    expected = np.clip(params.init - 0.1 * a.grad * params.span, params.lower, params.upper)
    assert np.allclose(a.theta, expected, rtol=1e-12, atol=1e-15)
    assert np.allclose(a.theta, b.theta, rtol=1e-12, atol=1e-15)
    assert per_update.rate == pytest.approx(2.0) and per_second.rate == pytest.approx(2.0)
    assert per_update.step_factor == 1.0 and per_second.step_factor == 0.05
    assert Hyperparameters.from_dict({"step": "per-update"}).step == "per-update"


def test_clamping_to_bounds() -> None:
    task = make_task("polishing")
    params = task.parameters.updated({"cx": {"init": -0.7}})
    hyper = Hyperparameters(epsilon=1e6)
    x, v = _window("polishing")
    r = law_step(task, params.init, 0, x, v + 5.0, True, params, hyper,
                 coordinate_scale(params, hyper))
    assert np.all(r.theta >= params.lower) and np.all(r.theta <= params.upper)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"epsilon": 0.0}, "adaptation.epsilon"),
        ({"epsilon": -1.0}, "adaptation.epsilon"),
        ({"samples": 0}, "adaptation.samples"),
        ({"samples": 2.5}, "adaptation.samples"),
        ({"window": -1.0, "samples": 3}, "adaptation.window"),
        ({"h": 0.0}, "adaptation.h"),
        ({"dt": float("nan")}, "adaptation.dt"),
        ({"force_threshold": -1.0}, "adaptation.force_threshold"),
        ({"cost": "l1"}, "adaptation.cost"),
        ({"normalize": "yes"}, "adaptation.normalize"),
        ({"step": "per-tick"}, "adaptation.step"),
        ({"bogus": 1}, "adaptation.bogus"),
    ],
)
def test_invalid_hyperparameters_name_the_field(changes: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as err:
        Hyperparameters.from_dict(changes)
    assert err.value.field == field
    assert field in str(err.value)


def test_invalid_parameters_name_the_field() -> None:
    base = make_task("polishing").parameters
    with pytest.raises(ConfigError, match=r"task\.params\.cx\.min"):
        base.updated({"cx": {"min": 0.0, "max": -1.0}})
    with pytest.raises(ConfigError, match=r"task\.params\.a\.init"):
        base.updated({"a": {"init": 5.0}})
    with pytest.raises(ConfigError, match=r"task\.params\.zz"):
        base.updated({"zz": {"init": 5.0}})
    with pytest.raises(ConfigError, match=r"task\.params\.cx\.adapt"):
        base.updated({"cx": {"adapt": "no"}})
    with pytest.raises(ConfigError, match=r"min"):
        Parameters(("a",), np.array([0.0]), np.array([1.0]), np.array([1.0]), np.array([True]))
    assert Hyperparameters(window=0.0, samples=1).spacing == 0.0
