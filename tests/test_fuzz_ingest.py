"""Fuzzing the monitor's ingest path: datagram bytes -> link decoder -> sensor decoder -> pipeline.

100,000 hostile or broken datagrams, interleaved with a live vehicle's real traffic, go through the
same objects the live service uses (its Link link's datagram handler and its message handler;
no socket, so every datagram is accounted for). Nothing may raise, no non-finite value may reach the
filter, every datagram must be either delivered as good messages or counted by reason, and a fault
injected after the storm must still be declared. The live variant (a flood over real UDP while the
monitor watches a real SITL) is in test_live_flood.py.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.dialects.v20.common import MAVLink

from fdi_monitor.config import load_monitor_config
from fdi_monitor.fdi.samples import Sample
from fdi_monitor.live.service import MonitorService, ServiceOptions
from fdi_monitor.mavlink.link import Link
from fdi_monitor.mavlink.linkset import LinkSet, PinPolicy
from fdi_monitor.mavlink.sensor_map import parse_sensor_map
from fdi_monitor.mavlink.url import parse_url
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import Scenario, parse_scenario
from fdi_monitor.model.vehicle import VehicleModel
from sim_bridge.messages import MessageEncoder
from sim_bridge.sim import Simulation

VEHICLE_PEER = ("127.0.0.1", 14555)
N_FUZZ = 100_000
BAD_FLOATS = (math.nan, math.inf, -math.inf, 3.0e38, -3.0e38, 1e12)


class Harness:
    """The live service's ingest objects, driven synchronously."""

    def __init__(self, model: VehicleModel, config: MonitorConfig) -> None:
        smap = parse_sensor_map(None, source="<defaults>", model=model)
        self.service = MonitorService(model, config, smap, ServiceOptions(link="udpin:127.0.0.1:0"))
        links = LinkSet(self.service.inbox.put, tlog=None, pin=PinPolicy(1, 1), codec=MAVLink(None, 1, 191),
                        counters=self.service.counters)
        self.link = Link(parse_url("udpin:127.0.0.1:0"), src_system=1, src_component=191,
                         on_message=links._received, peer_filter=None, peer_timeout_s=5.0, max_peers=8)
        links.links.append(self.link)
        self.service._links = links
        self.bad_samples: list[Sample] = []
        pipe = self.service.pipeline
        inner: Callable[[Sample], Any] = pipe.on_sample

        def checked(sample: Sample) -> Any:
            if not (math.isfinite(sample.t_s) and np.all(np.isfinite(sample.z))):
                self.bad_samples.append(sample)
            return inner(sample)

        pipe.on_sample = checked  # type: ignore[method-assign]

    def feed(self, data: bytes, peer: tuple[str, int] = VEHICLE_PEER) -> int:
        """One datagram through the link and the handler; returns how many good messages it gave."""
        before = self.link.counters.get("rx_messages", 0)
        self.link.on_datagram(data, peer)
        self.service.inbox.take_all(self.service._handle)  # raises if anything inside does: the test fails
        return int(self.link.counters.get("rx_messages", 0) - before)

    def rejections(self) -> int:
        """Every counted rejection, by any layer (the link's, the decoder's, the service's)."""
        link = self.link.counters
        keys = ("bad_data", "unsigned_rejected", "bad_signature", "unknown_msgid", "truncated", "decode_error")
        return (sum(link.get(k, 0) for k in keys) + sum(self.service.decoder.counters.values())
                + sum(v for k, v in self.service.counters.items() if k.startswith("input_error")))


def _scenario(model: VehicleModel, duration_s: float, fault_s: float) -> Scenario:
    return parse_scenario(
        {"name": "fuzz", "duration_s": duration_s, "seed": 11,
         "manoeuvre": {"climb_start_s": 0.0, "climb_rate_mps": 0.0},
         "faults": [{"target": "sensor:ahrs", "mode": "no_signal", "start_s": fault_s}]},
        source="<test>", sensors=model.sensor_channels(), actuators=model.actuators.names,
    )


class Mutator:
    """Hostile and broken datagrams, built from the vehicle's recent real frames."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.recent: list[bytes] = []
        self.kinds: Counter[str] = Counter()
        self._codecs = {k: mavlink2.MAVLink(None, *k) for k in ((1, 1), (2, 1), (1, 7), (255, 190))}

    def _frame(self, t_s: float, sys_comp: tuple[int, int] = (1, 1), special: bool = False,
               timed: bool = False) -> bytes:
        """A well-formed frame at vehicle time ``t_s``; with ``special`` every float is NaN, inf or huge
        (the message types with float fields only); otherwise random plausible values. ``timed``: only
        messages with a time field (VFR_HUD has none: at a wrong time it is just a plausible spoof)."""
        c = self._codecs[sys_comp]
        r = self.rng

        def v() -> float:
            return float(r.choice(BAD_FLOATS)) if special else float(r.normal())

        pick = int(r.integers(4 if special else 5))
        if timed and pick == 2:
            pick = 0
        if pick == 0:
            m = c.attitude_encode(max(0, round(t_s * 1e3)) & 0xFFFFFFFF, v(), v(), v(), v(), v(), v())
        elif pick == 1:
            m = c.highres_imu_encode(max(0, round(t_s * 1e6)), *[v() for _ in range(13)], 0x3F, 0)
        elif pick == 2:
            m = c.vfr_hud_encode(v(), v(), 0, 50, v(), v())
        elif pick == 3:
            m = c.actuator_output_status_encode(max(0, round(t_s * 1e6)), 0x7F, [v() for _ in range(32)])
        else:
            m = c.global_position_int_encode(max(0, round(t_s * 1e3)) & 0xFFFFFFFF, 0, 0, 0, 0,
                                             int(r.integers(-32768, 32767)), int(r.integers(-32768, 32767)), 0, 0)
        return bytes(m.pack(c, force_mavlink1=bool(m.id < 256 and r.random() < 0.1)))

    def next(self, t_s: float) -> bytes:
        r = self.rng
        kind = str(r.choice(["random", "truncated", "bitflip", "unknown_id", "special_values", "foreign",
                             "duplicate", "old", "hours_ahead", "far_back", "concatenated"]))
        self.kinds[kind] += 1
        good = self.recent[int(r.integers(len(self.recent)))] if self.recent else self._frame(t_s)
        if kind == "random":
            return r.bytes(int(r.integers(1, 300)))
        if kind == "truncated":
            return good[: int(r.integers(1, len(good)))]
        if kind == "bitflip":
            b = bytearray(good)
            for _ in range(int(r.integers(1, 4))):
                i = int(r.integers(1, len(b)))  # keep the marker: the frame must be parsed, not skipped
                b[i] ^= 1 << int(r.integers(8))
            return bytes(b)
        if kind == "unknown_id":
            payload = r.bytes(int(r.integers(0, 40)))
            msg_id = int(r.integers(20000, 2**24))
            header = struct.pack("<BBBBBBBBBB", 0xFD, len(payload), 0, 0, 0, 1, 1,
                                 msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16)
            return header + payload + r.bytes(2)
        if kind == "special_values":
            return self._frame(t_s, special=True)
        if kind == "foreign":
            return self._frame(t_s, sys_comp=[(2, 1), (1, 7), (255, 190)][int(r.integers(3))])
        if kind == "duplicate":
            return good
        if kind == "old":   # a reordered packet: an earlier time, plausible values
            return self._frame(max(0.0, t_s - float(r.uniform(0.05, 0.9))), timed=True)
        if kind == "hours_ahead":
            return self._frame(t_s + 3600.0 * float(r.uniform(1.0, 1000.0)), timed=True)
        if kind == "far_back":
            return self._frame(float(r.uniform(0.0, max(0.0, t_s - 1.5))), timed=True)
        parts = [self.recent[int(r.integers(len(self.recent)))] if self.recent else good for _ in range(3)]
        return parts[0] + r.bytes(int(r.integers(0, 20))) + parts[1][: int(r.integers(1, len(parts[1])))] + parts[2]


@pytest.mark.timeout(300)
def test_a_hundred_thousand_hostile_datagrams_change_nothing_and_a_later_fault_is_still_declared(
    model: VehicleModel,
) -> None:
    config = load_monitor_config()
    h = Harness(model, config)
    storm_end_s, fault_s = 11.0, 13.0
    sim = Simulation(model, _scenario(model, 16.0, fault_s))
    codec = mavlink2.MAVLink(None, 1, 1)
    encoder = MessageEncoder(model, codec)
    mut = Mutator(np.random.default_rng(2024))
    n_ticks = round(16.0 * model.spec.base_rate_hz)
    storm_ticks = round((storm_end_s - 1.0) * model.spec.base_rate_hz)
    per_tick = math.ceil(N_FUZZ / storm_ticks)
    sent_fuzz = uncounted = 0
    for _ in range(n_ticks):
        out = sim.tick()
        encoder.advance_position(out.x_true, model.dt_s)
        frames = [bytes(m.pack(codec)) for m in encoder.sensor_messages(out.samples, out.x_true)]
        frames.append(bytes(encoder.actuator_status(out.t_s, out.command_rad).pack(codec)))
        for f in frames:
            assert h.feed(f) == 1
        mut.recent = (mut.recent + frames)[-40:]
        if 1.0 <= out.t_s < storm_end_s and sent_fuzz < N_FUZZ:
            for _ in range(min(per_tick, N_FUZZ - sent_fuzz)):
                data = mut.next(out.t_s)
                peer = VEHICLE_PEER if mut.rng.random() < 0.8 else ("127.0.0.1", 40000 + int(mut.rng.integers(99)))
                before = h.rejections()
                good = h.feed(data, peer)
                if good == 0 and h.rejections() == before:
                    uncounted += 1
                sent_fuzz += 1

    assert sent_fuzz == N_FUZZ
    assert h.bad_samples == []
    assert h.service.counters.get("handler_error", 0) == 0
    # every datagram was used or counted; pymavlink's parser may hold a datagram's bytes as the start of
    # a frame that never completes (then "truncated" counts it), so nothing may be silently lost
    assert uncounted == 0, f"{uncounted} datagrams neither delivered nor counted"
    imm = h.service.pipeline.imm
    assert np.all(np.isfinite(imm.x)) and np.all(np.isfinite(imm.P))
    assert np.array_equal(imm.P, np.transpose(imm.P, (0, 2, 1)))
    assert np.all(np.linalg.eigvalsh(imm.P) > 0)
    dec = h.service.decoder.counters
    for reason in ("time_jump:ATTITUDE", "ignored_other_system", "ignored_other_component"):
        assert dec[reason] > 0, reason
    assert any(k.startswith("non_finite:") for k in dec)
    assert any(k.startswith(("time_backwards:", "repeated_time:")) for k in dec)
    assert h.link.counters["bad_data"] > 0 and h.link.counters["unknown_msgid"] > 0
    assert h.service.total_drops() > 0.5 * N_FUZZ
    # the vehicle's own traffic went on being used, and the storm declared nothing
    declared = [(e.target, e.mode, e.t_s) for e in h.service.events if e.action == "declared"]
    assert [(t, m) for t, m, _ in declared] == [("sensor:ahrs", "no_signal")], (declared, dict(dec))
    assert fault_s <= declared[0][2] <= fault_s + 0.3
    assert h.service.pipeline.restarts == 0
    link = {k: v for k, v in h.link.counters.items() if v}
    print(f"\nfuzz: {sent_fuzz} datagrams ({dict(mut.kinds)}); link {link}; decoder {dict(dec)}; "
          f"drops {h.service.total_drops()}; declared {declared}")
