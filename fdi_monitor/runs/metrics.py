"""The one scorer: what a run's trace says about detection, estimation and control.

Every driver's trace (:class:`~fdi_monitor.runs.trace.RunTrace`) is scored here: ``simulate``,
``replay`` (without truth: estimation and detection scoring need the true state and the injected
faults), the live ``demo`` and the benchmarks that call ``run_simulation``. The fields are the
``metrics`` of result.json (docs/files.md).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.control.reference import manoeuvre_altitude
from fdi_monitor.model.scenario import Manoeuvre
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.trace import RunTrace

__all__ = ["control_metrics", "metrics"]

FloatArray = NDArray[np.float64]


def control_metrics(model: VehicleModel, trace: RunTrace, manoeuvre: Manoeuvre) -> dict[str, object]:
    """Issue-4 control metrics: climb-rate RMS error from the first fault onset to the end, attitude
    and altitude excursions, and stability (attitude < 30 deg and body speeds < 20 m/s throughout);
    ``attitude_rms_error_deg``: the RMS of the roll and pitch angles (the hover and the vertical climb hold
    them level) over the same window as the climb-rate error."""
    if trace.x_true is None or trace.climb_rate_cmd_mps is None:
        return {}
    ix = model.state_index
    climb = -trace.x_true[:, ix("w")]
    onset = min((f.start_s for f in trace.faults), default=0.0)
    after = trace.t_s >= onset
    ramp = model.spec.controller.climb_ramp_s
    profile = np.array([manoeuvre_altitude(manoeuvre, t, ramp) for t in trace.t_s])
    attitude = float(np.degrees(np.max(np.abs(trace.x_true[:, [ix("phi"), ix("theta")]]))))
    speed = float(np.max(np.abs(trace.x_true[:, [ix("u"), ix("v"), ix("w")]])))
    return {
        "controller": trace.controller,
        "probe": trace.probe,
        "climb_rate_rms_error_mps": float(np.sqrt(np.mean((climb[after] - trace.climb_rate_cmd_mps[after]) ** 2))),
        "max_attitude_deg": attitude,
        "attitude_rms_error_deg": float(np.degrees(np.sqrt(np.mean(
            np.sum(trace.x_true[after][:, [ix("phi"), ix("theta")]] ** 2, axis=1))))),
        "max_altitude_error_m": float(np.max(np.abs(trace.x_true[:, ix("h")] - profile))),
        "max_body_speed_mps": speed,
        "stable": bool(attitude < 30.0 and speed < 20.0),
    }


def _rms(values: FloatArray) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else None


def metrics(model: VehicleModel, trace: RunTrace, *, clear_within_s: float = 1.5) -> dict[str, object]:
    """Estimation errors inside and outside failure windows, and per-fault detection results."""
    out: dict[str, object] = {}
    if trace.x_true is not None:
        err = trace.x_est - trace.x_true
        inside = np.zeros(len(trace.t_s), dtype=bool)
        for f in trace.faults:
            end = np.inf if f.end_s is None else f.end_s
            inside |= (trace.t_s >= f.start_s) & (trace.t_s < end)
        ix = model.state_index
        for where, mask in (("in_failure", inside), ("outside_failure", ~inside)):
            block: dict[str, float | None] = {"h_m": _rms(err[mask, ix("h")])}
            for s in ("phi", "theta", "psi"):
                rms = _rms(err[mask, ix(s)])
                block[f"{s}_deg"] = None if rms is None else float(np.degrees(rms))
            out[f"rms_error_{where}"] = block
        out["max_abs_altitude_error_m"] = float(np.max(np.abs(err[:, ix("h")])))
    detections = []
    explained: set[int] = set()
    for f in trace.faults:
        declared = next(
            (i for i, e in enumerate(trace.events)
             if e.action == "declared" and e.target == f.target and e.mode == f.label and e.t_s >= f.start_s
             and (f.end_s is None or e.t_s < f.end_s + 1e-9)),
            None,
        )
        row: dict[str, object] = {"target": f.target, "mode": f.label, "start_s": f.start_s, "end_s": f.end_s}
        if declared is None:
            row.update(detected=False)
        else:
            explained.add(declared)
            d = trace.events[declared]
            row.update(detected=True, declared_s=d.t_s, delay_s=round(d.t_s - f.start_s, 6))
            cleared = next(
                (i for i, e in enumerate(trace.events)
                 if i > declared and e.action == "cleared" and e.target == f.target and e.mode == f.label),
                None,
            )
            if cleared is not None:
                explained.add(cleared)
                row["cleared_s"] = trace.events[cleared].t_s
                if f.end_s is not None:
                    row["clear_delay_s"] = round(trace.events[cleared].t_s - f.end_s, 6)
        detections.append(row)
    out["faults"] = detections
    # a sensor reported stale fell silent (the link, or the end of a live run): silence is not a failure,
    # so it is listed on its own, not as a false declaration
    false = [e.as_dict() for i, e in enumerate(trace.events)
             if e.action == "declared" and i not in explained and e.mode != "stale"]
    out["false_declarations"] = false
    out["stale_reports"] = [e.as_dict() for e in trace.events if e.action == "declared" and e.mode == "stale"]
    # what a declared failure kept from being declared (decision.held_events): not declarations
    out["held"] = [e.as_dict() for e in trace.events if e.action == "held"]
    out["all_faults_identified"] = all(bool(d["detected"]) for d in detections)
    out["clear_within_s"] = clear_within_s
    return out
