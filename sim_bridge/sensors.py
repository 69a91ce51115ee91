"""Multirate sensor sampling on exact times, with every sensor fault mode of the scenario contract.

Sample ``n`` of a sensor at rate ``f`` is taken at ``t = n / f`` exactly (computed from ``n``, never
accumulated, so the 3 Hz air-data sensor does not drift against the 100 Hz base tick). A sample that
falls between two base ticks reads the state linearly interpolated between them, with the actuator
held (zero-order hold) over the interval.

Fault semantics (what the sensor outputs; ``y`` is the noise-free reading ``c0 + C x + D u``, ``n`` a
standard normal draw, ``sigma`` the sensor's noise):

==========  ==========================================================================
no_signal   ``sigma n`` on every channel: noise about zero in absolute terms
channel     ``sigma n`` on the named channel; the others read normally
noisy       ``y + scale sigma n`` (on ``channel`` only, if given)
stuck       the last output before onset, frozen (on ``channel`` only, if given)
bias        ``y + value + sigma n`` (on ``channel`` only, if given)
==========  ==========================================================================
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fdi_monitor.fdi.samples import Sample
from fdi_monitor.model.scenario import FaultSpec
from fdi_monitor.model.vehicle import FloatArray, SensorModel

_EPS = 1e-9


@dataclass
class _SensorState:
    model: SensorModel
    rng: np.random.Generator
    next_index: int = 0
    last_output: FloatArray | None = None
    stuck_value: FloatArray | None = None
    stuck_fault: FaultSpec | None = None


class SensorSuite:
    """Generates the samples of every sensor due in a base-tick interval."""

    def __init__(self, sensors: Sequence[SensorModel], base_rate_hz: float, rngs: Sequence[np.random.Generator]):
        self._base_rate_hz = base_rate_hz
        self._states = [_SensorState(s, r) for s, r in zip(sensors, rngs, strict=True)]

    def due(self, k: int) -> list[tuple[int, float, int]]:
        """``(sensor index, sample time, sample number)`` of every sample in ``(t_{k-1}, t_k]``."""
        out = []
        for i, st in enumerate(self._states):
            rate = st.model.rate_hz
            # sample n is due at tick k when n / rate <= k / base_rate (integer-safe comparison)
            while st.next_index * self._base_rate_hz <= k * rate + _EPS:
                out.append((i, st.next_index / rate, st.next_index))
                st.next_index += 1
        out.sort(key=lambda item: (item[1], item[0]))
        return out

    def sample(
        self,
        index: int,
        t_s: float,
        x: FloatArray,
        u_eff: FloatArray,
        faults: Sequence[FaultSpec],
    ) -> Sample:
        """The (possibly faulty) reading of sensor ``index`` at ``t_s`` for true state ``x``."""
        return self.sample_reading(index, t_s, self._states[index].model.predict(x, u_eff), faults)

    def sample_reading(self, index: int, t_s: float, y: FloatArray, faults: Sequence[FaultSpec]) -> Sample:
        """The (possibly faulty) reading of sensor ``index`` at ``t_s`` whose noise-free value is ``y``
        (a plant that computes its sensors' truth itself: the JSBSim plant)."""
        st = self._states[index]
        model = st.model
        noise = st.rng.standard_normal(model.size) * model.sigma
        out = y + noise
        fault = next((f for f in faults if f.target == f"sensor:{model.name}"), None)
        if fault is not None:
            mask = self._mask(model, fault)
            if fault.mode in ("no_signal", "channel"):
                out = np.where(mask, noise, out)
            elif fault.mode == "noisy":
                scale = 10.0 if fault.scale is None else fault.scale
                out = np.where(mask, y + scale * noise, out)
            elif fault.mode == "bias":
                out = np.where(mask, out + (0.0 if fault.value is None else fault.value), out)
            elif fault.mode == "stuck":
                held = st.stuck_value
                if st.stuck_fault is not fault or held is None:
                    held = out.copy() if st.last_output is None else st.last_output.copy()
                st.stuck_fault, st.stuck_value = fault, held
                out = np.where(mask, held, out)
        if fault is None or fault.mode != "stuck":
            st.stuck_fault = None
        st.last_output = out
        return Sample(t_s, model.name, out)

    @staticmethod
    def _mask(model: SensorModel, fault: FaultSpec) -> np.ndarray:
        if fault.mode == "no_signal" or fault.channel is None:
            return np.ones(model.size, dtype=bool)
        return np.array([c == fault.channel for c in model.channels])
