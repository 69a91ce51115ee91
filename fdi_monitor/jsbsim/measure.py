"""What ``fdi-monitor model jsbsim`` measures on the aircraft beyond JSBSim's linearisation (runs in the
generator's child process, on fresh trimmed FDMs): each actuator's lag and backlash, and the effect of a
floating actuator (zero command; the throttle: engine out) over what the linear model predicts for it."""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from fdi_monitor.jsbsim.aircraft import ACTUATOR_NAMES, COMMANDS, RESPONSE_PROPERTIES, TrimError, trimmed_fdm

#: Step of each command used to measure the actuator's lag: throttle small (the engine is nonlinear);
#: surfaces 0.2 of travel, beyond the c172x elevator actuator's hysteresis (0.05 rad wide), which a
#: smaller step would not move at all.
_STEPS: Final = (0.02, 0.2, 0.2, 0.2)
#: Shortest time constant kept (below a fifth of the 10 ms base period a lag is no lag).
_MIN_TAU_S: Final = 0.002


def actuator_time_constants(aircraft: str, speed_kt: float, altitude_ft: float) -> tuple[list[float], list[float]]:
    """Per actuator, the time to 63 % of the response to a step of its command (from the trim, on a fresh
    trimmed FDM, the aircraft otherwise frozen at its trim commands): the engine's thrust for the
    throttle, the surface position for the others; and the actuator's backlash (hysteresis) in command
    units: how far the surface stays from where it was when the command steps back (0 for the throttle)."""
    taus, backlash = [], []
    for j, (command, response) in enumerate(zip(COMMANDS, RESPONSE_PROPERTIES, strict=True)):
        fdm = trimmed_fdm(aircraft, speed_kt, altitude_ft)
        dt = fdm.get_delta_t()
        before = fdm[response]
        fdm[command] = fdm[command] + _STEPS[j]
        horizon_s = 4.0 if j == 0 else 0.5
        trace = []
        for _ in range(round(horizon_s / dt)):
            fdm.run()
            trace.append(fdm[response] - before)
        final = trace[-1]
        if final == 0.0:
            raise TrimError(f"the {ACTUATOR_NAMES[j]} command moves nothing ({response} did not respond)")
        reached = next(i for i, v in enumerate(trace) if abs(v) >= 0.632 * abs(final))
        taus.append(max(_MIN_TAU_S, (reached + 0.5) * dt))
        if j == 0:
            backlash.append(0.0)
            continue
        fdm[command] = fdm[command] - _STEPS[j]
        for _ in range(round(horizon_s / dt)):
            fdm.run()
        # below 1e-6 of travel it is rounding, not backlash
        width = abs(fdm[response] - before) / abs(final) * _STEPS[j]
        backlash.append(width if width > 1e-6 else 0.0)
    return taus, backlash


#: How long the engine is left to stop, and the window at the end of it over which the thrust is averaged.
_ENGINE_OUT_S: Final = 6.0
_ENGINE_OUT_AVERAGE_S: Final = 1.0
#: How long a surface is left to reach a new command.
_SURFACE_SETTLE_S: Final = 1.0


def floating_effects(aircraft: str, speed_kt: float, altitude_ft: float) -> list[float]:
    """Per actuator, the effect of failing floating (to absolute command 0) over what the linear model
    predicts for it: the secant over the tangent. The throttle: ``(T_out - T_trim) / (0 - throttle_trim)``
    over ``dT / dthrottle`` at the trim (a 0.02 step, as the lag measurement), with ``T_out`` the thrust
    of the stopped engine's windmilling propeller, averaged over the last second of 6 s of engine out
    (the aircraft otherwise at its trim commands; its airspeed falls ~5 %). JSBSim's thrust is far from
    linear in the throttle: the tangent at the c172x's cruise trim is ~2.7x the secant, so the linear
    model alone would predict 2.7x the deceleration of an engine out. A surface: how far its position
    moves when its command goes from the trim to 0 (1 s, the aircraft otherwise at its trim commands)
    over the ``(0 - trim) x`` its travel per command unit on the trim's side (JSBSim scales each half of
    the command linearly onto the travel): the c172x elevator's 0.05 rad hysteresis stops it 0.025 rad
    short of zero, 0.79 of the way. Its forces are taken linear in its position (not measured)."""
    thrust = RESPONSE_PROPERTIES[0]
    fdm = trimmed_fdm(aircraft, speed_kt, altitude_ft)
    dt = fdm.get_delta_t()
    t_trim, u_trim = fdm[thrust], fdm[COMMANDS[0]]
    fdm[COMMANDS[0]] = u_trim + _STEPS[0]
    for _ in range(round(4.0 / dt)):
        fdm.run()
    tangent = (fdm[thrust] - t_trim) / _STEPS[0]
    fdm = trimmed_fdm(aircraft, speed_kt, altitude_ft)
    fdm[COMMANDS[0]] = 0.0
    fdm["propulsion/engine/set-running"] = 0
    tail: list[float] = []
    steps = round(_ENGINE_OUT_S / dt)
    for k in range(steps):
        fdm.run()
        if k >= steps - round(_ENGINE_OUT_AVERAGE_S / dt):
            tail.append(fdm[thrust])
    secant = (float(np.mean(tail)) - t_trim) / (0.0 - u_trim)
    if not tangent > 0.0 or not math.isfinite(secant):
        raise TrimError(f"the throttle's thrust does not respond at the trim (dT/dthrottle = {tangent:.3g})")
    effects = [secant / tangent]
    for j in range(1, len(COMMANDS)):
        command, position = COMMANDS[j], RESPONSE_PROPERTIES[j]
        ends = []
        for value in (-1.0, 1.0):
            fdm = trimmed_fdm(aircraft, speed_kt, altitude_ft)
            fdm[command] = value
            for _ in range(round(_SURFACE_SETTLE_S / dt)):
                fdm.run()
            ends.append(fdm[position])
        fdm = trimmed_fdm(aircraft, speed_kt, altitude_ft)
        trim_command, trim_position = fdm[command], fdm[position]
        fdm[command] = 0.0
        for _ in range(round(_SURFACE_SETTLE_S / dt)):
            fdm.run()
        linear = (0.0 - trim_command) * (ends[1] if trim_command >= 0.0 else -ends[0])
        # a surface trimmed at (almost) zero: floating changes nothing either way, its effect is moot
        effects.append(1.0 if abs(linear) < 1e-9 else max(0.0, (fdm[position] - trim_position) / linear))
    return effects
