"""The multiple-model fault tolerant controller (issue: MM-FTC)."""

from __future__ import annotations

import numpy as np
import pytest

from fdi_monitor.control.ftc import MultipleModelController, design_gains, rate_limited
from fdi_monitor.control.lqr import augmented_system, design_lqr
from fdi_monitor.errors import ConfigError
from fdi_monitor.model.vehicle import ACTUATORS, VehicleModel


@pytest.fixture(scope="module")
def gains(model: VehicleModel):  # type: ignore[no-untyped-def]
    return design_gains(model, model.spec.controller)


def test_one_gain_per_hypothesis_in_bank_order(model: VehicleModel, gains) -> None:  # type: ignore[no-untyped-def]
    assert [g.label for g in gains] == ["nominal", *(f"actuator:{a}:floating" for a in ACTUATORS)]


@pytest.mark.parametrize("j", range(len(ACTUATORS) + 1))
def test_each_gain_stabilises_its_own_hypothesis(model: VehicleModel, gains, j: int) -> None:  # type: ignore[no-untyped-def]
    Bd = model.Bd.copy()
    if j > 0:
        Bd[:, j - 1] = 0.0
    phi, gamma = augmented_system(model, model.spec.controller, Bd)
    closed = np.linalg.eigvals(phi - gamma @ gains[j].K)
    assert np.max(np.abs(closed)) < 1.0
    if j > 0:
        # the floating actuator gets no command from its own controller
        np.testing.assert_allclose(gains[j].K[j - 1], 0.0, atol=1e-10)


def test_the_nominal_gain_does_not_stabilise_every_hypothesis_equally(model: VehicleModel, gains) -> None:  # type: ignore[no-untyped-def]
    """Reconfiguration must be able to matter: with a collective floating, the nominal gain's closed loop
    is slower (larger spectral radius) than the reconfigured one."""
    j = ACTUATORS.index("coll_L") + 1
    Bd = model.Bd.copy()
    Bd[:, j - 1] = 0.0
    phi, gamma = augmented_system(model, model.spec.controller, Bd)
    own = np.max(np.abs(np.linalg.eigvals(phi - gamma @ gains[j].K)))
    nominal = np.max(np.abs(np.linalg.eigvals(phi - gamma @ gains[0].K)))
    assert own <= nominal


def test_unstabilisable_hypothesis_is_a_named_config_error(model: VehicleModel) -> None:
    Bd = np.zeros_like(model.Bd)
    with pytest.raises(ConfigError, match="hypothesis 'actuator:everything:floating'"):
        design_lqr(model, model.spec.controller, Bd=Bd, label="actuator:everything:floating")


def _x(model: VehicleModel, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, 0.02, model.n_states)


@pytest.mark.parametrize("j", range(len(ACTUATORS) + 1))
def test_concentrated_posterior_gives_that_controller(model: VehicleModel, gains, j: int) -> None:  # type: ignore[no-untyped-def]
    ctrl = MultipleModelController(model, gains, blend_rate_per_s=1e9)  # no rate limit
    w = np.zeros(len(gains))
    w[j] = 1.0
    x = _x(model, j)
    u = ctrl.step(x, 0.5, w)
    expected = np.clip(ctrl.outputs(x, 0.5, 0.0)[j], model.actuators.low, model.actuators.high)
    np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-15)
    # and equals the single-hypothesis LQR the built-in FCS would compute
    e = x[list(gains[j].state_index)].copy()
    e[gains[j].w_position] += 0.5
    np.testing.assert_allclose(u, np.clip(-gains[j].K @ np.append(e, 0.0), model.actuators.low, model.actuators.high))


def test_blend_is_the_weighted_sum(model: VehicleModel, gains) -> None:  # type: ignore[no-untyped-def]
    ctrl = MultipleModelController(model, gains, blend_rate_per_s=1e9)
    w = np.full(len(gains), 1.0 / len(gains))
    x = _x(model, 11) * 0.1  # small: no saturation
    u = ctrl.step(x, 0.0, w)
    np.testing.assert_allclose(u, w @ ctrl.outputs(x, 0.0, 0.0), rtol=1e-12)


def test_blend_rate_limit_holds(model: VehicleModel, gains) -> None:  # type: ignore[no-untyped-def]
    rate = 2.0
    ctrl = MultipleModelController(model, gains, blend_rate_per_s=rate)
    target = np.zeros(len(gains))
    target[3] = 1.0
    history = [ctrl.state.weights.copy()]
    for _ in range(80):
        ctrl.step(np.zeros(model.n_states), 0.0, target)
        history.append(ctrl.state.weights.copy())
    steps = np.abs(np.diff(np.array(history), axis=0))
    assert steps.max() <= rate * model.dt_s + 1e-12
    assert np.allclose(np.array(history).sum(axis=1), 1.0)
    # it does get there: 0.5 s at 2 /s
    np.testing.assert_allclose(history[-1], target, atol=1e-12)
    assert history[40][3] < 0.9  # and not in one jump


def test_rate_limited_keeps_a_probability_vector() -> None:
    w = np.array([0.7, 0.2, 0.1])
    out = rate_limited(w, np.array([0.0, 0.0, 1.0]), 0.05)
    np.testing.assert_allclose(out.sum(), 1.0)
    assert np.all(np.abs(out - w) <= 0.05 + 1e-12)


def test_saturation_and_anti_windup_on_a_saturating_step(model: VehicleModel, gains) -> None:  # type: ignore[no-untyped-def]
    """A 10 m/s climb command saturates the collectives: the output stays inside the travel and the
    integrator stops growing while it pushes into the limit, then resumes when the demand is met."""
    ctrl = MultipleModelController(model, gains, blend_rate_per_s=1e9)
    w = np.zeros(len(gains))
    w[0] = 1.0
    x = np.zeros(model.n_states)
    xis = []
    for _ in range(200):
        u = ctrl.step(x, 10.0, w)
        assert np.all(u <= model.actuators.high + 1e-15) and np.all(u >= model.actuators.low - 1e-15)
        xis.append(ctrl.state.xi)
    coll = ACTUATORS.index("coll_L")
    assert u[coll] == pytest.approx(model.actuators.high[coll])
    # held: the integrator stopped winding up once the collective saturated
    assert abs(xis[-1] - xis[-2]) == 0.0
    unlimited = -model.dt_s * -10.0 * 200  # what a free integrator would have reached
    assert abs(xis[-1]) < 0.5 * abs(unlimited)
    # when the vehicle meets the demand (w = -10 m/s), the integrator is free again
    x[model.state_index("w")] = -10.0
    before = ctrl.state.xi
    ctrl.step(x + 0.0, 10.0, w)
    ctrl.step(x - 0.0, 10.0, w)
    assert ctrl.state.xi == pytest.approx(before)  # zero error: no change, and no hold needed
    x[model.state_index("w")] = -10.5  # climbing too fast: xi moves away from the limit
    ctrl.step(x, 10.0, w)
    assert ctrl.state.xi != before
