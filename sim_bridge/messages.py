"""The SITL's MAVLink output: sensor samples to their carrier messages (the docs/mavlink.md sensor table).

=========  =========================  ==================================================
sensor     message                    fields
=========  =========================  ==================================================
gyro       HIGHRES_IMU (100 Hz)       xgyro, ygyro, zgyro  (fields_updated bits 3, 4, 5)
accel      HIGHRES_IMU (every other)  [xacc,] yacc, zacc   (fields_updated bits [0,] 1, 2)
ahrs       ATTITUDE (25 Hz)           roll, pitch, yaw (yaw wrapped to [-pi, pi])
gps        GLOBAL_POSITION_INT        vx, vy (cm/s, int16: 1 cm/s resolution)
air_data   VFR_HUD (3 Hz)             alt, climb, airspeed
=========  =========================  ==================================================

``xacc`` (bit 0) carries the accelerometer's ``ax`` when the vehicle file declares it (channels
``[ax, ay, az]``: the generated JSBSim aircraft); without it (the Eagle-Eye) ``xacc`` is 0 and bit 0 clear.

Time fields carry the exact sample time (HIGHRES_IMU ``time_usec``; ATTITUDE and GLOBAL_POSITION_INT
``time_boot_ms``). VFR_HUD has no time field: it is sent in the same tick as the HIGHRES_IMU that ends
the base period holding the sample, so a receiver stamps it with that vehicle time (at most one base
period, 10 ms, after the exact n/3 s sample time).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.fdi.samples import Sample
from fdi_monitor.model.vehicle import FloatArray, VehicleModel

if TYPE_CHECKING:
    from sim_bridge.sim import TickOutput

# HIGHRES_IMU fields_updated bits (common.xml HIGHRES_IMU_UPDATED_FLAGS)
HIGHRES_XACC = 1 << 0
HIGHRES_YACC = 1 << 1
HIGHRES_ZACC = 1 << 2
HIGHRES_GYRO = (1 << 3) | (1 << 4) | (1 << 5)
HOME_LAT_DEG = 47.2594       # [design] a field near a coastline; only for ground-station maps
HOME_LON_DEG = -122.4515
_EARTH_RADIUS_M = 6_371_000.0


def _int16(value: float) -> int:
    return int(max(-32768, min(32767, round(value))))


class MessageEncoder:
    """Builds the messages of one tick from that tick's samples, true position and commands."""

    def __init__(self, model: VehicleModel, mav: mavlink2.MAVLink) -> None:
        self.model = model
        self.mav = mav
        self._north_m = 0.0
        self._east_m = 0.0
        self._last_gyro = np.zeros(3)
        self._last_ahrs = np.array(model.sensor("ahrs").c0)
        self._last_gps = np.zeros(2)
        # where each accelerometer channel goes in (xacc, yacc, zacc), and its fields_updated bits
        axes = {"ax": 0, "ay": 1, "az": 2}   # the vehicle file allows [ay, az] or [ax, ay, az]
        self._acc_slots = [axes[c] for c in model.sensor("accel").channels]
        self._acc_bits = 0
        for slot in self._acc_slots:
            self._acc_bits |= 1 << slot

    def advance_position(self, x_true: FloatArray, dt_s: float) -> None:
        """Dead-reckon the (unmodelled) horizontal position from the true ground speed, for maps."""
        gps = self.model.sensor("gps")
        vn, ve = gps.C @ x_true
        self._north_m += float(vn) * dt_s
        self._east_m += float(ve) * dt_s

    def tick_messages(self, out: TickOutput, *, heartbeat: bool) -> list[mavlink2.MAVLink_message]:
        """Everything the vehicle sends for one tick of its simulation, in the SITL's order: the sensor
        messages, ACTUATOR_OUTPUT_STATUS, and a HEARTBEAT when ``heartbeat`` (once a second); advances
        the dead-reckoned position first."""
        self.advance_position(out.x_true, self.model.dt_s)
        messages = self.sensor_messages(out.samples, out.x_true)
        messages.append(self.actuator_status(out.t_s, out.command_rad))
        if heartbeat:
            messages.append(self.heartbeat())
        return messages

    def sensor_messages(self, samples: Sequence[Sample], x_true: FloatArray) -> list[mavlink2.MAVLink_message]:
        """The carrier messages for the samples of one tick, in a fixed order (IMU first)."""
        by_sensor: dict[str, list[Sample]] = {}
        for s in samples:
            by_sensor.setdefault(s.sensor, []).append(s)
        out: list[mavlink2.MAVLink_message] = []
        gyro = by_sensor.get("gyro", [])
        accel = by_sensor.get("accel", [])
        if gyro or accel:
            t_s = gyro[-1].t_s if gyro else accel[-1].t_s
            bits = 0
            g = np.zeros(3)
            a = [0.0, 0.0, 0.0]
            if gyro:
                g = gyro[-1].z
                self._last_gyro = g
                bits |= HIGHRES_GYRO
            if accel:
                for slot, value in zip(self._acc_slots, accel[-1].z, strict=True):
                    a[slot] = float(value)
                bits |= self._acc_bits
            out.append(
                self.mav.highres_imu_encode(
                    round(t_s * 1e6), a[0], a[1], a[2], float(g[0]), float(g[1]), float(g[2]),
                    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, bits,
                )
            )
        for s in by_sensor.get("ahrs", []):
            self._last_ahrs = s.z
            yaw = math.remainder(float(s.z[2]), 2.0 * math.pi)
            g = self._last_gyro
            out.append(
                self.mav.attitude_encode(
                    round(s.t_s * 1e3), float(s.z[0]), float(s.z[1]), yaw, float(g[0]), float(g[1]), float(g[2])
                )
            )
        for s in by_sensor.get("gps", []):
            self._last_gps = s.z
            air = self.model.sensor("air_data")
            alt_m = float(air.c0[0] + air.C[0] @ x_true)
            climb = float(air.C[1] @ x_true)
            lat = HOME_LAT_DEG + math.degrees(self._north_m / _EARTH_RADIUS_M)
            lon = HOME_LON_DEG + math.degrees(
                self._east_m / (_EARTH_RADIUS_M * math.cos(math.radians(HOME_LAT_DEG)))
            )
            heading_cdeg = round(math.degrees(float(self._last_ahrs[2])) % 360.0 * 100) % 36000
            out.append(
                self.mav.global_position_int_encode(
                    round(s.t_s * 1e3), round(lat * 1e7), round(lon * 1e7), round(alt_m * 1e3),
                    round((alt_m - air.c0[0]) * 1e3), _int16(s.z[0] * 100.0), _int16(s.z[1] * 100.0),
                    _int16(-climb * 100.0), heading_cdeg,
                )
            )
        for s in by_sensor.get("air_data", []):
            heading_deg = round(math.degrees(float(self._last_ahrs[2]))) % 360
            ground = float(np.hypot(*self._last_gps))
            out.append(
                self.mav.vfr_hud_encode(float(s.z[2]), ground, heading_deg, 0, float(s.z[0]), float(s.z[1]))
            )
        return out

    def actuator_status(self, t_s: float, command_rad: FloatArray) -> mavlink2.MAVLink_message:
        """ACTUATOR_OUTPUT_STATUS: the commanded actuators, normalised to [-1, 1], in contract order."""
        norm = self.model.actuators.normalise(command_rad)
        values = [float(v) for v in norm] + [0.0] * (32 - len(norm))
        return self.mav.actuator_output_status_encode(round(t_s * 1e6), (1 << len(norm)) - 1, values)

    def heartbeat(self) -> mavlink2.MAVLink_message:
        return self.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_VTOL_TILTROTOR,
            mavlink2.MAV_AUTOPILOT_GENERIC,
            mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED,
            0,
            mavlink2.MAV_STATE_ACTIVE,
        )
