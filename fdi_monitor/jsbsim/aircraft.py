"""One JSBSim aircraft at a trim: loading, the trim recipe, and the mapping between JSBSim's properties
and the vehicle model's state and sensors.

The vehicle model's states (``u v w p q r phi theta psi h``) are perturbations about the trim:

- ``u, v, w``: the inertial velocity (m/s) in the *trim-heading level frame* (x horizontal along the
  trim heading, y horizontal to the right, z down), minus its trim value. So ``h' = -w`` exactly, the
  climb rate is ``-w`` and the ground speed north/east is a fixed rotation of ``(u, v)``: the kinematics
  a cruise model needs, in the same form as the hover model's.
- ``p, q, r``: body rates (rad/s); ``phi, theta, psi``: Euler angles (rad) minus their trim values;
  ``h``: altitude above the trim altitude (m).
- ``ug, vg, wg``: the wind (air-mass velocity, m/s) in the same level frame: JSBSim's turbulence. The
  aerodynamics depend on the velocity relative to the air, ``(u, v, w) - (ug, vg, wg)``; the kinematics
  and the ground-speed sensor on the inertial one.
- ``pg, qg, rg``: JSBSim's rotational turbulence (body axes, rad/s): the aerodynamics see ``p - pg``, ...
- ``d_throttle, d_aileron, d_elevator, d_rudder``: the actuators' positions (perturbation, command units),
  first-order lags of the commands with time constants measured on the aircraft (the engine's spool-up,
  the surfaces' actuators); the airframe sees these, not the commands.

Feet and knots stay inside this module: everything it returns is SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

FT: Final = 0.3048
KT: Final = 1852.0 / 3600.0
#: JSBSim's input command properties, in the vehicle's actuator order.
COMMANDS: Final = ("fcs/throttle-cmd-norm", "fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm")
ACTUATOR_NAMES: Final = ("throttle", "aileron", "elevator", "rudder")
#: The disturbance states after the ten rigid-body ones.
WIND_STATES: Final = ("ug", "vg", "wg", "pg", "qg", "rg")
ACTUATOR_STATES: Final = tuple(f"d_{a}" for a in ACTUATOR_NAMES)
#: What each actuator's response is measured on (time constant of its lag): thrust for the throttle.
RESPONSE_PROPERTIES: Final = ("propulsion/engine/thrust-lbs", "fcs/left-aileron-pos-rad", "fcs/elevator-pos-rad",
                              "fcs/rudder-pos-rad")
#: Surface position properties whose value at full command is recorded as the aircraft's travel.
SURFACE_POSITIONS: Final = {
    "aileron": "fcs/left-aileron-pos-rad",
    "elevator": "fcs/elevator-pos-rad",
    "rudder": "fcs/rudder-pos-rad",
}
#: Integration step of the JSBSim plant and of the trim (120 Hz, JSBSim's usual rate).
JSBSIM_DT_S: Final = 1.0 / 120.0
#: ``atmosphere/turbulence/milspec/severity`` per scenario turbulence level (MIL-F-8785C probability of
#: exceedance table: 3 light, 4 moderate, 6 severe; 0 off) with ``atmosphere/turb-type`` 3 (Milspec Tustin).
TURBULENCE_SEVERITY: Final = {"none": 0, "light": 3, "moderate": 4, "severe": 6}


class TrimError(RuntimeError):
    """The aircraft could not be loaded or trimmed at the requested condition (the message says which
    check failed)."""


def wrap_pi(angle: float) -> float:
    """An angle in (-pi, pi]."""
    return math.atan2(math.sin(angle), math.cos(angle))


def rot_z(psi: float) -> FloatArray:
    """Level-frame -> NED rotation by heading ``psi``."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def ned_to_body(phi: float, theta: float, psi: float) -> FloatArray:
    """Direction cosine matrix NED -> body (3-2-1 Euler angles)."""
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [ct * cp, ct * sp, -st],
        [sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct],
        [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct],
    ])


def new_fdm(aircraft: str) -> Any:
    """A quiet FDMExec with ``aircraft`` loaded from the wheel's own aircraft directory."""
    import os
    import shutil
    import tempfile

    import jsbsim

    fdm = jsbsim.FGFDMExec(None)
    fdm.set_debug_level(0)
    # some aircraft (c172x) declare an <output> file that load_model creates in the output path: keep
    # it out of the user's directory, and off
    scratch = tempfile.mkdtemp(prefix="jsbsim-")
    try:
        fdm.set_output_path(scratch)
        loaded = fdm.load_model(aircraft)
        fdm.disable_output()
        index = 0
        while loaded and index < 16 and fdm.set_output_filename(index, os.devnull):
            index += 1  # run_ic would otherwise reopen the (deleted) scratch file and complain
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    if not loaded:
        root = jsbsim.get_default_root_dir()
        raise TrimError(f"unknown aircraft (no {aircraft}/{aircraft}.xml under {root}/aircraft)")
    fdm.set_dt(JSBSIM_DT_S)
    return fdm


def trimmed_fdm(aircraft: str, speed_kt: float, altitude_ft: float) -> Any:
    """Load and trim ``aircraft`` in straight and level flight, heading north, at calibrated airspeed
    ``speed_kt`` and altitude ``altitude_ft`` (JSBSim's full trim, ``simulation/do_simple_trim = 1``).

    The pitch trim the trim routine leaves in ``fcs/pitch-trim-cmd-norm`` is moved into the elevator
    command (the two add in the aircraft's FCS), so the elevator actuator carries the whole deflection.
    """
    import jsbsim

    fdm = new_fdm(aircraft)
    fdm["ic/h-sl-ft"] = altitude_ft
    fdm["ic/vc-kts"] = speed_kt
    fdm["ic/gamma-deg"] = 0.0
    fdm["ic/psi-true-deg"] = 0.0
    fdm["propulsion/set-running"] = -1
    fdm.run_ic()
    fdm["fcs/mixture-cmd-norm"] = 0.87
    fdm["fcs/throttle-cmd-norm"] = 0.75
    for _ in range(10):
        fdm.run()
    try:
        fdm["simulation/do_simple_trim"] = 1
    except jsbsim.TrimFailureError as exc:
        raise TrimError(f"JSBSim trim failed ({' '.join(str(exc).split())})") from exc
    pitch_trim = fdm["fcs/pitch-trim-cmd-norm"]
    fdm["fcs/pitch-trim-cmd-norm"] = 0.0
    fdm["fcs/elevator-cmd-norm"] = fdm["fcs/elevator-cmd-norm"] + pitch_trim
    return fdm


@dataclass(frozen=True)
class TrimPoint:
    """The trim values the state and the sensors are measured from (SI)."""

    phi_rad: float
    theta_rad: float
    psi_rad: float
    altitude_m: float
    v_level_mps: tuple[float, float, float]   # trim inertial velocity in the trim-heading level frame
    commands: tuple[float, float, float, float]

    @staticmethod
    def of(fdm: Any) -> TrimPoint:
        psi = wrap_pi(fdm["attitude/psi-rad"])
        v_ned = _v_ned(fdm)
        lvl = rot_z(psi).T @ v_ned
        return TrimPoint(
            phi_rad=fdm["attitude/phi-rad"],
            theta_rad=fdm["attitude/theta-rad"],
            psi_rad=psi,
            altitude_m=fdm["position/h-sl-ft"] * FT,
            v_level_mps=(float(lvl[0]), float(lvl[1]), float(lvl[2])),
            commands=tuple(float(fdm[c]) for c in COMMANDS),  # type: ignore[arg-type]
        )


def _v_ned(fdm: Any) -> FloatArray:
    out: FloatArray = np.array(
        [fdm["velocities/v-north-fps"], fdm["velocities/v-east-fps"], fdm["velocities/v-down-fps"]]) * FT
    return out


def state_of(fdm: Any, trim: TrimPoint, actuators: FloatArray | None = None) -> FloatArray:
    """The vehicle model's state (perturbation from ``trim``) of the aircraft JSBSim is flying now;
    ``actuators`` are the actuator-lag states (kept by the plant: they are the model's, not JSBSim's)."""
    v_ned = _v_ned(fdm)
    lvl = rot_z(trim.psi_rad).T @ v_ned - np.array(trim.v_level_mps)
    return np.array([
        lvl[0], lvl[1], lvl[2],
        fdm["velocities/p-rad_sec"], fdm["velocities/q-rad_sec"], fdm["velocities/r-rad_sec"],
        fdm["attitude/phi-rad"] - trim.phi_rad,
        fdm["attitude/theta-rad"] - trim.theta_rad,
        wrap_pi(fdm["attitude/psi-rad"] - trim.psi_rad),
        fdm["position/h-sl-ft"] * FT - trim.altitude_m,
        *(rot_z(trim.psi_rad).T @ wind_ned(fdm)),
        fdm["atmosphere/p-turb-rad_sec"], fdm["atmosphere/q-turb-rad_sec"], fdm["atmosphere/r-turb-rad_sec"],
        *(np.zeros(len(ACTUATOR_NAMES)) if actuators is None else actuators),
    ])


def wind_ned(fdm: Any) -> FloatArray:
    """The wind JSBSim applies now (steady wind + gusts + turbulence), NED, m/s."""
    out: FloatArray = np.array([fdm["atmosphere/total-wind-north-fps"], fdm["atmosphere/total-wind-east-fps"],
                                fdm["atmosphere/total-wind-down-fps"]]) * FT
    return out


#: The accelerometer channels :func:`readings` can give, in its order (body x, y, z specific force).
ACCEL_CHANNELS: Final = ("ax", "ay", "az")


def readings(fdm: Any, trim: TrimPoint, accel_channels: tuple[str, ...] = ACCEL_CHANNELS) -> dict[str, FloatArray]:
    """The true (noise-free) reading of each sensor, from JSBSim's state (SI). The accelerometer reads
    the specific force at the centre of gravity (non-gravitational force over mass) on ``accel_channels``
    (of ``ax, ay, az``: a vehicle file without ``ax`` gets ``ay, az``); the AHRS heading is
    kept continuous about the trim heading; air data reads JSBSim's true airspeed (gusts included)."""
    mass = fdm["inertia/mass-slugs"]
    force = {"ax": fdm["forces/fbx-total-lbs"], "ay": fdm["forces/fby-total-lbs"], "az": fdm["forces/fbz-total-lbs"]}
    return {
        "gyro": np.array([fdm["velocities/p-rad_sec"], fdm["velocities/q-rad_sec"], fdm["velocities/r-rad_sec"]]),
        "accel": np.array([force[c] for c in accel_channels]) / mass * FT,
        "ahrs": np.array([
            fdm["attitude/phi-rad"], fdm["attitude/theta-rad"],
            trim.psi_rad + wrap_pi(fdm["attitude/psi-rad"] - trim.psi_rad),
        ]),
        "gps": np.array([fdm["velocities/v-north-fps"], fdm["velocities/v-east-fps"]]) * FT,
        "air_data": np.array([fdm["position/h-sl-ft"], fdm["velocities/h-dot-fps"], fdm["velocities/vtrue-fps"]]) * FT,
    }
