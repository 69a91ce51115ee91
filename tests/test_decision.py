"""BankDecision: declare after the confirmation time above the threshold, clear after staying below the
clear threshold, hysteresis between the two, switching modes, and the event fields."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from fdi_monitor.fdi.decision import BankDecision, Event
from fdi_monitor.fdi.hypotheses import Bank, build_banks
from fdi_monitor.model.monitor_config import DecisionConfig, FdiConfig
from fdi_monitor.model.vehicle import VehicleModel

# every mass at the declare threshold counts as strong here (one confirmation time); WEAK has both
CONFIG = DecisionConfig(declare_probability=0.9, declare_confirm_s=0.04, clear_probability=0.5, clear_confirm_s=0.5,
                        frozen_confirm_samples=2.0, declare_strong_probability=0.9)
WEAK = DecisionConfig(declare_probability=0.9, declare_confirm_s=0.04, clear_probability=0.5, clear_confirm_s=0.5,
                      frozen_confirm_samples=2.0, declare_strong_probability=0.99, declare_weak_confirm_s=0.3)
DT = 0.01


@pytest.fixture(scope="module")
def banks(model: VehicleModel) -> dict[str, Bank]:
    return {b.name: b for b in build_banks(model, FdiConfig())}


@pytest.fixture
def ahrs(banks: dict[str, Bank]) -> Bank:
    return banks["sensor:ahrs"]


def probs(bank: Bank, **failures: float) -> NDArray[np.float64]:
    """Posteriors with the given failure probabilities (``channel_theta=0.95``), the rest on nominal."""
    labels = [h.label for h in bank.hypotheses]
    mu = np.zeros(bank.size)
    for name, p in failures.items():
        mu[labels.index(name.replace("channel_", "channel:"))] = p
    mu[0] = 1.0 - mu.sum()
    return mu


def feed(decision: BankDecision, start_s: float, mus: Iterable[NDArray[np.float64]], dt_s: float = DT) -> list[Event]:
    """Evaluate a sequence of posteriors at ``start_s, start_s + dt_s, ...`` (times from the index, not
    accumulated); all events."""
    out: list[Event] = []
    for i, mu in enumerate(mus):
        out.extend(decision.evaluate(round(start_s + i * dt_s, 9), mu))
    return out


def declared_at(events: list[Event]) -> list[float]:
    return [e.t_s for e in events if e.action == "declared"]


# ================================================================================================ declare


def test_declares_only_after_the_confirmation_time(ahrs: Bank) -> None:
    d = BankDecision(ahrs, CONFIG)
    mu = probs(ahrs, channel_theta=0.95)
    for t in (1.00, 1.01, 1.02, 1.03):
        assert d.evaluate(t, mu) == []
        assert d.declared is None
    events = d.evaluate(1.04, mu)
    assert events == [Event(1.04, "declared", "sensor:ahrs", "channel:theta", 0.95)]
    assert d.declared == [h.label for h in ahrs.hypotheses].index("channel:theta")
    assert d.evaluate(1.05, mu) == []  # declared once, not again


def test_a_frozen_sensor_mode_is_confirmed_in_its_own_samples(banks: dict[str, Bank]) -> None:
    """A sensor bank given its period (a 100 Hz gyro: 0.01 s) confirms ``stuck`` and ``stuck:<c>`` after
    ``frozen_confirm_samples`` (here 2) periods, 0.02 s, and every other mode after ``declare_confirm_s``."""
    gyro = banks["sensor:gyro"]
    for mode, expected in (("stuck", 0.02), ("stuck:p", 0.02), ("no_signal", 0.04), ("channel:q", 0.04)):
        d = BankDecision(gyro, CONFIG, period_s=0.01)
        events = feed(d, 1.0, [_with(gyro, mode, 0.95)] * 10)
        assert declared_at(events) == [pytest.approx(1.0 + expected)], mode
        assert events[0].mode == mode
    # a slow sensor keeps declare_confirm_s (2 samples of 25 Hz is longer than 0.04 s), and so does a bank
    # without a period (the actuator bank)
    ahrs = banks["sensor:ahrs"]
    d = BankDecision(ahrs, CONFIG, period_s=0.04)
    assert declared_at(feed(d, 1.0, [probs(ahrs, stuck=0.95)] * 10)) == [pytest.approx(1.04)]
    d = BankDecision(gyro, CONFIG)
    assert declared_at(feed(d, 1.0, [probs(gyro, stuck=0.95)] * 10)) == [pytest.approx(1.04)]


def _with(bank: Bank, label: str, p: float) -> NDArray[np.float64]:
    labels = [h.label for h in bank.hypotheses]
    mu = np.zeros(bank.size)
    mu[labels.index(label)] = p
    mu[0] = 1.0 - p
    return mu


def test_confirmation_counts_from_the_first_crossing_at_any_cadence(ahrs: Bank) -> None:
    """The 25 Hz ahrs bank is evaluated every 0.04 s: crossed at 2.00, declared at 2.04."""
    d = BankDecision(ahrs, CONFIG)
    events = feed(d, 2.0, [probs(ahrs, no_signal=0.99)] * 2, dt_s=0.04)
    assert declared_at(events) == [2.04]
    # and at 3 Hz (air data): crossed at 0, declared at the next evaluation 1/3 s later
    d = BankDecision(ahrs, CONFIG)
    assert d.evaluate(0.0, probs(ahrs, no_signal=0.99)) == []
    assert [e.action for e in d.evaluate(1.0 / 3.0, probs(ahrs, no_signal=0.99))] == ["declared"]


def test_the_threshold_itself_counts_as_above(ahrs: Bank) -> None:
    d = BankDecision(ahrs, CONFIG)
    events = feed(d, 0.0, [probs(ahrs, noisy=0.9)] * 5)
    assert declared_at(events) == [0.04]


def test_zero_confirmation_time_declares_at_once(ahrs: Bank) -> None:
    d = BankDecision(ahrs, DecisionConfig(0.9, 0.0, 0.5, 0.5, declare_weak_confirm_s=0.0))
    assert [e.action for e in d.evaluate(0.5, probs(ahrs, noisy=0.93))] == ["declared"]


def test_a_dip_below_the_threshold_restarts_the_confirmation(ahrs: Bank) -> None:
    d = BankDecision(ahrs, CONFIG)
    high, low = probs(ahrs, channel_phi=0.95), probs(ahrs, channel_phi=0.85)
    events = feed(d, 1.0, [high, high, high, low, high, high, high, high, high, high])
    # crossed at 1.00, dipped at 1.03 (no declaration at 1.04), crossed again at 1.04: declared at 1.08
    assert declared_at(events) == [1.08]


# ------------------------------------------------------------------ strong and weak evidence (WEAK)


def test_weak_evidence_is_confirmed_after_the_longer_time(ahrs: Bank) -> None:
    """0.95 (below declare_strong_probability 0.99) from 1.00: declared at 1.30, not 1.04."""
    d = BankDecision(ahrs, WEAK)
    events = feed(d, 1.0, [probs(ahrs, channel_phi=0.95)] * 40)
    assert declared_at(events) == [1.30]
    assert events[0].mode == "channel:phi" and events[0].probability == pytest.approx(0.95)


def test_strong_evidence_is_confirmed_after_the_short_time(ahrs: Bank) -> None:
    d = BankDecision(ahrs, WEAK)
    assert declared_at(feed(d, 1.0, [probs(ahrs, channel_phi=0.995)] * 10)) == [1.04]
    # weak at first, strong once the short time has passed: declared as soon as it is strong
    d = BankDecision(ahrs, WEAK)
    events = feed(d, 1.0, [probs(ahrs, channel_phi=0.95)] * 6 + [probs(ahrs, channel_phi=0.995)] * 4)
    assert declared_at(events) == [1.06]


def test_a_brief_excursion_below_strong_is_not_declared(banks: dict[str, Bank]) -> None:
    """The soak's false cyclic declarations: a loss hypothesis at 0.96 for 0.1 s, then back to 0.6;
    nothing is declared; a dip restarts the confirmation, so 0.1 s + 0.25 s are not 0.3 s."""
    bank = banks["actuator"]
    loss = next(i for i, h in enumerate(bank.hypotheses) if h.target == "actuator:lon_R" and h.label == "loss:0.5")

    def at(p: float) -> NDArray[np.float64]:
        mu = np.zeros(bank.size)
        mu[loss] = p
        mu[0] = 1.0 - p
        return mu

    d = BankDecision(bank, WEAK)
    trace = [at(0.3)] * 5 + [at(0.96)] * 10 + [at(0.6)] * 10 + [at(0.96)] * 10 + [at(0.6)] + [at(0.96)] * 25 + [at(0.3)]
    assert feed(d, 1.0, trace) == []
    assert d.declared is None and d._candidate is None


def test_a_dip_restarts_a_weak_confirmation(ahrs: Bank) -> None:
    """0.95 from 1.00, one evaluation at 0.85 at 1.10, 0.95 again from 1.11: confirmed from 1.11, declared
    at 1.41; and no mass at 0.99 after a dip counts the time before it."""
    hi, dip, strong = (probs(ahrs, channel_phi=p) for p in (0.95, 0.85, 0.995))
    d = BankDecision(ahrs, WEAK)
    assert declared_at(feed(d, 1.0, [hi] * 10 + [dip] + [hi] * 40)) == [1.41]
    d = BankDecision(ahrs, WEAK)
    assert declared_at(feed(d, 1.0, [hi] * 10 + [dip] + [strong] * 10)) == [1.15]


def test_a_mode_change_within_the_target_does_not_restart_the_confirmation(ahrs: Bank) -> None:
    """Confirmation counts per target: the AHRS has failed throughout, whichever mode leads."""
    d = BankDecision(ahrs, CONFIG)
    theta, nosig = probs(ahrs, channel_theta=0.95), probs(ahrs, no_signal=0.95)
    events = feed(d, 1.0, [theta, theta, theta, nosig, nosig, nosig, nosig, nosig])
    assert [(e.t_s, e.mode) for e in events] == [(1.04, "no_signal")]


def test_another_target_taking_over_restarts_the_confirmation(banks: dict[str, Bank]) -> None:
    bank = banks["actuator"]
    targets = [h.target for h in bank.hypotheses]

    def on(name: str) -> np.ndarray:
        mu = np.full(bank.size, 0.001)
        mu[targets.index(f"actuator:{name}")] = 0.95
        mu[0] = 1.0 - (mu.sum() - mu[0])
        return mu

    d = BankDecision(bank, CONFIG)
    events = feed(d, 1.0, [on("lon_L")] * 3 + [on("lon_R")] * 5)
    assert [(e.t_s, e.target) for e in events] == [(1.07, "actuator:lon_R")]


def test_below_the_threshold_nothing_is_declared(ahrs: Bank) -> None:
    d = BankDecision(ahrs, CONFIG)
    assert feed(d, 0.0, [probs(ahrs, no_signal=0.89)] * 300) == []
    assert d.declared is None


def test_belief_split_over_two_modes_of_one_sensor_still_declares_it(ahrs: Bank) -> None:
    """E.g. a dead accelerometer whose y channel reads about zero anyway: no_signal and channel:az
    share the belief and never settle; the sensor has failed either way, so after ``mode_wait_s`` it
    is reported with the more probable mode."""
    d = BankDecision(ahrs, CONFIG)
    events = feed(d, 3.0, [probs(ahrs, no_signal=0.5, channel_psi=0.45)] * 60)
    assert [(e.action, e.mode) for e in events] == [("declared", "no_signal")]
    assert events[0].probability == pytest.approx(0.95)
    assert events[0].t_s == pytest.approx(3.0 + CONFIG.mode_wait_s)


def test_the_mode_is_named_only_once_settled(ahrs: Bank) -> None:
    """The AHRS onset case: the target is confirmed while channel:psi leads with 60-77 % of the mass
    (a total failure whose roll and pitch have not shown yet); nothing is declared until no_signal
    holds mode_share of it, and then no_signal is named, not channel:psi first."""
    d = BankDecision(ahrs, CONFIG)
    early = [probs(ahrs, channel_psi=0.6 + 0.01 * i, no_signal=0.39 - 0.01 * i) for i in range(15)]
    late = [probs(ahrs, channel_psi=0.05, no_signal=0.95)] * 5
    events = feed(d, 4.0, early + late)
    assert [(e.t_s, e.action, e.mode) for e in events] == [(4.15, "declared", "no_signal")]


def test_a_settled_mode_is_named_after_the_usual_confirmation(ahrs: Bank) -> None:
    d = BankDecision(ahrs, CONFIG)
    events = feed(d, 4.0, [probs(ahrs, no_signal=0.9, channel_psi=0.095)] * 6)
    assert [(e.t_s, e.mode) for e in events] == [(4.04, "no_signal")]


# ================================================================================================= clear


def declared_decision(bank: Bank, **failure: float) -> BankDecision:
    d = BankDecision(bank, CONFIG)
    events = feed(d, 0.0, [probs(bank, **failure)] * 5)
    assert [e.action for e in events] == ["declared"]
    return d


def test_clears_only_after_staying_below_the_clear_threshold(ahrs: Bank) -> None:
    d = declared_decision(ahrs, no_signal=0.99)
    low = probs(ahrs, no_signal=0.3)
    # below from 1.00: nothing until 1.50, cleared at 1.50 with the probability at that time
    assert feed(d, 1.0, [low] * 50) == []
    events = d.evaluate(1.5, low)
    assert events == [Event(1.5, "cleared", "sensor:ahrs", "no_signal", 0.3)]
    assert d.declared is None
    assert d.evaluate(1.51, low) == []


def test_a_return_above_the_clear_threshold_restarts_the_clear_timer(ahrs: Bank) -> None:
    d = declared_decision(ahrs, no_signal=0.99)
    low, mid = probs(ahrs, no_signal=0.3), probs(ahrs, no_signal=0.6)
    # below 1.00-1.39, back to 0.6 at 1.40, below again from 1.41: cleared at 1.91, not at 1.50
    events = feed(d, 1.0, [low] * 40 + [mid] + [low] * 60)
    assert [(e.t_s, e.action) for e in events] == [(1.91, "cleared")]


def test_hysteresis_between_the_clear_and_declare_thresholds(ahrs: Bank) -> None:
    """0.5 <= p < 0.9: a declared failure stays declared, an undeclared one stays undeclared."""
    d = declared_decision(ahrs, channel_psi=0.95)
    index = d.declared
    for i, p in enumerate((0.89, 0.7, 0.5)):
        assert feed(d, 1.0 + i, [probs(ahrs, channel_psi=p)] * 100) == []
        assert d.declared == index
    fresh = BankDecision(ahrs, CONFIG)
    for i, p in enumerate((0.89, 0.7, 0.5)):
        assert feed(fresh, 1.0 + i, [probs(ahrs, channel_psi=p)] * 100) == []
        assert fresh.declared is None


def test_can_be_declared_again_after_clearing(ahrs: Bank) -> None:
    d = declared_decision(ahrs, noisy=0.99)
    events = feed(d, 1.0, [probs(ahrs, noisy=0.1)] * 51 + [probs(ahrs, noisy=0.99)] * 5)
    assert [(e.t_s, e.action) for e in events] == [(1.5, "cleared"), (1.55, "declared")]


# ============================================================================================= switching


SWITCH = DecisionConfig(0.9, 0.04, 0.5, 0.5, mode_switch_share=0.99, mode_switch_confirm_s=1.0, max_mode_changes=1)


def test_switching_mode_clears_then_declares_at_the_same_time(ahrs: Bank) -> None:
    d = declared_decision(ahrs, channel_theta=0.97)
    theta_then = probs(ahrs, channel_theta=0.005, no_signal=0.985)
    events = feed(d, 2.0, [theta_then] * 101)
    assert events == [
        Event(3.0, "cleared", "sensor:ahrs", "channel:theta", 0.005),
        Event(3.0, "declared", "sensor:ahrs", "no_signal", 0.985),
    ]
    assert ahrs.hypotheses[d.declared if d.declared is not None else 0].label == "no_signal"
    # the old mode's clear timer does not fire later on its own
    assert feed(d, 3.01, [theta_then] * 100) == []


def test_a_mode_change_is_a_switch_not_a_clear(ahrs: Bank) -> None:
    """While the target stays failed a new mode is a cleared + declared pair once the new mode has
    held mode_switch_share of the mass for mode_switch_confirm_s, even if clearing would be quicker."""
    d = BankDecision(ahrs, DecisionConfig(0.9, 0.1, 0.5, 0.02, mode_switch_confirm_s=0.1, declare_weak_confirm_s=0.1))
    feed(d, 0.0, [probs(ahrs, channel_theta=0.97)] * 11)
    assert d.declared is not None
    events = feed(d, 1.0, [probs(ahrs, no_signal=0.96)] * 11)
    assert [(e.t_s, e.action, e.mode) for e in events] == [
        (1.1, "cleared", "channel:theta"),
        (1.1, "declared", "no_signal"),
    ]


def test_a_near_tie_between_modes_does_not_switch(ahrs: Bank) -> None:
    """A noisy accelerometer's belief wandering between two modes (98 % / 2 %) keeps the named mode."""
    d = declared_decision(ahrs, noisy=0.97)
    wander = [probs(ahrs, noisy=0.02, channel_phi=0.96), probs(ahrs, noisy=0.96, channel_phi=0.02)]
    assert feed(d, 1.0, [wander[(i // 30) % 2] for i in range(600)]) == []
    assert d.mode == "noisy"


def test_at_most_one_mode_change_per_declaration(ahrs: Bank) -> None:
    d = BankDecision(ahrs, SWITCH)
    modes = ["channel_theta", "no_signal", "noisy", "channel_phi"]
    mus = [probs(ahrs, **{modes[(i // 200) % 4]: 0.999}) for i in range(1000)]
    events = feed(d, 0.0, mus)
    assert [(e.action, e.mode) for e in events] == [
        ("declared", "channel:theta"), ("cleared", "channel:theta"), ("declared", "no_signal")
    ]
    assert d.mode_changes == 1
    # a new declaration (after clearing) may change its mode once again
    feed(d, 10.0, [probs(ahrs, noisy=0.01)] * 60)
    assert d.declared is None
    events = feed(d, 11.0, [probs(ahrs, noisy=0.99)] * 10 + [probs(ahrs, channel_psi=0.995)] * 110)
    assert [(e.action, e.mode) for e in events] == [("declared", "noisy"), ("cleared", "noisy"),
                                                    ("declared", "channel:psi")]


# ================================================================================================ events


def test_actuator_events_name_the_actuator(banks: dict[str, Bank]) -> None:
    bank = banks["actuator"]
    d = BankDecision(bank, CONFIG)
    mu = np.full(bank.size, 0.001)
    targets = [h.target for h in bank.hypotheses]
    mu[targets.index("actuator:lon_L")] = 0.95
    mu[0] = 1.0 - (mu.sum() - mu[0])
    events = feed(d, 3.0, [mu] * 5)
    assert len(events) == 1
    e = events[0]
    assert (e.action, e.target, e.mode) == ("declared", "actuator:lon_L", "floating")
    lon_l_modes = targets.count("actuator:lon_L")  # floating, stuck and the loss grid: one group
    assert lon_l_modes == 2 + len(FdiConfig().loss_effectiveness_grid)
    assert e.as_dict() == {
        "t_s": 3.04,
        "action": "declared",
        "target": "actuator:lon_L",
        "mode": "floating",
        "probability": round(0.95 + 0.001 * (lon_l_modes - 1), 6),
    }


def test_a_loss_is_one_mode_reported_with_its_estimated_effectiveness(banks: dict[str, Bank]) -> None:
    """The loss grid's hypotheses form one mode, ``loss``; the event carries the probability-weighted
    remaining effectiveness (here (0.25 * 0.2 + 0.5 * 0.5 + 0.75 * 0.25) / 0.95)."""
    bank = banks["actuator"]
    labels = [h.column for h in bank.hypotheses]
    mu = np.zeros(bank.size)
    for label, p in (("loss:0.25", 0.2), ("loss:0.5", 0.5), ("loss:0.75", 0.25)):
        mu[labels.index(f"actuator:coll_L:{label}")] = p
    mu[0] = 0.05
    (e,) = feed(BankDecision(bank, CONFIG), 1.0, [mu] * 5)
    assert (e.target, e.mode) == ("actuator:coll_L", "loss")
    assert e.effectiveness == pytest.approx((0.25 * 0.2 + 0.5 * 0.5 + 0.75 * 0.25) / 0.95, rel=1e-12)
    assert e.probability == pytest.approx(0.95)
    # a mass moving within the grid is not a mode change
    moved = mu.copy()
    moved[labels.index("actuator:coll_L:loss:0.25")] = 0.9
    moved[labels.index("actuator:coll_L:loss:0.5")] = 0.02
    moved[labels.index("actuator:coll_L:loss:0.75")] = 0.03
    d = BankDecision(bank, CONFIG)
    events = feed(d, 1.0, [mu] * 5 + [moved] * 200)
    assert [(ev.action, ev.mode) for ev in events] == [("declared", "loss")]


def test_event_labels_of_every_sensor_mode(banks: dict[str, Bank]) -> None:
    bank = banks["sensor:gyro"]
    assert [h.label for h in bank.hypotheses] == [
        "nominal", "no_signal", "channel:p", "channel:q", "channel:r", "noisy",
        "stuck", "stuck:p", "stuck:q", "stuck:r", "bias", "bias:p", "bias:q", "bias:r",
    ]
    for index in range(1, bank.size):
        d = BankDecision(bank, CONFIG)
        mu = np.zeros(bank.size)
        mu[index], mu[0] = 0.99, 0.01
        (e,) = feed(d, 0.0, [mu] * 5)
        assert e.target == "sensor:gyro"
        assert e.mode == bank.hypotheses[index].label
        assert f"{e.target}:{e.mode}" == bank.hypotheses[index].column


def test_statustext_names_target_mode_and_probability() -> None:
    assert Event(1.0, "declared", "sensor:ahrs", "no_signal", 0.994).text == "FDI sensor:ahrs no_signal p=0.99"
    assert Event(1.0, "cleared", "sensor:ahrs", "no_signal", 0.0).text == "FDI sensor:ahrs no_signal cleared p=0.00"
    e = Event(1.0, "declared", "actuator:lon_L", "loss", 0.97, effectiveness=0.4987)
    assert e.text == "FDI actuator:lon_L loss p=0.97 eff=0.50"
    assert e.as_dict()["effectiveness"] == 0.4987
    assert "effectiveness" not in Event(1.0, "declared", "sensor:gps", "noisy", 0.97).as_dict()


def test_as_dict_rounds_to_microseconds_and_millionths() -> None:
    e = Event(1.23456789, "cleared", "sensor:gps", "channel:ve", 0.123456789)
    assert e.as_dict() == {
        "t_s": 1.234568,
        "action": "cleared",
        "target": "sensor:gps",
        "mode": "channel:ve",
        "probability": 0.123457,
    }


# ================================================================================================ hold


def test_a_hold_declares_nothing_and_confirmation_restarts_after_it(ahrs: Bank) -> None:
    """``hold`` (the pipeline's, while an actuator's recovery is being confirmed): no new target is
    declared, and one above the threshold throughout needs the whole confirmation time after the hold."""
    d = BankDecision(ahrs, CONFIG)
    high = probs(ahrs, no_signal=0.95)
    for i in range(30):  # 0.00-0.29 held: would have been declared at 0.04
        assert d.evaluate(round(i * DT, 9), high, hold=True) == []
    assert d.declared is None
    events = feed(d, 0.30, [high] * 5)
    assert declared_at(events) == [0.34]


def test_a_hold_still_clears_and_changes_modes(ahrs: Bank) -> None:
    d = declared_decision(ahrs, no_signal=0.99)
    low = probs(ahrs, no_signal=0.3)
    assert not d.recovering
    assert d.evaluate(1.0, low, hold=True) == []
    assert d.recovering  # below the clear threshold, waiting out the clear confirmation
    events = [e for i in range(1, 51) for e in d.evaluate(round(1.0 + i * DT, 9), low, hold=True)]
    assert [(e.t_s, e.action) for e in events] == [(1.5, "cleared")]
    assert not d.recovering
    d = declared_decision(ahrs, no_signal=0.99)
    theta = probs(ahrs, channel_theta=0.95)
    events = [e for i in range(101) for e in d.evaluate(round(1.0 + i * DT, 9), theta, hold=True)]
    assert [(e.action, e.mode) for e in events] == [("cleared", "no_signal"), ("declared", "channel:theta")]


# ============================================================================== evaluate_log (the pipeline's)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from([CONFIG, WEAK]),
       st.lists(st.tuples(st.integers(0, 5), st.sampled_from(["declare_probability", "clear_probability",
                                                              "declare_strong_probability"]),
                          st.floats(-1e-6, 1e-6)), min_size=1, max_size=120))
def test_evaluate_log_decides_exactly_as_evaluate(banks: dict[str, Bank], config: DecisionConfig,
                                                  steps: list[tuple[int, str, float]]) -> None:
    """The log-domain shortcut gives the same events and the same state as :meth:`evaluate` on the
    exponentials, including posteriors within a hair of the declare, clear and strong thresholds
    (where the shortcut must not decide, nor drop a candidate, where evaluate would not)."""
    bank = banks["sensor:ahrs"]
    a, b = BankDecision(bank, config), BankDecision(bank, config)
    for i, (mode, level, hair) in enumerate(steps):
        failed = min(max(getattr(config, level) + hair, 0.0), 1.0) if mode else 0.0
        mu = np.full(bank.size, 1e-9)
        mu[mode] += failed
        mu[0] += 1.0 - mu.sum()
        log_mu = np.log(mu)
        t = round(i * DT, 9)
        assert a.evaluate(t, np.exp(log_mu)) == b.evaluate_log(t, log_mu)
        assert (a.declared, a.mode, a._candidate, a._switch, a._clear_since) == (
            b.declared, b.mode, b._candidate, b._switch, b._clear_since)
