"""What the monitor says, on MAVLink (system = the vehicle's sysid, component 191, MAVLink 2) and MQTT.

- HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) at 1 Hz;
- a STATUSTEXT per event (:attr:`~fdi_monitor.fdi.decision.Event.text`): declared MAV_SEVERITY_CRITICAL,
  cleared MAV_SEVERITY_NOTICE, ``FDI <target> <mode> p=<p>`` (cleared: ``FDI <target> <mode> cleared
  p=<p>``; a loss of effectiveness adds `` eff=<e>``), and
  ``FDI restart: <reason>`` (NOTICE) when the filter starts afresh; over 50 bytes chunked;
- NAMED_VALUE_FLOAT indicators (:data:`INDICATOR_NAMES`), one datagram per round;
- with the MM-FTC, SET_ACTUATOR_CONTROL_TARGET (group 0, the actuators normalised, in the vehicle
  file's order), to the vehicle only (not to mirrors).

The texts and names are contracts: docs/mavlink.md. Every send goes through the node's
:class:`~fdi_monitor.mavlink.linkset.LinkSet` (tlog, mirrors), and never raises.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.fdi.decision import Event
from fdi_monitor.mavlink.statustext import StatusTextEncoder

__all__ = [
    "ACTUATOR_INDICATORS",
    "DROPS_INDICATOR",
    "INDICATOR_NAMES",
    "MONITOR_COMPID",
    "SENSOR_INDICATORS",
    "MonitorOutputs",
    "actuator_indicator",
]

MONITOR_COMPID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191

#: NAMED_VALUE_FLOAT names (<= 10 characters): per sensor, the posterior that it has failed (sum over its
#: failure modes); per actuator, the posterior that it floats; and the count of dropped inputs.
SENSOR_INDICATORS = {"gyro": "gyro_fail", "accel": "accel_fail", "ahrs": "ahrs_fail", "gps": "gps_fail",
                     "air_data": "air_fail"}


def actuator_indicator(name: str) -> str:
    """An actuator's indicator name, from the vehicle file's actuator name: its letters and digits, at most
    six, then ``_flt`` (``coll_L`` -> ``collL_flt``, ``elevator`` -> ``elevat_flt``)."""
    return "".join(c for c in name if c.isalnum())[:6] + "_flt"


#: The bundled Eagle-Eye's (another vehicle's come from its actuator names, :func:`actuator_indicator`).
ACTUATOR_INDICATORS = {a: actuator_indicator(a) for a in ("coll_L", "coll_R", "lon_L", "lon_R", "flap_L", "flap_R",
                                                          "elev")}
DROPS_INDICATOR = "fdi_drops"
INDICATOR_NAMES = (*SENSOR_INDICATORS.values(), *ACTUATOR_INDICATORS.values(), DROPS_INDICATOR)

#: STATUSTEXT severity per event action (a cleared event: NOTICE)
_SEVERITY = {"declared": mavlink2.MAV_SEVERITY_CRITICAL, "held": mavlink2.MAV_SEVERITY_WARNING}

Send = Callable[[Sequence[Any], bool], None]
"""``send(messages, mirror)``: the node's fan-out (mirror False: to the vehicle's link only)."""


class MonitorOutputs:
    """Encodes the monitor's messages with its own codec and hands them to ``send``; with an MQTT
    publisher attached (:attr:`mqtt`), events, the active fault set and indicators go there too."""

    def __init__(self, *, vehicle_sysid: int, vehicle_compid: int, send: Send) -> None:
        self._codec = mavlink2.MAVLink(None, vehicle_sysid, MONITOR_COMPID)
        self._texts = StatusTextEncoder(self._codec)
        self._send = send
        self._vehicle = (vehicle_sysid, vehicle_compid)
        self.mqtt: Any = None   # fdi_monitor.live.mqtt.MqttPublisher, attached once it runs

    def event(self, e: Event, active: list[tuple[str, str]]) -> None:
        severity = _SEVERITY.get(e.action, mavlink2.MAV_SEVERITY_NOTICE)
        self._send(self._texts.encode(severity, e.text), True)
        if self.mqtt is not None:
            self.mqtt.publish_event(e.as_dict())
            self.mqtt.set_faults(e.t_s, active)

    def restart(self, reason: str) -> None:
        self._send(self._texts.encode(mavlink2.MAV_SEVERITY_NOTICE, f"FDI restart: {reason}"), True)

    def heartbeat(self) -> None:
        self._send([self._codec.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID,
                                                 0, 0, mavlink2.MAV_STATE_ACTIVE)], True)

    def indicators(self, t_s: float, values: Mapping[str, float]) -> None:
        t_ms = max(0, round(t_s * 1e3))
        self._send([self._codec.named_value_float_encode(t_ms, name.encode(), value)
                    for name, value in values.items()], True)
        if self.mqtt is not None:
            self.mqtt.set_indicators(t_s, dict(values))

    def control(self, t_s: float, normalised: NDArray[np.float64]) -> None:
        """SET_ACTUATOR_CONTROL_TARGET group 0: ``normalised`` (each in [-1, 1]) then zeros to 8."""
        controls = [float(v) for v in normalised] + [0.0] * (8 - len(normalised))
        self._send([self._codec.set_actuator_control_target_encode(round(t_s * 1e6), 0, *self._vehicle, controls)],
                   False)
