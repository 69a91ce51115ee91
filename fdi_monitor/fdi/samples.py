"""Typed inputs of the pipeline: timestamped sensor samples and actuator commands.

Offline simulation, the live service and tlog replay all turn their data into these two types; the
numerical core sees nothing else. Construction validates (finite values, known length) so bad data is
rejected at the boundary with :class:`~fdi_monitor.errors.InputError` and never enters a filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.errors import InputError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Sample:
    """One reading of one sensor: all its channels, taken at vehicle time ``t_s``."""

    t_s: float
    sensor: str
    z: FloatArray

    def __post_init__(self) -> None:
        if not math.isfinite(self.t_s):
            raise InputError(f"sample of {self.sensor!r}: time {self.t_s!r} is not finite")
        z = np.asarray(self.z, dtype=np.float64)
        if z.ndim != 1:
            raise InputError(f"sample of {self.sensor!r} at t={self.t_s}: expected a 1-D vector, got shape {z.shape}")
        if not np.isfinite(z).all():
            raise InputError(f"sample of {self.sensor!r} at t={self.t_s}: non-finite value in {z.tolist()}")
        object.__setattr__(self, "z", z)

    @classmethod
    def prechecked(cls, t_s: float, sensor: str, z: FloatArray) -> Sample:
        """A sample whose maker has already checked what construction checks (finite time; ``z`` a
        fresh 1-D float64 array of finite values): the decoders' per-message path, where those checks
        were a tenth of the cost of a sample."""
        sample = object.__new__(cls)
        object.__setattr__(sample, "t_s", t_s)
        object.__setattr__(sample, "sensor", sensor)
        object.__setattr__(sample, "z", z)
        return sample


@dataclass(frozen=True)
class ActuatorCommand:
    """Commanded actuator perturbations from trim (rad), applied from vehicle time ``t_s`` on."""

    t_s: float
    delta_rad: FloatArray

    def __post_init__(self) -> None:
        if not math.isfinite(self.t_s):
            raise InputError(f"actuator command: time {self.t_s!r} is not finite")
        d = np.asarray(self.delta_rad, dtype=np.float64)
        if d.ndim != 1 or not np.isfinite(d).all():
            raise InputError(f"actuator command at t={self.t_s}: expected a finite 1-D vector, got {d.tolist()}")
        object.__setattr__(self, "delta_rad", d)

    @classmethod
    def prechecked(cls, t_s: float, delta_rad: FloatArray) -> ActuatorCommand:
        """A command whose maker has already checked what construction checks (see
        :meth:`Sample.prechecked`)."""
        command = object.__new__(cls)
        object.__setattr__(command, "t_s", t_s)
        object.__setattr__(command, "delta_rad", delta_rad)
        return command


@dataclass(frozen=True)
class TimelineRestart:
    """Vehicle time restarted (a reboot: it went back) or jumped ahead (a long link gap): the filter
    must start afresh. ``previous_s`` is the old timeline's latest time, ``t_s`` the new one's first."""

    previous_s: float
    t_s: float

    @property
    def reason(self) -> str:
        if self.t_s < self.previous_s:
            return f"vehicle time restarted ({self.previous_s:.2f} s -> {self.t_s:.2f} s)"
        return f"vehicle time jumped {self.t_s - self.previous_s:.2f} s ahead (link gap)"
