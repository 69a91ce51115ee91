"""Properties of the bundled Eagle-Eye hover model (docs/files.md) and of the model-file parser."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest
import scipy.signal

from fdi_monitor.config import load_vehicle
from fdi_monitor.errors import ConfigError
from fdi_monitor.model.vehicle import ACTUATORS, STATES, VehicleModel, assemble
from fdi_monitor.model.vehicle_file import parse_vehicle
from tests.conftest import VEHICLE_FILE

# What the controller needs: everything but the two pure integrators (heading and altitude), which an
# estimator may only dead-reckon while the one sensor measuring them is out.
CONTROLLER_NEEDS = ("u", "v", "w", "p", "q", "r", "phi", "theta")


def raw_vehicle() -> dict[str, object]:
    with open(VEHICLE_FILE, "rb") as f:
        return tomllib.load(f)


def test_dimensions(model: VehicleModel) -> None:
    n, m = len(STATES), len(ACTUATORS)
    assert model.A.shape == (n, n) and model.B.shape == (n, m)
    assert model.Ad.shape == (n, n) and model.Bd.shape == (n, m) and model.Qd.shape == (n, n)
    assert model.actuators.names == ACTUATORS
    assert [s.name for s in model.sensors] == ["gyro", "accel", "ahrs", "gps", "air_data"]
    assert [s.rate_hz for s in model.sensors] == [100.0, 50.0, 25.0, 12.5, 3.0]
    assert sum(s.size for s in model.sensors) == 13
    for s in model.sensors:
        assert s.C.shape == (s.size, n) and s.D.shape == (s.size, m) and s.c0.shape == (s.size,)
    assert model.mixing.shape == (m, 4)


def test_discretisation_matches_scipy_zoh(model: VehicleModel) -> None:
    Ad, Bd, *_ = scipy.signal.cont2discrete((model.A, model.B, np.eye(10), np.zeros((10, 7))), model.dt_s, "zoh")
    np.testing.assert_allclose(model.Ad, Ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(model.Bd, Bd, rtol=1e-12, atol=1e-14)


def test_process_noise_is_psd_and_matches_first_order(model: VehicleModel) -> None:
    Qd = model.Qd
    np.testing.assert_allclose(Qd, Qd.T, atol=0)
    assert np.linalg.eigvalsh(Qd).min() > -1e-18
    # For small dt, Qd ~ Qc dt on the driven states.
    driven = [model.state_index(s) for s in ("u", "v", "w", "p", "q", "r")]
    np.testing.assert_allclose(np.diag(Qd)[driven], np.diag(model.Qc)[driven] * model.dt_s, rtol=0.02)


def test_hover_modes_are_those_of_a_rotorcraft(model: VehicleModel) -> None:
    ev = model.hover_eigenvalues()
    # two pure integrators (heading, altitude)
    assert np.sum(np.abs(ev) < 1e-9) == 2
    oscillatory = ev[np.abs(ev.imag) > 1e-6]
    # longitudinal and lateral hover oscillations: mildly unstable, periods of a few to 20 s
    assert len(oscillatory) == 4
    assert np.all(oscillatory.real > 0) and np.all(oscillatory.real < 0.5)
    periods = 2 * np.pi / np.abs(oscillatory.imag)
    assert np.all((periods > 4.0) & (periods < 20.0))
    real = ev[(np.abs(ev.imag) <= 1e-6) & (np.abs(ev) > 1e-9)].real
    # subsidences (roll, pitch, heave, yaw): stable
    assert len(real) == 4 and np.all(real < 0)
    # heave subsidence is Z_w itself (heave decoupled in hover)
    assert np.min(np.abs(real - model.spec.derivatives["Z_w"])) < 1e-9


def _uncontrollable_unstable_modes(A: np.ndarray, B: np.ndarray) -> list[complex]:
    bad = []
    for lam in np.linalg.eigvals(A):
        if lam.real >= -1e-9:
            pbh = np.hstack([A - lam * np.eye(A.shape[0]), B])
            if np.linalg.svd(pbh, compute_uv=False)[-1] < 1e-6:
                bad.append(complex(lam))
    return bad


def test_nominal_model_is_stabilisable(model: VehicleModel) -> None:
    assert _uncontrollable_unstable_modes(model.A, model.B) == []


@pytest.mark.parametrize("actuator", ACTUATORS)
def test_stabilisable_with_any_one_actuator_floating(model: VehicleModel, actuator: str) -> None:
    B = model.B.copy()
    B[:, ACTUATORS.index(actuator)] = 0.0
    assert _uncontrollable_unstable_modes(model.A, B) == []


def _undetectable_directions(A: np.ndarray, C: np.ndarray) -> list[np.ndarray]:
    """Eigenvectors of non-decaying modes that C cannot see (PBH test)."""
    out = []
    for lam in np.linalg.eigvals(A):
        if lam.real >= -1e-9:
            pbh = np.vstack([A - lam * np.eye(A.shape[0]), C])
            _, s, vh = np.linalg.svd(pbh)
            null = vh[np.sum(s > 1e-8):].conj()
            out.extend(null)
    return out


@pytest.mark.parametrize("failed", ["gyro", "accel", "ahrs", "gps", "air_data"])
def test_controller_states_detectable_with_any_one_sensor_failed(model: VehicleModel, failed: str) -> None:
    C = np.vstack([s.C for s in model.sensors if s.name != failed])
    needed = [model.state_index(s) for s in CONTROLLER_NEEDS]
    for v in _undetectable_directions(model.A, C):
        assert np.max(np.abs(v[needed])) < 1e-8, f"with {failed} failed, {v.round(3)} is undetectable"


@pytest.mark.parametrize(("failed", "lost"), [("ahrs", "psi"), ("air_data", "h")])
def test_integrator_states_need_their_own_sensor(model: VehicleModel, failed: str, lost: str) -> None:
    """The honest converse: heading is seen only by the AHRS, altitude only by air data."""
    C = np.vstack([s.C for s in model.sensors if s.name != failed])
    directions = _undetectable_directions(model.A, C)
    assert any(abs(v[model.state_index(lost)]) > 0.99 for v in directions)


def test_all_sensors_make_the_full_state_observable(model: VehicleModel) -> None:
    C = np.vstack([s.C for s in model.sensors])
    assert _undetectable_directions(model.A, C) == []


def test_accelerometer_rows_follow_from_the_dynamics(model: VehicleModel) -> None:
    acc = model.sensor("accel")
    g = model.spec.g_mps2
    iv, iw, iphi = (model.state_index(s) for s in ("v", "w", "phi"))
    # specific force = acceleration - gravity: the v' and w' rows without their gravity terms
    expected_y = model.A[iv].copy()
    expected_y[iphi] -= g
    np.testing.assert_allclose(acc.C[0], expected_y, atol=0)
    np.testing.assert_allclose(acc.C[1], model.A[iw], atol=0)
    np.testing.assert_allclose(acc.D[0], model.B[iv], atol=0)
    np.testing.assert_allclose(acc.D[1], model.B[iw], atol=0)
    np.testing.assert_allclose(acc.c0, [0.0, -g])
    # a level hover reads -g on z and nothing on y; a bank does not change the specific force
    x = np.zeros(10)
    x[iphi] = 0.1
    np.testing.assert_allclose(acc.predict(x, np.zeros(7)), [0.0, -g], atol=1e-12)
    # and the D columns are what make the accelerometer see actuators: collective lifts
    assert acc.D[1, ACTUATORS.index("coll_L")] < 0


def test_measurement_trims(model: VehicleModel) -> None:
    spec = model.spec
    np.testing.assert_allclose(model.sensor("ahrs").c0, [0.0, 0.0, spec.trim_heading_rad])
    np.testing.assert_allclose(model.sensor("air_data").c0, [spec.trim_altitude_m, 0.0, spec.trim_airspeed_mps])
    # a total failure (output about zero) must differ from a healthy reading at trim on some channel
    for s in model.sensors:
        if s.name in ("ahrs", "air_data", "accel"):
            assert np.max(np.abs(s.c0) / s.sigma) > 10


def test_ground_speed_is_rotated_by_trim_heading(model: VehicleModel) -> None:
    gps = model.sensor("gps")
    x = np.zeros(10)
    x[model.state_index("u")] = 1.0
    psi = model.spec.trim_heading_rad
    np.testing.assert_allclose(gps.predict(x, np.zeros(7)), [np.cos(psi), np.sin(psi)], atol=1e-12)


def test_actuator_normalisation_round_trip(model: VehicleModel) -> None:
    a = model.actuators
    np.testing.assert_allclose(a.normalise(a.low), -np.ones(7))
    np.testing.assert_allclose(a.normalise(a.high), np.ones(7))
    d = np.linspace(-0.05, 0.05, 7)
    np.testing.assert_allclose(a.denormalise(a.normalise(d)), d, atol=1e-12)


def test_scatter_changes_derivatives_but_not_physics(model: VehicleModel) -> None:
    spec = model.spec.scattered(np.random.default_rng(3), 0.05)
    plant = assemble(spec)
    assert plant.A[0, 0] != model.A[0, 0]
    ix = model.state_index
    assert plant.A[ix("u"), ix("theta")] == model.A[ix("u"), ix("theta")]
    assert plant.A[ix("h"), ix("w")] == -1.0
    ratios = [spec.derivatives[k] / v for k, v in model.spec.derivatives.items()]
    assert min(ratios) > 0.8 and max(ratios) < 1.2
    assert model.spec.scattered(np.random.default_rng(3), 0.0) is model.spec


# ---------------------------------------------------------------------------------------------- bad files


def _mutate(path: list[str], value: object) -> dict[str, object]:
    data = copy.deepcopy(raw_vehicle())
    node: dict[str, object] = data
    for key in path[:-1]:
        node = node[key]  # type: ignore[assignment]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


_DELETE = object()


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    [
        (
            ["actuators", "min_rad"],
            [0.0] * 6,
            "actuators.min_rad: expected a list of 7 numbers (one per actuator), got 6",
        ),
        (["actuators", "names"], ["coll_L", "coll_R"], "actuators.names: expected exactly"),
        (["sensors", "gyro", "sigma"], [0.1, 0.1], "sensors.gyro.sigma: expected a list of 3 numbers"),
        (["sensors", "gyro", "sigma"], [0.1, -0.1, 0.1], "sensors.gyro.sigma: expected every entry > 0"),
        (["sensors", "gyro", "rate_hz"], 400.0, "sensors.gyro.rate_hz: expected a rate <= the base rate"),
        (["sensors", "gps", "quantities"], ["velocity_north", "warp"], "unknown quantity 'warp'"),
        (["sensors", "ahrs"], _DELETE, "sensors.ahrs: expected a table for this sensor, it is missing"),
        (["derivatives", "Q_u"], 1.0, "derivatives.Q_u: expected a name <X|Y|Z|L|M|N>_<u|v|w|p|q|r>"),
        (["control_derivatives", "Z_rudder"], 1.0, "control_derivatives.Z_rudder: expected a name"),
        (["derivatives", "X_u"], "fast", "derivatives.X_u: expected a finite number, got 'fast'"),
        (["mixing", "matrix"], [[1.0, 0.0]], "mixing.matrix: expected 7 rows (one per actuator) of 4 numbers"),
        (["trim", "altitude_m"], _DELETE, "trim.altitude_m: expected a number, it is missing"),
        (["timing", "base_rate_hz"], True, "timing.base_rate_hz: expected a finite number, got True"),
        (["controller", "states"], ["u", "h"], "controller.states: h must not be a controller state"),
        (["warp_drive"], {}, "warp_drive: unknown key"),
    ],
)
def test_malformed_model_files_are_named(path: list[str], value: object, expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_vehicle(_mutate(path, value), source="eagle_eye.toml")
    message = str(info.value)
    assert message.startswith("eagle_eye.toml: ")
    assert expected in message


def test_every_problem_is_reported_at_once() -> None:
    data = _mutate(["actuators", "min_rad"], [0.0])
    data["constants"] = {"g_mps2": -1.0}
    with pytest.raises(ConfigError) as info:
        parse_vehicle(data, source="v.toml")
    lines = str(info.value).splitlines()
    assert len(lines) == 2
    assert any("constants.g_mps2: expected a number > 0" in line for line in lines)


def test_load_vehicle_names_the_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "v.toml"
    bad.write_text("[constants\n")
    with pytest.raises(ConfigError, match=r"v\.toml"):
        load_vehicle(bad)
    with pytest.raises(ConfigError, match="missing"):
        load_vehicle(tmp_path / "missing.toml")
