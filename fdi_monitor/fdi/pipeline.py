"""The FDI pipeline: timestamped samples and commands in, events out. One pipeline, three drivers.

Offline simulation, the live service and tlog replay all call :meth:`FdiPipeline.on_command` and
:meth:`FdiPipeline.on_sample` in vehicle-time order; only where the data comes from differs.

Time: the IMM predicts on the base-rate grid ``t_k = t0 + k dt``. A sample taken at ``t`` is applied
at the first grid time ``>= t`` (the 3 Hz air data falls between ticks: at most one base period late),
after predicting to that tick with the command held over the preceding period. A command stamped
``t`` applies from ``t`` on, whatever order it arrives in relative to the samples: the prediction over
``[t_k, t_{k+1})`` uses the latest command stamped at or before ``t_k``. Samples are validated at
the boundary (:class:`InputError`): unknown
sensor, wrong length, non-finite values, or time before the current tick.

Silence is not failure: a sensor without a sample for ``stale.periods`` of its own periods (and at
least ``stale.min_s``) is reported with mode ``stale`` and its bank is frozen (no sample, no
likelihood, no mixing); it is cleared when samples return.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.errors import InputError
from fdi_monitor.fdi.coupling import sensor_coupling
from fdi_monitor.fdi.decision import BankDecision, Event, HeldWatch, offset_information, settled_odds, stuck_fold_rad
from fdi_monitor.fdi.imm import CoupledImm
from fdi_monitor.fdi.samples import ActuatorCommand, Sample
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.vehicle import VehicleModel

FloatArray = NDArray[np.float64]
_TICK_EPS = 1e-6
_MAX_PENDING_COMMANDS = 256   # commands ahead of the samples; the oldest is dropped beyond this


@dataclass
class _SensorTrack:
    index: int
    name: str
    size: int
    period_s: float
    limit_s: float              # silent for longer than this: stale
    last_t: float | None = None
    stale: bool = False


#: :meth:`FdiPipeline._explanation`'s answers
_UNEXPLAINED, _BY_DRIFT, _BY_FAILURE = 0, 1, 2


def _drifts(mode: str) -> bool:
    """A sensor failure mode whose wrong readings drift the shared states, so that the other sensors'
    readings disagree with them: ``bias``, ``bias:<c>``, ``channel:<c>``, ``noisy`` (not ``stuck``,
    ``no_signal``: those the filters stop using at once)."""
    return mode.startswith(("bias", "channel:")) or mode == "noisy"


class FdiPipeline:
    """Coupled IMM + decisions + staleness on vehicle time."""

    def __init__(self, model: VehicleModel, config: MonitorConfig) -> None:
        self.model = model
        self.config = config
        self.events: list[Event] = []
        self.restarts = 0
        self._fresh()

    def _fresh(self) -> None:
        model, config = self.model, self.config
        self.imm = CoupledImm(model, config.fdi)
        self.imm.learning = config.fdi.warmup_s <= 0.0
        self.decisions = [
            BankDecision(b, config.decision, None if b.sensor_index is None else model.sensors[b.sensor_index].period_s)
            for b in self.imm.banks
        ]
        self.columns = tuple(h.column for b in self.imm.banks for h in b.hypotheses)
        self._tracks = {
            s.name: _SensorTrack(s.index, s.name, s.size, s.period_s, config.stale.limit_s(s.period_s))
            for s in model.sensors
        }
        self._dt = model.dt_s
        self._log_bias_nominal = math.log(config.decision.bias_nominal_probability)
        ab = self.imm.actuator_bank
        self._tolerated_loss = np.array([h.grid is not None and h.grid > config.decision.loss_max_effectiveness
                                         for h in ab.hypotheses])
        columns = [h.column for h in ab.hypotheses]
        names = model.actuators.names
        self._stuck_rows = np.array([columns.index(f"actuator:{a}:stuck") for a in names])
        self._floating_rows = np.array([columns.index(f"actuator:{a}:floating") for a in names])
        self._stuck_actuator = np.arange(len(names))
        self._stuck_near_rad = stuck_fold_rad(model, config.fdi, config.decision)
        # a loss of effectiveness the data have not yet told from floating counts as floating: its grid
        # points (not tolerated as nominal), their actuator and effectiveness, and the information
        # gathered against floating while the actuator bank's nominal is below clear_probability
        self._offset_info = offset_information(model, config.fdi)
        loss_rows = [i for i, h in enumerate(ab.hypotheses)
                     if h.grid is not None and not self._tolerated_loss[i]]
        self._loss_rows = np.array(loss_rows, dtype=np.intp)
        self._loss_act = np.array([names.index(ab.hypotheses[i].target.removeprefix("actuator:"))
                                   for i in loss_rows], dtype=np.intp)
        self._loss_e = np.array([ab.hypotheses[i].grid or 0.0 for i in loss_rows])
        self._loss_rate = 0.5 * self._offset_info[self._loss_act]   # nats per second per rad^2
        self._loss_offset = model.actuators.floating_delta[self._loss_act]
        self._loss_kl = np.zeros(len(loss_rows))
        self._loss_kl_on = False
        self._settled_odds = settled_odds(config.decision)
        self._settled_share = math.exp(min(self._settled_odds, 700.0))  # exp(L) = mode_share / (1 - mode_share)
        # each actuator's failure modes, and the mass they hold a priori (the bank's stationary
        # distribution): the information is gathered while an actuator's failure mass is an order of
        # magnitude above that, i.e. from when the data start to show its failure
        self._act_groups = np.array([[float(h.target == f"actuator:{a}") for a in names] for h in ab.hypotheses])
        self._act_groups[0] = 0.0
        G = ab.generator
        stationary = np.linalg.lstsq(np.vstack([G.T, np.ones(ab.size)]), np.r_[np.zeros(ab.size), 1.0],
                                     rcond=None)[0]
        self._loss_watch = np.minimum(10.0 * np.clip(stationary, 0.0, None) @ self._act_groups, 0.5)
        self._log_quiet_loss = math.log(max(1.0 - float(self._loss_watch.min()), 1e-300))
        self._floating_delta = model.actuators.floating_delta  # where a floating actuator sits (0: trim)
        # per sensor bank: the modes a residual drift of the shared states explains (bias, bias:<c>,
        # channel:<c>, noisy), and when the bank's latest bias declaration ended (_explained)
        self._drift_modes = [np.array([_drifts(h.label) for h in b.hypotheses]) for b in self.imm.sensor_banks]
        self._drift_cleared_s = [-math.inf] * len(self.imm.sensor_banks)
        # with decision.drift_explained_by "any-failure" (or "coupled"), any bank's failure explains them too (until
        # bias_recovery_grace_s after its decision's last_cleared_s)
        self._any_failure_explains = config.decision.drift_explained_by in ("any-failure", "coupled")
        # with "coupled", only a sensor coupled to this one (fdi/coupling.py) or an actuator explains them
        self._coupled = (sensor_coupling(model, config.fdi) if config.decision.drift_explained_by == "coupled"
                         else None)
        self._refresh_explanations()  # nothing explains anything yet
        # per sensor bank: its held events (decision.held_events), None when off
        self._held_any = config.decision.held_events == "any"
        self._held_by_actuators = config.decision.held_events in ("failure", "any")
        self._watches = [None if config.decision.held_events == "off" else HeldWatch(d, modes)
                         for d, modes in zip(self.decisions, self._drift_modes, strict=False)] + [None]
        # the actuator bank confidently nominal at the latest sensor sample (on_sample), and since when it
        # is not: for decision.drift_bar_unsettled_s
        self._actuators_settled = True
        self._unsettled_since = -math.inf
        #: per sensor bank: its bias modes (bias, bias:<c>), for _bias_established
        self._bias_modes = [np.array([h.label.startswith("bias") for h in b.hypotheses])
                            for b in self.imm.sensor_banks]
        self._t0: float | None = None
        self.k = 0
        self._u = np.zeros(model.n_actuators)       # applied over the period that ended at the current tick
        self._u_held = np.zeros(model.n_actuators)  # latest command in force at the current tick
        self._pending: deque[ActuatorCommand] = deque()  # commands stamped after the current tick

    def restart(self) -> list[Event]:
        """Start afresh (the vehicle rebooted, or the link was down too long to predict across): every
        current declaration and stale sensor is cleared at the current time (with its current
        probability), then the filter, decisions and clock are as new and the warm-up applies again.
        The event history is kept."""
        t = self.t_s
        out: list[Event] = []
        for bank_index, d in enumerate(self.decisions):
            if d.declared is not None:
                h = d.bank.hypotheses[d.declared]
                mu = self.imm.probabilities(bank_index)
                mass = d.group_mass(mu, d.declared)
                out.append(Event(t, "cleared", h.target, d.mode or h.mode, mass, d.effectiveness(mu, d.declared)))
        out.extend(Event(t, "cleared", f"sensor:{tr.name}", "stale", 0.0) for tr in self._tracks.values() if tr.stale)
        self.events.extend(out)
        self.restarts += 1
        self._fresh()
        return out

    # ------------------------------------------------------------------ time
    @property
    def t_s(self) -> float:
        """Vehicle time of the current tick (the filter's state time)."""
        return (self._t0 or 0.0) + self.k * self._dt

    def _start(self, t_s: float) -> None:
        if self._t0 is None:
            self._t0 = t_s
            for track in self._tracks.values():
                track.last_t = None

    def advance_to(self, t_s: float) -> list[Event]:
        """Predict tick by tick up to the first grid time >= ``t_s``; report sensors gone stale."""
        self._start(t_s)
        t0 = self._t0 if self._t0 is not None else t_s
        target_k = math.ceil((t_s - t0) / self._dt - _TICK_EPS)
        out: list[Event] = []
        if self.k >= target_k:
            return out  # another sample of the current tick
        actuators = len(self.imm.banks) - 1
        while self.k < target_k:
            # the command for [t_k, t_{k+1}) is the latest one stamped at or before t_k
            t_k = self.t_s
            pending = self._pending
            while pending and pending[0].t_s <= t_k + _TICK_EPS:
                self._u_held = pending.popleft().delta_rad
            self._u = self._u_held
            self._gather_loss_information()
            self.imm.predict(self._u)
            self.k += 1
            t = self.t_s
            out.extend(self._check_stale(t))
            out.extend(self._evaluate(actuators, t))
        return out

    def _gather_loss_information(self) -> None:
        """Add this tick's expected log-likelihood ratio between each loss point and floating,
        ``0.5 g_j (e u_j - floating_j)^2 dt`` (:func:`fdi_monitor.fdi.decision.offset_information`),
        for every actuator whose failure mass is an order of magnitude above its prior (the data are
        showing its failure); start afresh for the others. Before that the loss and floating models
        both sit near their prior, re-seeded from nominal every tick, so nothing told them apart yet."""
        if self._loss_rows.size == 0:
            return
        log_mu = self.imm.log_mu[-1]
        if float(log_mu[0]) > self._log_quiet_loss:
            if self._loss_kl_on:
                self._loss_kl[:] = 0.0
                self._loss_kl_on = False
            return
        self._loss_kl_on = True
        watched = (np.exp(log_mu) @ self._act_groups >= self._loss_watch)[self._loss_act]
        d = self._loss_e * self._u[self._loss_act] - self._loss_offset
        self._loss_kl += self._loss_rate * d * d * self._dt
        self._loss_kl[~watched] = 0.0

    def _check_stale(self, t: float) -> list[Event]:
        """Sensors gone stale at the current tick's time ``t``."""
        out = []
        for track in self._tracks.values():
            since = self._t0 if track.last_t is None else track.last_t
            if since is None or track.stale:
                continue
            if t - since > track.limit_s + _TICK_EPS:
                track.stale = True
                self.imm.listening[track.index] = 0.0
                out.append(Event(t, "declared", f"sensor:{track.name}", "stale", 1.0))
        if out:
            self.events.extend(out)
        return out

    def mark_stale(self, sensor: str) -> list[Event]:
        """Report ``sensor`` stale now, from outside (the live service's wall-clock watchdog: with the
        link down no vehicle time arrives to find it stale by); nothing if it already is, or if the
        pipeline has not started. It is cleared as usual by its next sample."""
        track = self._tracks[sensor]
        if track.stale or self._t0 is None:
            return []
        track.stale = True
        self.imm.listening[track.index] = 0.0
        ev = Event(self.t_s, "declared", f"sensor:{sensor}", "stale", 1.0)
        self.events.append(ev)
        return [ev]

    def stale_limit_s(self, sensor: str) -> float:
        """How long ``sensor`` may be silent before it is stale (s)."""
        return self._tracks[sensor].limit_s

    def _evaluate(self, bank_index: int, t: float) -> list[Event]:
        """Bank ``bank_index``'s decision at the current tick's time ``t``; its events."""
        if not self.imm.learning:
            if self._t0 is None or t - self._t0 < self.config.fdi.warmup_s - _TICK_EPS:
                return []
            self.imm.learning = True
            self.imm.restart_partial_estimates()
        log_mu = self.imm.log_mu[bank_index]
        decision = self.decisions[bank_index]
        watch = self._watches[bank_index]
        if decision.declared is None and log_mu[0] > decision.quiet and (watch is None or not watch.busy):
            # the common case: nothing declared and no target near the threshold (evaluate_log's own
            # shortcut, which neither the hold nor the views below change)
            return decision.evaluate_log(t, log_mu)
        # a sensor is not declared while the actuator bank confirms an actuator's recovery: the sensor
        # banks predicted with that actuator failed until a moment ago, so the recovered actuator's
        # effect shows in their innovations as a sensor fault (gyro, right after a floating collective
        # comes back)
        hold = bank_index < len(self.decisions) - 1 and self.decisions[-1].recovering
        # (the views only move mass to nominal or within a target, so the quiet shortcut stays exact)
        sensor = bank_index < len(self._drift_cleared_s)
        explanation = self._explanation(bank_index, t) if sensor else _UNEXPLAINED
        mu = self._decision_view(bank_index, t, explanation)
        # ... and for the first decision.drift_bar_unsettled_s after the actuator bank stops being confidently
        # nominal (an actuator failure's first samples, before it is declared)
        barred = (self._drift_modes[bank_index]
                  if explanation == _BY_FAILURE or (sensor and not self._actuators_settled
                                                    and t - self._unsettled_since
                                                    < self.config.decision.drift_bar_unsettled_s - _TICK_EPS)
                  else None)
        events = (decision.evaluate(t, mu, hold=hold, barred=barred) if mu is not None
                  else decision.evaluate_log(t, log_mu, hold=hold, barred=barred))
        if watch is not None:  # (during the recovery hold a sensor's drift is the recovering actuator's)
            events += self._held(watch, bank_index, t, _UNEXPLAINED if hold else explanation, mu)
        if events:
            for e in events:
                if sensor and e.action == "cleared" and _drifts(e.mode):
                    self._drift_cleared_s[bank_index] = e.t_s
            self._refresh_explanations()
        self.events.extend(events)
        return events

    def _held(self, watch: HeldWatch, sensor: int, t: float, explanation: int, mu: FloatArray | None) -> list[Event]:
        """Sensor ``sensor``'s held event (:class:`HeldWatch`) at ``t``: only while another target's failure
        explains its drifts (with ``"sensor"``, another sensor's) and it is not declared; ``mu``: the
        decisions' view (:meth:`_decision_view`)."""
        if (self.decisions[sensor].declared is not None or explanation == _UNEXPLAINED
                or (explanation == _BY_DRIFT and not self._held_any)
                or (explanation == _BY_FAILURE and not self._held_by_actuators
                    and t >= self._by_sensor_until[sensor] - _TICK_EPS)):  # only an actuator's failure
            watch.reset()
            return []
        # the bank's own posteriors less the small biases: the decisions' view, but for the drift modes a
        # drift failure folds (None: nothing to fold)
        if explanation == _BY_DRIFT:
            mu = self._folded(sensor, self.imm.small_biases(sensor, self.config.decision.bias_min_sigma))
        return watch.watch(t, np.exp(self.imm.log_mu[sensor]) if mu is None else mu)

    def _explained(self, sensor: int, t_s: float | None = None) -> bool:
        """Whether another target's declared failure explains drifts in ``sensor``'s readings
        (:meth:`_explanation`). ``t_s``: the current tick's time, if the caller has it."""
        return self._explanation(sensor, t_s) != _UNEXPLAINED

    def _explanation(self, sensor: int, t_s: float | None = None) -> int:
        """What explains drifts in ``sensor``'s readings, while it is declared and for
        ``decision.bias_recovery_grace_s`` after: ``_BY_DRIFT``, ``_BY_FAILURE`` or ``_UNEXPLAINED``.

        * ``_BY_DRIFT``: another sensor's declared drift failure (bias, dead channel, noisy:
          :func:`_drifts`). A dead gyro q channel drifts the pitch the AHRS is compared with (the AHRS's
          channel:theta was declared 0.03 s after the gyro's channel:q in the soak). A bias estimate (learnt
          against the other sensors, so never exact) leaves a residual that the shared states integrate
          (a gyro's rate residual drifts the attitude the AHRS is compared with), and that drift is its
          sensor's failure, not this one's: this sensor's bias, dead-channel and noisy hypotheses (the
          ones a drift mimics; a frozen or silent sensor still shows) count as its nominal for the
          decisions (:meth:`_decision_view`), and its bias hypotheses do not learn (``bias_allowed``).
          Only the decisions are held, not the bank's belief: flooring the AHRS bank's drift modes made
          its nominal trust the AHRS against the drifting rates, which then ruled out the gyro's own
          (imperfect) bias estimate (benchmarks/results/partial_failures.md, "The bias cascade").
        * ``_BY_FAILURE`` (with ``decision.drift_explained_by = "any-failure"``, the default): only some
          other failure, an actuator's or a sensor's frozen or silent one. A stuck or weakened
          collective's model error drifted the air data and GPS (declared ``noisy``, ``channel:ve``
          mid-fault in the soak), and without the gyro's rates a roll that sits about zero made the
          AHRS's dead roll channel a close rival of its nominal (``channel:phi`` during a frozen or dead
          gyro). This sensor's drift modes are then not declared (they still count in its target's mass,
          so a silent GPS whose onset first looks like a dead channel is declared as soon as
          ``no_signal`` leads: paper-combined's GPS, half a second after the lon_L, on time), and its bias
          hypotheses do not learn.

        With ``"coupled"``, both take only the sensors coupled to this one (:mod:`fdi_monitor.fdi.coupling`:
        whose loss widens its predictions, the gyro for the AHRS) and the actuators.

        The price of both: a second, simultaneous drift failure is not declared while the first failure
        is (a frozen or silent sensor still is): benchmarks/results/second_failure.md."""
        t = self.t_s if t_s is None else t_s
        if t < self._by_drift_until[sensor] - _TICK_EPS:
            return _BY_DRIFT
        if t < self._by_failure_until[sensor] - _TICK_EPS:
            return _BY_FAILURE
        return _UNEXPLAINED

    def _refresh_explanations(self) -> None:
        """What :meth:`_explanation` reads, after a bank's events: per sensor, until when another sensor's
        drift failure, or another target's failure, explains its drifts (for ever while one is declared,
        else ``bias_recovery_grace_s`` after one's clearing)."""
        grace = self.config.decision.bias_recovery_grace_s
        drift = [math.inf if d.declared is not None and _drifts(d.mode or "") else cleared + grace
                 for d, cleared in zip(self.decisions, self._drift_cleared_s, strict=False)]
        failure = ([math.inf if d.declared is not None else d.last_cleared_s + grace for d in self.decisions]
                   if self._any_failure_explains else [-math.inf] * len(self.decisions))
        n = len(drift)
        coupled = self._coupled

        def explains(other: int, s: int) -> bool:
            return other != s and (coupled is None or other >= n or bool(coupled[other, s]))

        self._by_drift_until = [max((drift[o] for o in range(n) if explains(o, s)), default=-math.inf)
                                for s in range(n)]
        self._by_failure_until = [max((failure[o] for o in range(len(failure)) if explains(o, s)), default=-math.inf)
                                  for s in range(n)]
        # ... of which by another sensor's failure (decision.held_events "sensor")
        self._by_sensor_until = [max((failure[o] for o in range(n) if explains(o, s)), default=-math.inf)
                                 for s in range(n)]

    def _decision_view(self, bank_index: int, t_s: float | None = None,
                       explanation: int | None = None) -> FloatArray | None:
        """The bank's posteriors as the decisions see them, or None when that is the posteriors
        themselves: a bias hypothesis whose bias is small (< ``bias_min_sigma``), or a loss whose
        grid effectiveness is above ``loss_max_effectiveness``, is within model error, not a failure,
        and its mass counts as the nominal's; so do a sensor's drift modes that another sensor's drift
        failure explains (:meth:`_explanation`). ``t_s``: the current tick's time, if the caller has it;
        ``explanation``: :meth:`_explanation`'s, if the caller has it."""
        if bank_index == len(self.decisions) - 1:
            mu = np.exp(self.imm.log_mu[bank_index])
            # a stuck actuator held near its floating position (its trim, unless the vehicle file gives
            # floating_rad), closer than the data could resolve while the mode is named
            # (decision.stuck_fold_rad), acts as a floating one: its mass is the floating hypothesis's,
            # unless the data have told them apart anyway (stuck leads floating by the settled odds: the
            # actuator is held further out than the stuck model's position, a stuck elevator jammed where
            # the probe left it)
            held = np.abs(self.imm.u_held[self._stuck_rows, self._stuck_actuator] - self._floating_delta)
            floating_mass = mu[self._floating_rows]
            near = (held <= self._stuck_near_rad) & (mu[self._stuck_rows] <= self._settled_share * floating_mass)
            mu[self._floating_rows[near]] += mu[self._stuck_rows[near]]
            mu[self._stuck_rows[near]] = 0.0
            mu[0] += mu[self._tolerated_loss].sum()
            mu[self._tolerated_loss] = 0.0
            # ... and so does a loss whose remaining effect the data have not yet told from none (a
            # flaperon's loss:0.25 against its probe: 2.7 nats per second), the same proviso
            fold = ((self._loss_rate > 0.0) & (self._loss_kl <= self._settled_odds)
                    & (mu[self._loss_rows] <= self._settled_share * floating_mass[self._loss_act]))
            if fold.any():
                np.add.at(mu, self._floating_rows[self._loss_act[fold]], mu[self._loss_rows[fold]])
                mu[self._loss_rows[fold]] = 0.0
            return mu
        tolerated = self.imm.small_biases(bank_index, self.config.decision.bias_min_sigma)
        if explanation is None:
            explanation = self._explanation(bank_index, t_s)
        if explanation == _BY_DRIFT:
            # another sensor's declared bias explains this sensor's drift (a frozen or silent sensor
            # still shows: no drift explains those)
            tolerated = tolerated | self._drift_modes[bank_index]
        return self._folded(bank_index, tolerated) if tolerated.any() else None

    def _folded(self, bank_index: int, tolerated: NDArray[np.bool_]) -> FloatArray:
        """The bank's posteriors with the ``tolerated`` hypotheses' mass moved to its nominal."""
        mu = np.exp(self.imm.log_mu[bank_index])
        mu[0] += mu[tolerated].sum()
        mu[tolerated] = 0.0
        return mu

    # ------------------------------------------------------------------ input
    def on_command(self, command: ActuatorCommand) -> None:
        """A commanded actuator vector (perturbation from trim, rad), applying from ``command.t_s``."""
        if command.delta_rad.shape != (self.model.n_actuators,):
            raise InputError(
                f"actuator command at t={command.t_s}: expected {self.model.n_actuators} values, "
                f"got {command.delta_rad.shape[0]}"
            )
        self._start(command.t_s)
        last = self._pending[-1].t_s if self._pending else self.t_s - self._dt
        if command.t_s < last - _TICK_EPS:
            raise InputError(
                f"actuator command at t={command.t_s}: time goes backwards (latest command or filter tick at {last})"
            )
        if len(self._pending) >= _MAX_PENDING_COMMANDS:
            self._pending.popleft()
        self._pending.append(command)

    def validate(self, sample: Sample) -> _SensorTrack:
        track = self._tracks.get(sample.sensor)
        if track is None:
            raise InputError(
                f"sample at t={sample.t_s}: unknown sensor {sample.sensor!r}; expected one of {', '.join(self._tracks)}"
            )
        if sample.z.shape != (track.size,):
            raise InputError(
                f"sample of {sample.sensor!r} at t={sample.t_s}: expected {track.size} values, got {sample.z.shape[0]}"
            )
        if self._t0 is not None and sample.t_s < self.t_s - self._dt - _TICK_EPS:
            raise InputError(
                f"sample of {sample.sensor!r} at t={sample.t_s}: time goes backwards (filter at {self.t_s:.3f} s)"
            )
        if track.last_t is not None and sample.t_s <= track.last_t:
            raise InputError(
                f"sample of {sample.sensor!r} at t={sample.t_s}: not after its previous sample at {track.last_t}"
            )
        return track

    def on_sample(self, sample: Sample) -> list[Event]:
        """Validate and apply one sample; returns the events it caused (stale, declared, cleared)."""
        track = self.validate(sample)
        events = self.advance_to(sample.t_s)
        t = self.t_s
        if track.stale:
            track.stale = False
            ev = Event(t, "cleared", f"sensor:{track.name}", "stale", 0.0)
            self.events.append(ev)
            events.append(ev)
            self.imm.forget_sample_time(track.index)
            self.imm.listening[track.index] = 1.0
        track.last_t = sample.t_s
        act = self.decisions[-1]
        log_act = self.imm.log_mu[-1]
        # the actuator bank confidently nominal: no actuator failure declared, none cleared lately
        actuators_settled = (
            act.declared is None
            and t - act.last_cleared_s >= self.config.decision.bias_recovery_grace_s - _TICK_EPS
            and (float(log_act[0]) >= self._log_bias_nominal
                 or float(np.exp(log_act[0]) + np.exp(log_act[self._tolerated_loss]).sum())
                 >= self.config.decision.bias_nominal_probability)
        )
        self.imm.bias_allowed = (actuators_settled and not self._explained(track.index, t)
                                 ) or self._bias_established(track.index)
        # while they are not, every sensor bank's predictions lag the vehicle alike, and a sensor
        # hypothesis with wider predictions (noisy) explained the lag in the other sensors' samples (the
        # air data declared noisy 0.9 s after a c172x's engine out): only the own samples count then
        self.imm.cross_allowed = actuators_settled
        if self._actuators_settled and not actuators_settled:
            self._unsettled_since = t
        self._actuators_settled = actuators_settled
        self.imm.update(track.index, max(sample.t_s, t - self._dt), sample.z, self._u)
        events.extend(self._evaluate(track.index, t))
        return events

    def _bias_established(self, bank_index: int) -> bool:
        """Whether the sensor's bias modes hold at least half its bank's mass: such a bias keeps learning
        whatever the actuator bank believes (held on the floor mid-fault, a gyro bias's readings went to
        the nominal model, whose drifting attitude the AHRS bank then explained as its own failure)."""
        modes = self._bias_modes[bank_index]
        return bool(np.exp(self.imm.log_mu[bank_index][modes]).sum() >= 0.5)

    def on_samples(self, samples: Sequence[Sample]) -> list[Event]:
        out: list[Event] = []
        for s in samples:
            out.extend(self.on_sample(s))
        return out

    # ------------------------------------------------------------------ outputs
    def probabilities(self) -> FloatArray:
        return self.imm.all_probabilities()

    def estimate(self) -> FloatArray:
        return self.imm.mean_estimate()

    def sizes(self) -> dict[str, int]:
        """Lengths of the pipeline's growable containers (for leak checks of long runs)."""
        return {"FdiPipeline.events": len(self.events), "FdiPipeline.pending_commands": len(self._pending),
                **self.imm.sizes()}

    def active_failures(self) -> list[tuple[str, str]]:
        """``(target, mode)`` of every currently declared failure and stale sensor."""
        out = []
        for d in self.decisions:
            if d.declared is not None:
                h = d.bank.hypotheses[d.declared]
                out.append((h.target, d.mode or h.mode))
        out.extend((f"sensor:{t.name}", "stale") for t in self._tracks.values() if t.stale)
        return out


def warm_up(model: VehicleModel, config: MonitorConfig) -> None:
    """Run every compiled kernel once on a scratch pipeline, so loading their machine code (a few
    tenths of a second) happens now rather than on the vehicle's first samples or inside a timed
    replay."""
    scratch = FdiPipeline(model, config)
    for k in range(2):
        for s in model.sensors:
            scratch.on_sample(Sample(k * model.dt_s, s.name, s.c0.copy()))
        scratch.on_command(ActuatorCommand(k * model.dt_s, np.zeros(model.n_actuators)))
    scratch.estimate()
