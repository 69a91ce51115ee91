"""The climb command: the one definition of the reference every controller and every score uses.

The manoeuvre (``[manoeuvre]`` of a scenario file) is a hover until ``climb_start_s``, then a climb
at ``climb_rate_mps`` reached along a linear ramp of ``ramp_s`` (the vehicle file's
``[controller] climb_ramp_s``, so that the command is one an FCS can follow without saturating).
A manoeuvre with a ``climb_end_s`` (set by the benchmarks; scenario files have no such key) levels off
there along the same ramp. The SITL's FCS, the MM-FTC (offline and live) and the control metrics all
call these functions, through :func:`manoeuvre_climb_rate` and :func:`manoeuvre_altitude` where they hold
a :class:`~fdi_monitor.model.scenario.Manoeuvre` (so that a field the manoeuvre gains reaches every one).
"""

from __future__ import annotations

from fdi_monitor.model.scenario import Manoeuvre

__all__ = ["climb_altitude_profile", "climb_rate_command", "manoeuvre_altitude", "manoeuvre_climb_rate"]


def climb_rate_command(
    t_s: float, climb_start_s: float, climb_rate_mps: float, ramp_s: float, climb_end_s: float | None = None
) -> float:
    """Hover until ``climb_start_s``, then a linear ramp to ``climb_rate_mps`` over ``ramp_s``; from
    ``climb_end_s`` (if given) the same ramp back to 0."""
    if climb_end_s is not None:
        return (climb_rate_command(t_s, climb_start_s, climb_rate_mps, ramp_s)
                - climb_rate_command(t_s, climb_end_s, climb_rate_mps, ramp_s))
    if t_s < climb_start_s:
        return 0.0
    if ramp_s <= 0.0:
        return climb_rate_mps
    return climb_rate_mps * min(1.0, (t_s - climb_start_s) / ramp_s)


def climb_altitude_profile(
    t_s: float, climb_start_s: float, climb_rate_mps: float, ramp_s: float, climb_end_s: float | None = None
) -> float:
    """Commanded altitude change (integral of :func:`climb_rate_command`), metres above the hover point."""
    if climb_end_s is not None:
        return (climb_altitude_profile(t_s, climb_start_s, climb_rate_mps, ramp_s)
                - climb_altitude_profile(t_s, climb_end_s, climb_rate_mps, ramp_s))
    if t_s < climb_start_s:
        return 0.0
    tau = t_s - climb_start_s
    if ramp_s <= 0.0:
        return climb_rate_mps * tau
    if tau < ramp_s:
        return 0.5 * climb_rate_mps * tau * tau / ramp_s
    return climb_rate_mps * (0.5 * ramp_s + (tau - ramp_s))


def manoeuvre_climb_rate(m: Manoeuvre, t_s: float, ramp_s: float) -> float:
    """:func:`climb_rate_command` of manoeuvre ``m`` at ``t_s``."""
    return climb_rate_command(t_s, m.climb_start_s, m.climb_rate_mps, ramp_s, m.climb_end_s)


def manoeuvre_altitude(m: Manoeuvre, t_s: float, ramp_s: float) -> float:
    """:func:`climb_altitude_profile` of manoeuvre ``m`` at ``t_s``."""
    return climb_altitude_profile(t_s, m.climb_start_s, m.climb_rate_mps, ramp_s, m.climb_end_s)
