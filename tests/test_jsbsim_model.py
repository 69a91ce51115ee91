"""``fdi-monitor model jsbsim``: trim + linearisation -> a vehicle file read by the one loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fdi_monitor import cli
from fdi_monitor.config import load_toml, load_vehicle
from fdi_monitor.errors import ConfigError
from fdi_monitor.jsbsim import generate as gen

ROOT = Path(__file__).resolve().parent.parent
C172X = ROOT / "config" / "vehicles" / "c172x.toml"

#: Regeneration tolerance: JSBSim is deterministic here (the file regenerates byte for byte on this
#: machine); the tolerance allows for another JSBSim build's last-digit differences.
RTOL, ATOL = 1e-6, 1e-9


def _numbers(doc: dict) -> dict[str, np.ndarray]:
    out = {"A": np.array(doc["model"]["A"]), "B": np.array(doc["model"]["B"]),
           "trim": np.array(doc["actuators"]["trim_rad"])}
    for name, s in doc["sensors"].items():
        for key in ("c0", "C", "D", "sigma"):
            out[f"{name}.{key}"] = np.array(s[key])
    for key, value in doc["process_noise"].items():
        out[f"process_noise.{key}"] = np.array(value)
    return out


def test_regenerating_the_bundled_c172x_gives_the_same_numbers(tmp_path: Path) -> None:
    out = tmp_path / "c172x.toml"
    assert cli.main(["model", "jsbsim", "c172x", "--speed-kt", "100", "--altitude-ft", "3000", "--out", str(out)]) == 0
    new, bundled = _numbers(load_toml(out)), _numbers(load_toml(C172X))
    assert new.keys() == bundled.keys()
    for key in new:
        np.testing.assert_allclose(new[key], bundled[key], rtol=RTOL, atol=ATOL, err_msg=key)
    assert load_toml(out)["origin"] == load_toml(C172X)["origin"]


def test_bundled_c172x_loads_through_the_common_loader() -> None:
    model = load_vehicle(C172X)
    assert model.actuators.names == ("throttle", "aileron", "elevator", "rudder")
    assert [s.name for s in model.sensors] == ["gyro", "accel", "ahrs", "gps", "air_data"]
    assert model.spec.origin["jsbsim_aircraft"] == "c172x"
    assert model.spec.origin["speed_kt"] == 100.0 and model.spec.origin["altitude_ft"] == 3000.0
    assert isinstance(model.spec.origin["jsbsim_version"], str)
    assert model.states[:10] == ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "h")
    assert model.states[10:] == ("ug", "vg", "wg", "pg", "qg", "rg",
                                 "d_throttle", "d_aileron", "d_elevator", "d_rudder")
    assert model.A.shape == (20, 20) and model.B.shape == (20, 4)
    # the commands reach the airframe only through the actuator lags; the engine spools up in ~1 s
    assert np.all(model.B[:16] == 0.0)
    tau = -1.0 / np.diag(model.A)[16:]
    assert 0.5 < tau[0] < 3.0 and np.all(tau[1:] < 0.1)
    # cruise kinematics by the choice of frame: h' = -w exactly; the trim readings are physical
    h, w = model.state_index("h"), model.state_index("w")
    assert model.A[h, w] == -1.0 and np.count_nonzero(model.A[h]) == 1
    assert model.sensor("air_data").c0[2] == pytest.approx(100 * 0.5144, rel=0.1)   # TAS ~ 100 kt at 3000 ft
    assert model.sensor("accel").c0[2] == pytest.approx(-9.78, abs=0.05)           # 1 g up, level flight (az)
    assert model.sensor("air_data").c0[0] == pytest.approx(914.4, abs=0.01)
    # the phugoid and short period are there and stable; the spiral / heading / altitude modes marginal
    ev = np.linalg.eigvals(model.A[:10, :10])
    assert np.any((ev.real < -1.0) & (np.abs(ev.imag) > 1.0))            # short period
    assert np.any((np.abs(ev.real) < 0.1) & (np.abs(ev.imag) > 0.05) & (np.abs(ev.imag) < 0.5))  # phugoid


def test_j3cub_trims_from_the_same_command(tmp_path: Path) -> None:
    out = tmp_path / "j3cub.toml"
    assert cli.main(["model", "jsbsim", "J3Cub", "--speed-kt", "65", "--altitude-ft", "2000", "--out", str(out)]) == 0
    model = load_vehicle(out)
    assert model.spec.origin["jsbsim_aircraft"] == "J3Cub"
    assert model.sensor("air_data").c0[0] == pytest.approx(2000 * 0.3048, abs=0.01)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["nosuch"], "nosuch at 100 kt, 3000 ft: unknown aircraft"),
        (["c172x", "--speed-kt", "40"], "c172x at 40 kt, 3000 ft: JSBSim trim failed"),
        (["c172x", "--timeout-s", "0.05"], "c172x at 100 kt, 3000 ft: trim did not finish within 0.05 s"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], expected: str
) -> None:
    out = tmp_path / "v.toml"
    out.write_text("previous content\n")
    assert cli.main(["model", "jsbsim", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0], err
    assert out.read_text() == "previous content\n"     # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.toml"]   # no temporary file left


def test_a_non_stabilisable_model_is_refused_naming_the_check(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    real = gen.model_matrices

    def crippled(record):  # type: ignore[no-untyped-def]
        A, B, T = real(record)
        B = B.copy()
        B[:, [1, 3]] = 0.0   # no aileron, no rudder: the lateral modes (heading at 0) out of reach
        return A, B, T

    monkeypatch.setattr(gen, "model_matrices", crippled)
    out = tmp_path / "v.toml"
    assert cli.main(["model", "jsbsim", "c172x", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "c172x at 100 kt, 3000 ft: generated model fails validation" in err[0]
    assert "model.B: (A, B)" in err[0] and "is not stabilisable" in err[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_matrix_form_shape_errors_name_the_key(tmp_path: Path) -> None:
    text = C172X.read_text().replace('names = ["throttle", "aileron", "elevator", "rudder"]',
                                      'names = ["throttle", "aileron", "elevator"]')
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_vehicle(bad)
    message = str(info.value)
    assert f"{bad}: actuators.trim_rad: expected a list of 3 numbers" in message
    assert f"{bad}: model.B[0]: expected 20 rows of 3 finite numbers" in message


def test_the_euler_kinematics_error_is_process_noise_on_the_attitude(tmp_path: Path) -> None:
    """The generated phi' theta' psi' rows are the kinematics at the trim attitude; the file carries their
    linearisation error away from it as white noise on the Euler angles (2 (excursion x sigma_rate)^2 tau),
    the roll's (pitch excursion x yaw rate) the largest. The Eagle-Eye's exact hover kinematics have none."""
    model = load_vehicle(C172X)
    ix = [model.state_index(s) for s in ("phi", "theta", "psi")]
    psd = np.diag(model.Qc)[ix]
    tau = gen.ROT_SCALE_M / float(np.linalg.norm(load_toml(C172X)["trim"]["airspeed_mps"]))
    expected = [2.0 * (d * gen.ROT_SIGMA_RAD_S) ** 2 * tau for d in
                (gen.EULER_PITCH_EXCURSION_RAD, gen.EULER_BANK_EXCURSION_RAD, gen.EULER_BANK_EXCURSION_RAD)]
    np.testing.assert_allclose(psd, expected, rtol=1e-6)
    assert psd[0] > 5 * psd[1] > 0.0
    # the discrete noise carries it: the roll's one-tick variance ~ psd dt
    assert model.Qd[ix[0], ix[0]] == pytest.approx(psd[0] * model.dt_s, rel=0.05)
    eagle = load_vehicle(ROOT / "config" / "eagle_eye.toml")
    assert np.all(np.diag(eagle.Qc)[[eagle.state_index(s) for s in ("phi", "theta", "psi")]] == 0.0)
    # a bad entry is named
    bad = tmp_path / "bad.toml"
    text = C172X.read_text()
    line = next(t for t in text.splitlines() if t.startswith("attitude_psd = "))
    bad.write_text(text.replace(line, "attitude_psd = [1e-5, -1e-6, 0.0]"))
    with pytest.raises(ConfigError) as info:
        load_vehicle(bad)
    assert f"{bad}: process_noise.attitude_psd: expected every entry >= 0" in str(info.value)


def test_the_generated_accelerometer_has_the_x_channel() -> None:
    """The generator's accelerometer is [ax, ay, az]: ax reads g sin(theta) at the trim, and its row carries
    the throttle (through the engine lag state: thrust along body x) and the drag (airspeed), the
    channel an engine out shows on at once."""
    model = load_vehicle(C172X)
    acc = model.sensor("accel")
    assert acc.channels == ("ax", "ay", "az")
    theta = load_toml(C172X)["origin"]["trim_theta_rad"]
    assert acc.c0[0] == pytest.approx(model.spec.g_mps2 * np.sin(theta), abs=0.02)
    ax = acc.C[0]
    # throttle: +4.5 m/s^2 per unit of throttle position (1103 lbf per unit at cruise over the mass)
    assert 2.0 < ax[model.state_index("d_throttle")] < 8.0
    assert ax[model.state_index("u")] < 0.0                      # more speed, more drag
    assert ax[model.state_index("ug")] == -ax[model.state_index("u")]   # the drag sees the airspeed
    # the y and z rows are the ones before the x channel was added (az: -g at trim)
    assert acc.c0[2] == pytest.approx(-9.78, abs=0.05)


def test_accelerometer_channels_other_than_ay_az_or_ax_ay_az_are_refused(tmp_path: Path) -> None:
    text = C172X.read_text().replace('channels = ["ax", "ay", "az"]', 'channels = ["ay", "ax", "az"]')
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_vehicle(bad)
    assert (f"{bad}: sensors.accel.channels: expected ['ay', 'az'] or ['ax', 'ay', 'az'] (HIGHRES_IMU xacc, "
            "yacc, zacc), got ['ay', 'ax', 'az']") in str(info.value)
