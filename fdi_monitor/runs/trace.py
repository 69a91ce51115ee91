"""What a run leaves behind, and the one way every driver records it.

:class:`RunTrace` is the result of any run (``simulate``, ``replay``, the live ``demo``, the
benchmarks): per base tick the FDI estimate and every hypothesis posterior, plus the events, the
faults that were injected (when known) and, for a simulated plant, the truth and the control.

:class:`PipelineDriver` is the one drive step: every source (the simulated plant, a tlog, the live
link) hands it decoded items in vehicle-time order (:data:`Item`: a sensor
:class:`~fdi_monitor.fdi.samples.Sample`, an
:class:`~fdi_monitor.fdi.samples.ActuatorCommand`, or a
:class:`~fdi_monitor.fdi.samples.TimelineRestart` when the vehicle rebooted or the link was down for
long), and it applies them to the pipeline and records one trace row per base tick, taken when the
pipeline is about to leave that tick, i.e. after every sample of the tick. Sources differ only in
where the items come from and in what else they do with them (fly a controller, send MAVLink).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.fdi.samples import ActuatorCommand, Sample, TimelineRestart
from fdi_monitor.model.scenario import FaultSpec

__all__ = ["Item", "PipelineDriver", "RunTrace", "TraceRecorder"]

FloatArray = NDArray[np.float64]
Item = Sample | ActuatorCommand | TimelineRestart
_TICK_EPS_S = 1e-6


@dataclass
class RunTrace:
    """Per-tick record of a run (true state absent for replays and live runs)."""

    t_s: FloatArray
    x_est: FloatArray
    probabilities: FloatArray
    columns: tuple[str, ...]
    events: list[Event]
    faults: tuple[FaultSpec, ...]
    samples: list[Sample] = field(default_factory=list)
    x_true: FloatArray | None = None
    climb_rate_cmd_mps: FloatArray | None = None
    controller: str = "none"
    probe: str = "off"              # the MM-FTC's --probe (off when no LQR controller flew)
    commands: FloatArray | None = None
    blend_weights: FloatArray | None = None

    def samples_of(self, sensor: str) -> tuple[FloatArray, FloatArray]:
        chosen = [s for s in self.samples if s.sensor == sensor]
        if not chosen:
            return np.empty(0), np.empty((0, 0))
        return np.array([s.t_s for s in chosen]), np.array([s.z for s in chosen])


class TraceRecorder:
    """One row (time, estimate, posteriors) per base tick the pipeline processed."""

    def __init__(self, pipeline: FdiPipeline) -> None:
        self.pipeline = pipeline
        self.t: list[float] = []
        self.x: list[FloatArray] = []
        self.p: list[FloatArray] = []
        self._recorded_k = -1

    def record(self) -> None:
        """Record the pipeline's current tick, unless it already is."""
        pipe = self.pipeline
        if pipe.k != self._recorded_k:
            self._recorded_k = pipe.k
            self.t.append(pipe.t_s)
            self.x.append(pipe.estimate())
            self.p.append(pipe.probabilities())

    def restarted(self) -> None:
        """The pipeline started afresh (its tick counter restarts)."""
        self._recorded_k = -1

    def __len__(self) -> int:
        return len(self.t)

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        n_x = self.pipeline.model.n_states
        n_p = len(self.pipeline.columns)
        if not self.t:
            return np.empty(0), np.empty((0, n_x)), np.empty((0, n_p))
        return np.array(self.t), np.array(self.x), np.array(self.p)


class PipelineDriver:
    """Applies decoded items to a pipeline in vehicle-time order and records its trace.

    :meth:`feed` raises :class:`~fdi_monitor.errors.InputError` for an item the pipeline refuses
    (nothing of it is applied); the caller counts it its own way and goes on."""

    def __init__(self, pipeline: FdiPipeline, *, record: bool = True) -> None:
        """``record=False``: apply only, keep no trace or samples (a monitor that runs for days)."""
        self.pipeline = pipeline
        self.recorder = TraceRecorder(pipeline)
        self.record = record
        self.samples: list[Sample] = []
        self.restarts: list[str] = []
        self._started = False

    def feed(self, item: Item) -> list[Event]:
        """Apply one item; returns the events it caused."""
        pipe = self.pipeline
        if isinstance(item, Sample):  # the most common item first
            if self.record and self._started and item.t_s > pipe.t_s + _TICK_EPS_S:
                self.recorder.record()  # the pipeline is about to leave this tick: every sample of it is in
            events = pipe.on_sample(item)
            if self.record:
                self.samples.append(item)
            self._started = True
            return events
        if isinstance(item, TimelineRestart):
            if self._started and self.record:
                self.recorder.record()
            events = pipe.restart()
            self.recorder.restarted()
            self.restarts.append(item.reason)
            return events
        pipe.on_command(item)
        self._started = True
        return []

    def finish(self) -> None:
        """Record the last tick (call once the source is exhausted)."""
        if self._started and self.record:
            self.recorder.record()

    def trace(self, faults: tuple[FaultSpec, ...] = (), **extra: object) -> RunTrace:
        """The run so far as a :class:`RunTrace` (``extra``: its optional fields)."""
        t, x, p = self.recorder.arrays()
        return RunTrace(t, x, p, self.pipeline.columns, list(self.pipeline.events), faults,
                        self.samples, **extra)  # type: ignore[arg-type]
