"""``fdi-monitor model jsbsim AIRCRAFT``: trim a JSBSim aircraft, linearise it and write a vehicle file.

Steps (each failure is reported as one line naming the aircraft, the condition and the failing check):

1. In a child process (JSBSim's trim can run for ever: the child is killed after ``timeout_s``): trim in
   straight and level flight (:func:`~fdi_monitor.jsbsim.aircraft.trimmed_fdm`), check the trim is one
   the aircraft can fly (commands inside their travel with a margin, and five seconds of open-loop
   flight that stay near the trim), record the trim outputs of every sensor, linearise with
   ``jsbsim.FGLinearization`` on a second, identically trimmed FDMExec (the linearisation leaves its
   FDM suspended), and measure the surfaces' travel at full command.
2. Change coordinates from JSBSim's linearisation states (Vt, alpha, theta, q, beta, phi, p, psi, r,
   altitude; the engine-speed, latitude and longitude states dropped, see :func:`model_matrices`) to
   the vehicle model's (module docstring of :mod:`fdi_monitor.jsbsim.aircraft`), by the Jacobian of the
   exact kinematic map between the two.
3. The affine sensor model: ``c0`` = the trim outputs JSBSim reports; ``C``, ``D`` by kinematics (the
   accelerometer's specific force as the derivative of the velocity, rotated into the body, minus gravity;
   all three body axes, ``ax`` included: the x axis carries the thrust and drag, so an engine out).
4. Write the matrix form of the vehicle file to a temporary file next to ``--out``, read it back through
   the same loader every vehicle file goes through (stabilisable, also with any actuator floating; LQR
   bank designable) and only then rename it into place.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any, Final

import numpy as np

from fdi_monitor.errors import ConfigError
from fdi_monitor.jsbsim.aircraft import (
    ACTUATOR_NAMES,
    COMMANDS,
    FT,
    KT,
    SURFACE_POSITIONS,
    FloatArray,
    TrimError,
    TrimPoint,
    ned_to_body,
    readings,
    rot_z,
    trimmed_fdm,
)
from fdi_monitor.jsbsim.measure import actuator_time_constants, floating_effects

#: Longest a trim (both trims, the checks and the linearisation) may take before the child is killed.
DEFAULT_TIMEOUT_S: Final = 60.0
#: Base rate of the generated model (the FDI's 100 Hz tick, as the Eagle-Eye's).
BASE_RATE_HZ: Final = 100.0
#: A trimmed command closer than this to the end of its travel leaves no authority: not a flyable trim.
COMMAND_MARGIN: Final = 0.05
#: Open-loop hold check after the trim: 5 s with the trim commands must stay within these of the trim.
HOLD_S: Final = 5.0
HOLD_LIMITS: Final = {"altitude_m": 15.0, "airspeed_mps": 3.0, "attitude_rad": math.radians(10.0)}

# Sensor suite: the same five sensors and rates as the Eagle-Eye's (docs/contracts.md), noise of a small
# fixed-wing autopilot's parts. Reasons are written into the file.
SENSORS: Final = (
    ("gyro", 100.0, ("p", "q", "r"), (0.003, 0.003, 0.003),
     "MEMS gyro ~0.01 deg/s/sqrt(Hz), x3 for engine vibration"),
    ("accel", 50.0, ("ax", "ay", "az"), (0.05, 0.05, 0.05),
     "MEMS accelerometer 100-200 ug/sqrt(Hz) is 0.01 m/s^2 at 25 Hz; x5 for engine vibration"),
    ("ahrs", 25.0, ("phi", "theta", "psi"), (0.0035, 0.0035, 0.0087),
     "small AHRS: ~0.2 deg roll/pitch, ~0.5 deg heading (1 sigma)"),
    ("gps", 12.5, ("vn", "ve"), (0.1, 0.1),
     "single-frequency GNSS speed accuracy 0.05 m/s, x2 for the unmodelled antenna lever arm"),
    ("air_data", 3.0, ("h", "hdot", "tas"), (0.3, 0.2, 0.5),
     "MEMS barometer ~0.1 m x3 for static-port error in flight; baro-derived climb rate; pitot 0.5 m/s"),
)
#: Process noise: white-noise accelerations standing in for what the linear model misses (nonlinearity,
#: engine lag).
VELOCITY_PSD: Final = (0.05, 0.05, 0.05)
RATE_PSD: Final = (0.0001, 0.002, 0.0001)
#: Rotational turbulence states: Gauss-Markov with tau = ROT_SCALE_M / V (0.37 s at 100 kt; JSBSim's
#: p/q/r turbulence decorrelates in 0.3-0.4 s there), PSD 2 sigma^2 / tau at sigma 0.06 rad/s (measured in
#: its moderate turbulence at 100 kt: 0.05-0.07 rad/s).
ROT_SCALE_M: Final = 20.0
#: How long a backlash error is allowed to persist in the actuator-position noise (see :func:`wind_psd`).
BACKLASH_HOLD_S: Final = 0.1
ROT_SIGMA_RAD_S: Final = 0.06
#: The Euler kinematics' linearisation error. The phi' theta' psi' rows of A are the kinematics at the
#: trim attitude (phi' = p + tan(theta_0) r, ...); away from it they miss the products of the attitude's
#: excursion from the trim with the body rates: phi' by ~ d_theta r, theta' by ~ d_phi r, psi' by
#: ~ d_phi q. Carried as white noise of that rate error's variance over the rotational turbulence's
#: correlation time tau (:func:`attitude_psd`). Excursions measured on the c172x's nominal flight in
#: moderate turbulence (benchmarks.jsbsim_montecarlo, a 2 m/s climb): pitch 0.04-0.15 rad above the
#: trim's (the throttle at its stop, the speed 2-3 m/s down), bank 0.027 rad (1 sigma).
EULER_PITCH_EXCURSION_RAD: Final = 0.1
EULER_BANK_EXCURSION_RAD: Final = 0.03
#: Wind states: first-order Gauss-Markov with the Dryden scale length above 2000 ft (MIL-F-8785C:
#: L = 1750 ft), time constant L / V, driven by white noise of this PSD: measured, JSBSim's moderate
#: (severity 4) turbulence moves the wind by about 0.19 m/s (1 sigma) per 10 ms step in each axis.
WIND_SCALE_M: Final = 1750.0 * 0.3048
WIND_PSD: Final = 3.6
#: LQR (Bryson's rule: weight 1 / allowed deviation^2). States u v w p q r phi theta psi, then the wind
#: and turbulence (not controllable) and the actuator positions (their cost is the actuator weight): a token
#: weight; h is left to the climb-rate integrator.
STATE_WEIGHTS: Final = (1.0, 0.25, 4.0, 4.0, 4.0, 4.0, 100.0, 100.0, 25.0, *(1e-4,) * 10)
INTEGRAL_WEIGHT: Final = 1.0
ACTUATOR_WEIGHTS: Final = (25.0, 25.0, 100.0, 25.0)
CLIMB_RAMP_S: Final = 3.0


# --------------------------------------------------------------------------------------------------
# The child process: everything that touches JSBSim


def _trim_and_linearise(aircraft: str, speed_kt: float, altitude_ft: float) -> dict[str, Any]:
    """Trim, check, record and linearise (runs in the child; returns plain picklable values)."""
    import jsbsim

    fdm = trimmed_fdm(aircraft, speed_kt, altitude_ft)
    trim = TrimPoint.of(fdm)
    limits = [(0.0, 1.0), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0)]
    for name, value, (lo, hi) in zip(ACTUATOR_NAMES, trim.commands, limits, strict=True):
        if not lo + COMMAND_MARGIN * (hi - lo) <= value <= hi - COMMAND_MARGIN * (hi - lo):
            raise TrimError(f"trimmed {name} command {value:.3f} is within {COMMAND_MARGIN:g} of its travel "
                            f"[{lo:g}, {hi:g}]: no authority left (condition not flyable)")
    zero = readings(fdm, trim)
    record = {
        "trim": asdict(trim),
        "readings": {k: v.tolist() for k, v in zero.items()},
        "gravity_mps2": fdm["accelerations/gravity-ft_sec2"] * FT,
        "vt_mps": fdm["velocities/vtrue-fps"] * FT,
        "vc_kt": fdm["velocities/vc-kts"],
        "alpha_rad": fdm["aero/alpha-rad"],
        "jsbsim_version": jsbsim.__version__,
    }
    vt0 = record["vt_mps"]
    for _ in range(round(HOLD_S / fdm.get_delta_t())):
        fdm.run()
    drift = {
        "altitude_m": abs(fdm["position/h-sl-ft"] * FT - trim.altitude_m),
        "airspeed_mps": abs(fdm["velocities/vtrue-fps"] * FT - vt0),
        "attitude_rad": max(abs(fdm["attitude/phi-rad"] - trim.phi_rad),
                            abs(fdm["attitude/theta-rad"] - trim.theta_rad)),
    }
    for key, value in drift.items():
        if not value <= HOLD_LIMITS[key]:
            raise TrimError(f"the trim does not hold: {key.replace('_', ' ')} moved by {value:.3g} in {HOLD_S:g} s "
                            f"of open-loop flight (limit {HOLD_LIMITS[key]:g})")
    travel = {}
    for name, prop in SURFACE_POSITIONS.items():
        command = COMMANDS[ACTUATOR_NAMES.index(name)]
        ends = []
        for value in (-1.0, 1.0):
            fdm[command] = value
            for _ in range(240):
                fdm.run()
            ends.append(fdm[prop])
        fdm[command] = trim.commands[ACTUATOR_NAMES.index(name)]
        travel[name] = ends

    record["actuator_tau_s"], record["actuator_backlash"] = actuator_time_constants(aircraft, speed_kt, altitude_ft)
    record["floating_effect"] = floating_effects(aircraft, speed_kt, altitude_ft)
    lin_fdm = trimmed_fdm(aircraft, speed_kt, altitude_ft)
    lin = jsbsim.FGLinearization(lin_fdm)
    record.update(
        A=np.array(lin.system_matrix, dtype=float).tolist(),
        B=np.array(lin.input_matrix, dtype=float).tolist(),
        x_names=list(lin.x_names),
        u_names=list(lin.u_names),
        x0=np.array(lin.x0, dtype=float).tolist(),
        travel=travel,
    )
    return record


def _child(conn: Any, fn: Callable[..., Any], args: Sequence[object]) -> None:
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # JSBSim's banner and messages go to the C++ stdout/stderr
    os.dup2(devnull, 2)
    try:
        conn.send(("ok", fn(*args)))
    except TrimError as exc:
        conn.send(("error", str(exc)))
    except Exception as exc:  # a JSBSim error of any kind: reported, not a traceback
        conn.send(("error", f"{type(exc).__name__}: {' '.join(str(exc).split())}"))
    finally:
        conn.close()


def run_bounded(fn: Callable[..., Any], args: Sequence[object], timeout_s: float) -> Any:
    """Run ``fn(*args)`` in a child process; kill it after ``timeout_s``. Raises :class:`TrimError`."""
    ctx = multiprocessing.get_context("fork")  # spawn would re-import the caller's __main__
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, fn, args), daemon=True)
    proc.start()
    child.close()
    try:
        if not parent.poll(timeout_s):
            raise TrimError(f"trim did not finish within {timeout_s:g} s (child process killed)")
        try:
            status, value = parent.recv()
        except EOFError:
            raise TrimError(f"the JSBSim child process died (exit code {proc.exitcode})") from None
    finally:
        if proc.is_alive():
            proc.terminate()
            proc.join(2.0)
            if proc.is_alive():
                proc.kill()
        proc.join(2.0)
        parent.close()
    if status != "ok":
        raise TrimError(str(value))
    return value


# --------------------------------------------------------------------------------------------------
# From JSBSim's linearisation to the vehicle model (numpy only)

#: JSBSim linearisation states kept, in the order used below.
_JSB_STATES: Final = ("Vt", "Alpha", "Theta", "Q", "Beta", "Phi", "P", "Psi", "R", "Alt")


def _model_state(s: FloatArray, trim: TrimPoint) -> FloatArray:
    """Vehicle-model state of JSBSim's (Vt ft/s, alpha, theta, q, beta, phi, p, psi, r, alt ft), no wind."""
    vt, alpha, theta, q, beta, phi, p, psi, r, alt = s
    v_body = vt * FT * np.array([math.cos(alpha) * math.cos(beta), math.sin(beta), math.sin(alpha) * math.cos(beta)])
    v_ned = ned_to_body(phi, theta, psi).T @ v_body
    lvl = rot_z(trim.psi_rad).T @ v_ned - np.array(trim.v_level_mps)
    return np.array([lvl[0], lvl[1], lvl[2], p, q, r, phi - trim.phi_rad, theta - trim.theta_rad,
                     psi - trim.psi_rad, alt * FT - trim.altitude_m])


def _jacobian(f: Callable[[FloatArray], FloatArray], x0: FloatArray, steps: FloatArray) -> FloatArray:
    cols = []
    for i, h in enumerate(steps):
        e = np.zeros_like(x0)
        e[i] = h
        cols.append((f(x0 + e) - f(x0 - e)) / (2.0 * h))
    return np.array(cols).T


def model_matrices(record: dict[str, Any]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(A, B, T)`` of the vehicle model from the linearisation ``record``: ``A = T A_s T^-1``,
    ``B = T B_s`` with ``T`` the Jacobian of the state map.

    Dropped states: engine speed (``Rpm0``: FGLinearization puts the thrust's throttle effect directly
    in B and gives the rpm state no physical dynamics, so the engine's ~1 s spool-up is not modelled),
    latitude and longitude (nothing depends on them). The altitude column of the dynamics is zeroed (the
    density gradient over the few hundred metres of a run is neglected): altitude then enters only
    through ``h' = -w``, as in the hover model, and the controller may leave it to its integrator.
    """
    trim = TrimPoint(**record["trim"])
    names = record["x_names"]
    idx = [names.index(n) for n in _JSB_STATES]
    A_s = np.array(record["A"])[np.ix_(idx, idx)]
    B_s = np.array(record["B"])[idx]
    A_s[:, _JSB_STATES.index("Alt")] = 0.0
    s0 = np.array(record["x0"])[idx]
    s0[_JSB_STATES.index("Psi")] = trim.psi_rad
    steps = np.array([1e-3, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-2])
    T = _jacobian(lambda s: _model_state(s, trim), s0, steps)
    A10 = T @ A_s @ np.linalg.inv(T)
    B10 = T @ B_s
    h = 9
    A10[:, h] = 0.0
    A10[h, :] = 0.0
    A10[h, 2] = -1.0  # h' = -w by the choice of frame (exact)
    # Wind states: the dynamics (rows u..r) see the air-relative velocity, so each wind component's
    # column is minus the velocity's; the kinematic rows (angles, h' = -w) see the inertial velocity.
    speed = float(np.linalg.norm(trim.v_level_mps))
    m = B10.shape[1]
    n = 16 + m
    A = np.zeros((n, n))
    A[:10, :10] = A10
    A[:6, 10:13] = -A10[:6, 0:3]
    A[10:13, 10:13] = -np.eye(3) * speed / WIND_SCALE_M
    # rotational turbulence: the aerodynamic damping sees p - pg (rows u..r; the Euler-angle rows keep p)
    A[:6, 13:16] = -A10[:6, 3:6]
    A[13:16, 13:16] = -np.eye(3) * speed / ROT_SCALE_M
    # actuator lags: the airframe sees the lagged positions through the linearisation's B
    tau = np.array(record["actuator_tau_s"])
    A[:10, 16:] = B10
    A[16:, 16:] = -np.diag(1.0 / tau)
    B = np.zeros((n, m))
    B[16:] = np.diag(1.0 / tau)
    return A, B, T


def wind_psd(record: dict[str, Any]) -> tuple[float, ...]:
    """White-noise PSD of each disturbance state: :data:`WIND_PSD` for the wind, ``2 sigma^2 / tau`` for
    the rotational turbulence."""
    trim = TrimPoint(**record["trim"])
    tau_s = ROT_SCALE_M / float(np.linalg.norm(trim.v_level_mps))
    rot = 2.0 * ROT_SIGMA_RAD_S**2 / tau_s
    # backlash b (command units) leaves the position up to b/2 off the lagged command for as long as the
    # command does not reverse by more than b. White noise q on a lag of time constant tau, averaged by
    # the airframe over T, moves the position by sigma^2 = q tau^2 / (2 T): q = 2 (b/2)^2 T / tau^2 lets
    # the model hold an error of b/2 over T = BACKLASH_HOLD_S.
    act = tuple(2.0 * (b / 2.0) ** 2 * BACKLASH_HOLD_S / tau**2
                for b, tau in zip(record["actuator_backlash"], record["actuator_tau_s"], strict=True))
    return (WIND_PSD, WIND_PSD, WIND_PSD, rot, rot, rot, *act)


def attitude_psd(record: dict[str, Any]) -> tuple[float, float, float]:
    """White-noise PSD on ``phi' theta' psi'`` ((rad/s)^2/Hz) for the Euler kinematics' linearisation
    error: ``2 (excursion x ROT_SIGMA_RAD_S)^2 tau``, tau = ROT_SCALE_M / V (the body rates follow the
    rotational turbulence, and decorrelate with it)."""
    trim = TrimPoint(**record["trim"])
    tau_s = ROT_SCALE_M / float(np.linalg.norm(trim.v_level_mps))

    def psd(excursion_rad: float) -> float:
        return 2.0 * (excursion_rad * ROT_SIGMA_RAD_S) ** 2 * tau_s

    return (psd(EULER_PITCH_EXCURSION_RAD), psd(EULER_BANK_EXCURSION_RAD), psd(EULER_BANK_EXCURSION_RAD))


def sensor_rows(
    record: dict[str, Any], A: FloatArray, B: FloatArray
) -> dict[str, tuple[FloatArray, FloatArray, FloatArray]]:
    """``(c0, C, D)`` per sensor: ``c0`` the trim readings; ``C, D`` by kinematics."""
    trim = TrimPoint(**record["trim"])
    g = record["gravity_mps2"]
    n, m = B.shape
    eye = np.eye(n)
    rz = rot_z(trim.psi_rad)
    out: dict[str, tuple[FloatArray, FloatArray, FloatArray]] = {}
    c0 = {k: np.array(v) for k, v in record["readings"].items()}

    # specific force (body) = R_nb(attitude) (a_ned - g_ned); a_ned = Rz(psi0) (u', v', w')
    def specific_force(x: FloatArray, xdot: FloatArray) -> FloatArray:
        r_nb = ned_to_body(trim.phi_rad + x[6], trim.theta_rad + x[7], trim.psi_rad + x[8])
        out: FloatArray = r_nb @ (rz @ xdot[:3] - np.array([0.0, 0.0, g]))
        return out

    x0 = np.zeros(n)
    jx = _jacobian(lambda x: specific_force(x, np.zeros(n)), x0, np.full(n, 1e-6))
    jxd = _jacobian(lambda xd: specific_force(np.zeros(n), xd), x0, np.full(n, 1e-3))
    c_f, d_f = jx + jxd @ A, jxd @ B
    out["gyro"] = (c0["gyro"], eye[[3, 4, 5]], np.zeros((3, m)))
    out["accel"] = (c0["accel"], c_f, d_f)   # ax, ay, az: the specific force along body x, y, z
    out["ahrs"] = (c0["ahrs"], eye[[6, 7, 8]], np.zeros((3, m)))
    gps_c = np.zeros((2, n))
    gps_c[:, :2] = rz[:2, :2]
    out["gps"] = (c0["gps"], gps_c, np.zeros((2, m)))
    v_lvl0 = np.array(trim.v_level_mps)
    tas_row = np.zeros(n)
    tas_row[:3] = v_lvl0 / np.linalg.norm(v_lvl0)   # d|V_air|/dV_air, V_air = (u, v, w) - wind
    tas_row[10:13] = -tas_row[:3]
    air_c = np.array([eye[9], -eye[2], tas_row])
    out["air_data"] = (c0["air_data"], air_c, np.zeros((3, m)))
    return out


# --------------------------------------------------------------------------------------------------
# Writing


def _num(x: float) -> str:
    value = float(x)
    if value == 0.0:
        return "0.0"
    return repr(value)


def _vec(v: Sequence[float] | FloatArray) -> str:
    return "[" + ", ".join(_num(x) for x in v) + "]"


def _mat(M: FloatArray, indent: str = "    ") -> str:
    return "[\n" + "".join(f"{indent}{_vec(row)},\n" for row in M) + "]"


def _quote(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def vehicle_text(aircraft: str, speed_kt: float, altitude_ft: float, record: dict[str, Any]) -> str:
    """The vehicle file (matrix form) for the linearisation ``record``."""
    trim = TrimPoint(**record["trim"])
    A, B, _ = model_matrices(record)
    rows = sensor_rows(record, A, B)
    travel = record["travel"]
    lines = [
        f"# {aircraft} (JSBSim {record['jsbsim_version']}) trimmed in straight and level flight at {speed_kt:g} kt",
        f"# calibrated, {altitude_ft:g} ft, heading north; generated by `fdi-monitor model jsbsim {aircraft}",
        f"# --speed-kt {speed_kt:g} --altitude-ft {altitude_ft:g}`. Do not edit by hand: regenerate.",
        "#",
        "# States (perturbations about the trim): u v w = inertial velocity in the trim-heading level frame",
        "# (x along the trim heading, z down; so h' = -w and the climb rate is -w), p q r body rates, phi theta",
        "# psi Euler angles, h altitude above the trim, ug vg wg the wind in the level frame and pg qg rg the",
        "# rotational turbulence (the aerodynamics see the velocity and rates relative to the air), d_* the",
        "# actuator positions: first-order lags of the commands, time constants measured on the aircraft",
        f"# ({', '.join(f'{a} {t:.3g} s' for a, t in zip(ACTUATOR_NAMES, record['actuator_tau_s'], strict=True))}).",
        "# A and B are JSBSim's FGLinearization in these",
        "# coordinates (engine-speed state dropped: the engine's spool-up lag is not modelled; altitude",
        "# column zeroed: density gradient neglected). Actuators are JSBSim's normalised commands (the",
        "# *_rad keys of the format hold them): throttle 0..1, surfaces -1..1 of full travel.",
        "",
        "[origin]",
        'generator = "fdi-monitor model jsbsim"',
        f"jsbsim_aircraft = {_quote(aircraft)}",
        f"jsbsim_version = {_quote(str(record['jsbsim_version']))}",
        f"speed_kt = {_num(speed_kt)}                    # calibrated airspeed asked for",
        f"altitude_ft = {_num(altitude_ft)}",
        f"trim_calibrated_airspeed_kt = {_num(record['vc_kt'])}",
        f"trim_alpha_rad = {_num(record['alpha_rad'])}",
        f"trim_theta_rad = {_num(trim.theta_rad)}",
        f"trim_phi_rad = {_num(trim.phi_rad)}",
    ]
    for name in SURFACE_POSITIONS:
        lo, hi = travel[name]
        lines.append(f"{name}_travel_min_rad = {_num(lo)}   # surface position at command -1")
        lines.append(f"{name}_travel_max_rad = {_num(hi)}   # at command +1")
    lines += [
        "",
        "[constants]",
        f"g_mps2 = {_num(record['gravity_mps2'])}       # JSBSim's gravity at the trim",
        "",
        "[timing]",
        f"base_rate_hz = {_num(BASE_RATE_HZ)}",
        "",
        "[trim]",
        f"altitude_m = {_num(trim.altitude_m)}",
        f"heading_rad = {_num(trim.psi_rad)}",
        f"airspeed_mps = {_num(record['vt_mps'])}   # true airspeed",
        "",
        "[actuators]",
        f"names = [{', '.join(_quote(a) for a in ACTUATOR_NAMES)}]",
        f"trim_rad = {_vec(trim.commands)}",
        "min_rad = [0.0, -1.0, -1.0, -1.0]",
        "max_rad = [1.0, 1.0, 1.0, 1.0]",
        "# a floating actuator's absolute command: a surface at zero deflection, the throttle at 0 (engine out);",
        "# the actuator bank's floating hypotheses carry the affine term effect_j B_j (floating_j - trim_j).",
        "# floating_effect [measured]: the engine out's thrust change over the linear model's (secant over",
        "# tangent: the thrust is not linear in the throttle); a surface's position change on going to 0 over",
        "# the linear one (its actuator's hysteresis stops it short of zero)",
        "floating_rad = [0.0, 0.0, 0.0, 0.0]",
        f"floating_effect = {_vec(record['floating_effect'])}",
        "",
        "[model]",
        'states = ["u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "h", "ug", "vg", "wg", "pg", "qg", "rg",',
        '          "d_throttle", "d_aileron", "d_elevator", "d_rudder"]',
        f"A = {_mat(A)}",
        f"B = {_mat(B)}",
        "",
        "[process_noise]",
        "# White-noise accelerations standing in for turbulence and for what the linear model misses (the",
        "# engine lag, the nonlinearity over a climb): [design] sized so that light-to-moderate turbulence",
        "# is not taken for a failure.",
        f"velocity_psd = {_vec(VELOCITY_PSD)}   # (m/s^2)^2/Hz on u', v', w'",
        f"rate_psd = {_vec(RATE_PSD)}       # (rad/s^2)^2/Hz on p', q', r'",
        f"attitude_psd = {_vec(attitude_psd(record))}   # (rad/s)^2/Hz on phi', theta', psi'",
        "# [measured]: phi' theta' psi' are the Euler kinematics at the trim attitude; away from it they miss",
        "# ~ d_theta r, d_phi r and d_phi q: 2 (d x sigma_rate)^2 tau, pitch excursion"
        f" {EULER_PITCH_EXCURSION_RAD:g} rad, bank {EULER_BANK_EXCURSION_RAD:g} rad,",
        f"# sigma_rate {ROT_SIGMA_RAD_S:g} rad/s, tau = {ROT_SCALE_M:g} m / V; excursions measured on the c172x's",
        "# climb in moderate turbulence (without it its roll estimate lagged the truth by 1.5 AHRS sigma",
        "# and the AHRS was declared channel:phi 6-24 times an hour of nominal flight).",
        f"disturbance_psd = {_vec(wind_psd(record))}",
        "# on ug' vg' wg' ((m/s^2)^2/Hz) [measured]: JSBSim's moderate turbulence moves the wind ~0.19 m/s per",
        "# 10 ms; the wind decays with tau = L / V, L = 1750 ft (MIL-F-8785C above 2000 ft). On pg' qg' rg'",
        f"# ((rad/s^2)^2/Hz): 2 sigma^2 / tau, sigma {ROT_SIGMA_RAD_S:g} rad/s, tau = {ROT_SCALE_M:g} m / V",
        "# [measured].",
        "# On the actuator positions: the backlash measured on the aircraft (command units: "
        + ", ".join(f"{a} {b:.3g}" for a, b in zip(ACTUATOR_NAMES, record["actuator_backlash"], strict=True))
        + ")",
        f"# as a position error of b/2 held for {BACKLASH_HOLD_S:g} s: 2 (b/2)^2 T / tau^2.",
        "",
        "# Sensors: z = c0 + C x + D u + v; c0 = JSBSim's outputs at the trim; C, D by kinematics (accel:",
        "# specific force at the centre of gravity = rotated derivative of the velocity minus gravity).",
    ]
    for name, rate, channels, sigma, why in SENSORS:
        c0, C, D = rows[name]
        lines += [
            "",
            f"[sensors.{name}]",
            f"rate_hz = {_num(rate)}",
            f"channels = [{', '.join(_quote(c) for c in channels)}]",
            f"sigma = {_vec(sigma)}   # [part] {why}",
            f"c0 = {_vec(c0)}",
            f"C = {_mat(C)}",
            f"D = {_mat(D)}",
        ]
    lines += [
        "",
        "[controller]",
        "# The built-in FCS and the MM-FTC's per-hypothesis LQRs: discrete LQR with integral action on the",
        "# climb-rate error. Bryson's rule, 1 / (allowed deviation)^2: 1 m/s of speed, 2 m/s of lateral",
        "# velocity (it is mostly heading x speed), 0.5 m/s of vertical speed, 0.5 rad/s of rate, 0.1 rad",
        "# of roll and pitch, 0.2 rad of heading; commands: 0.2 of throttle, aileron and rudder, 0.1 of",
        "# elevator (the surface with the most authority per unit).",
        'states = ["u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "ug", "vg", "wg", "pg", "qg", "rg",',
        '          "d_throttle", "d_aileron", "d_elevator", "d_rudder"]',
        f"state_weights = {_vec(STATE_WEIGHTS)}",
        f"integral_weight = {_num(INTEGRAL_WEIGHT)}",
        f"actuator_weights = {_vec(ACTUATOR_WEIGHTS)}",
        f"climb_ramp_s = {_num(CLIMB_RAMP_S)}",
        "",
    ]
    return "\n".join(lines)


def condition_text(aircraft: str, speed_kt: float, altitude_ft: float) -> str:
    return f"{aircraft} at {speed_kt:g} kt, {altitude_ft:g} ft"


def generate(
    aircraft: str, speed_kt: float, altitude_ft: float, out: Path, *, timeout_s: float = DEFAULT_TIMEOUT_S
) -> Path:
    """Trim, linearise, write and validate; ``out`` appears only when everything passed.

    Raises
    ------
    ConfigError
        One line: ``<aircraft> at <V> kt, <H> ft: <failing check>``.
    """
    from fdi_monitor.config import load_vehicle

    where = condition_text(aircraft, speed_kt, altitude_ft)
    if not (math.isfinite(speed_kt) and speed_kt > 0.0 and math.isfinite(altitude_ft)):
        raise ConfigError(f"{where}: expected a speed > 0 kt and a finite altitude")
    try:
        record = run_bounded(_trim_and_linearise, (aircraft, speed_kt, altitude_ft), timeout_s)
    except TrimError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    text = vehicle_text(aircraft, speed_kt, altitude_ft, record)
    out = Path(out)
    directory = out.parent if str(out.parent) else Path(".")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=directory)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        try:
            load_vehicle(tmp)
        except ConfigError as exc:
            check = "; ".join(line.replace(str(tmp), "").lstrip(": ") for line in str(exc).splitlines())
            raise ConfigError(f"{where}: generated model fails validation: {check}") from exc
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return out


__all__ = ["DEFAULT_TIMEOUT_S", "KT", "generate", "model_matrices", "run_bounded", "sensor_rows", "vehicle_text"]
