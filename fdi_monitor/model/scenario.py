"""Fault-injection scenarios: what the simulated vehicle flies and which faults are injected when.

A scenario is the parsed form of a ``config/scenarios/*.toml`` file (docs/files.md, "Scenario file")::

    name = "paper-combined"
    duration_s = 20.0
    seed = 1
    [manoeuvre]                 # hover, then climb-rate command
    climb_start_s = 2.0
    climb_rate_mps = 2.5
    [plant]                     # optional
    derivative_scatter = 0.0
    [[faults]]                  # optional, repeatable
    target = "actuator:lon_L"
    mode = "floating"
    start_s = 3.0
    end_s = 10.0                # optional; absent = to the end

This module is pure: :func:`parse_scenario` takes the already-decoded TOML document (a mapping) and the
vehicle's sensor and actuator names; reading the file is :func:`fdi_monitor.config.load_scenario`'s job.
Parsing either returns a complete :class:`Scenario` or raises one :class:`ConfigError` that lists every
problem found, one per line, each as ``<source>: <key path>: expected <what>, got <what was found>``.
Array entries in key paths are numbered from 0 (``faults[0]`` is the first ``[[faults]]`` table).
"""

from __future__ import annotations

import difflib
import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Final, Literal

from fdi_monitor.errors import ConfigError
from fdi_monitor.model.schema import Problems

__all__ = [
    "ACTUATOR_MODES",
    "DEFAULT_NOISE_SCALE",
    "MAX_CLIMB_RATE_MPS",
    "MAX_DERIVATIVE_SCATTER",
    "PLANT_KINDS",
    "SENSOR_MODES",
    "TURBULENCE_LEVELS",
    "FaultKind",
    "FaultSpec",
    "Manoeuvre",
    "PlantOptions",
    "Scenario",
    "parse_scenario",
]

FaultKind = Literal["sensor", "actuator"]

#: Injectable sensor modes. ``no_signal``: the sensor outputs noise about zero; ``channel``: one channel
#: does; ``noisy``: the noise sigma is multiplied by ``scale``; ``stuck``: the output freezes at its value
#: when the fault starts; ``bias``: ``value`` is added to the output.
SENSOR_MODES: Final[tuple[str, ...]] = ("no_signal", "channel", "noisy", "stuck", "bias")
#: Injectable actuator modes. ``floating``: the actuator produces no moment (zero column of B and D);
#: ``stuck``: the actuator freezes at its position when the fault starts; ``loss``: loss of
#: effectiveness, the actuator's effect scaled by ``scale`` (the remaining effectiveness, 0 < scale < 1).
ACTUATOR_MODES: Final[tuple[str, ...]] = ("floating", "stuck", "loss")

#: Sigma factor of a ``noisy`` fault whose file does not give ``scale``.
DEFAULT_NOISE_SCALE: Final[float] = 10.0
#: Largest accepted climb-rate command, m/s (either sign).
MAX_CLIMB_RATE_MPS: Final[float] = 10.0
#: Largest accepted relative 1-sigma scatter of the plant's derivatives.
MAX_DERIVATIVE_SCATTER: Final[float] = 0.5

_MODES_BY_KIND: Final[Mapping[FaultKind, tuple[str, ...]]] = {
    "sensor": SENSOR_MODES,
    "actuator": ACTUATOR_MODES,
}
_ALL_MODES: Final[tuple[str, ...]] = SENSOR_MODES + tuple(m for m in ACTUATOR_MODES if m not in SENSOR_MODES)
#: Sensor modes that may name a channel (``channel`` must; the others may, to restrict themselves).
_CHANNEL_MODES: Final[tuple[str, ...]] = ("channel", "noisy", "stuck", "bias")

_TOP_KEYS: Final[tuple[str, ...]] = ("name", "duration_s", "seed", "manoeuvre", "plant", "faults")
_MANOEUVRE_KEYS: Final[tuple[str, ...]] = ("climb_start_s", "climb_rate_mps")
_PLANT_KEYS: Final[tuple[str, ...]] = ("derivative_scatter", "kind", "turbulence")
#: ``[plant] kind``: the linear model's own plant, or a JSBSim aircraft (absent: chosen from the vehicle file).
PLANT_KINDS: Final[tuple[str, ...]] = ("linear", "jsbsim")
#: ``[plant] turbulence``: JSBSim's own (MIL-F-8785C) turbulence at this severity.
TURBULENCE_LEVELS: Final[tuple[str, ...]] = ("none", "light", "moderate", "severe")
_FAULT_KEYS: Final[tuple[str, ...]] = ("target", "mode", "start_s", "end_s", "channel", "scale", "value")
_BARE_KEY: Final = re.compile(r"[A-Za-z0-9_-]+")


# --------------------------------------------------------------------------------------------------
# The parsed objects
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Manoeuvre:
    """Hover, then a constant climb-rate command from ``climb_start_s`` on (the paper's hover-to-climb).

    Parameters
    ----------
    climb_start_s
        Scenario time at which the vertical-rate command steps from 0 to ``climb_rate_mps``, s.
    climb_rate_mps
        Commanded climb rate after the step, m/s (positive up).
    climb_end_s
        Scenario time at which the command returns to 0 (level flight again); ``None``: the climb lasts
        to the end. Set by the benchmarks (scenario files have no such key).
    """

    climb_start_s: float
    climb_rate_mps: float
    climb_end_s: float | None = None

    def __post_init__(self) -> None:
        _require(
            math.isfinite(self.climb_start_s) and self.climb_start_s >= 0.0,
            "Manoeuvre.climb_start_s",
            "a finite number >= 0",
            self.climb_start_s,
        )
        _require(
            math.isfinite(self.climb_rate_mps) and abs(self.climb_rate_mps) <= MAX_CLIMB_RATE_MPS,
            "Manoeuvre.climb_rate_mps",
            f"a finite number with |value| <= {MAX_CLIMB_RATE_MPS:g}",
            self.climb_rate_mps,
        )
        _require(
            self.climb_end_s is None or (math.isfinite(self.climb_end_s) and self.climb_end_s > self.climb_start_s),
            "Manoeuvre.climb_end_s",
            "None or a finite number > climb_start_s",
            self.climb_end_s,
        )


@dataclass(frozen=True, slots=True)
class PlantOptions:
    """How the simulated plant differs from the monitor's model.

    Parameters
    ----------
    derivative_scatter
        Relative 1-sigma scatter applied to the plant's stability and control derivatives
        (0 = the plant is the model exactly).
    kind
        ``"linear"`` or ``"jsbsim"``; ``None`` (the key absent): JSBSim when the vehicle file names a JSBSim
        aircraft, else linear.
    turbulence
        JSBSim plant: its turbulence model's severity (``none`` / ``light`` / ``moderate`` / ``severe``).
    """

    derivative_scatter: float = 0.0
    kind: str | None = None
    turbulence: str = "none"

    def __post_init__(self) -> None:
        _require(
            0.0 <= self.derivative_scatter <= MAX_DERIVATIVE_SCATTER,
            "PlantOptions.derivative_scatter",
            f"a number in [0, {MAX_DERIVATIVE_SCATTER:g}]",
            self.derivative_scatter,
        )
        _require(self.kind is None or self.kind in PLANT_KINDS, "PlantOptions.kind",
                 f"one of {_quoted(PLANT_KINDS)}", self.kind)
        _require(self.turbulence in TURBULENCE_LEVELS, "PlantOptions.turbulence",
                 f"one of {_quoted(TURBULENCE_LEVELS)}", self.turbulence)


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """One injected fault: what fails, how, and during which window of scenario time.

    The object checks the rules that do not depend on the vehicle (mode valid for the kind, window
    ordering, which optional fields a mode takes); :func:`parse_scenario` also checks names against the
    vehicle. A ``noisy`` fault built without ``scale`` gets :data:`DEFAULT_NOISE_SCALE`.

    Parameters
    ----------
    target
        ``"sensor:<name>"`` or ``"actuator:<name>"``.
    mode
        One of :data:`SENSOR_MODES` for a sensor, :data:`ACTUATOR_MODES` for an actuator.
    start_s
        Scenario time the fault begins, s (inclusive).
    end_s
        Scenario time the fault ends, s (exclusive); ``None`` = it lasts to the end of the run.
    channel
        Mode ``channel``: the failed channel (required). Modes ``noisy``, ``stuck``, ``bias``: restricts
        the fault to that channel (``None`` = every channel of the sensor). Not used otherwise.
    scale
        Mode ``noisy``: factor (> 1) on the sensor's noise sigma. Mode ``loss`` (required): the
        actuator's remaining effectiveness, 0 < scale < 1. Not used otherwise.
    value
        Mode ``bias`` only: the offset added to the output, in the channel's units.
    """

    target: str
    mode: str
    start_s: float
    end_s: float | None = None
    channel: str | None = None
    scale: float | None = None
    value: float | None = None

    def __post_init__(self) -> None:
        kind_text, _, name = self.target.partition(":")
        kind = _kind_of(kind_text)
        if kind is None or not name:
            raise ConfigError(
                f"FaultSpec.target: expected 'sensor:<name>' or 'actuator:<name>', got {self.target!r}"
            )
        _require(
            self.mode in _MODES_BY_KIND[kind],
            "FaultSpec.mode",
            f"one of {_quoted(_MODES_BY_KIND[kind])} for {_article(kind)}",
            self.mode,
        )
        _require(
            math.isfinite(self.start_s) and self.start_s >= 0.0,
            "FaultSpec.start_s",
            "a finite number >= 0",
            self.start_s,
        )
        if self.end_s is not None:
            _require(
                math.isfinite(self.end_s) and self.end_s > self.start_s,
                "FaultSpec.end_s",
                f"a finite number > start_s ({self.start_s:g}) or None",
                self.end_s,
            )
        if self.mode == "noisy" and self.scale is None:
            object.__setattr__(self, "scale", DEFAULT_NOISE_SCALE)
        for key, expected in _option_rules(kind, self.mode, self.channel, self.scale, self.value):
            _require(False, f"FaultSpec.{key}", expected, getattr(self, key))
        if self.scale is not None:
            expected, ok = _scale_rule(self.mode)
            _require(math.isfinite(self.scale) and ok(self.scale), "FaultSpec.scale", expected, self.scale)
        if self.value is not None:
            _require(math.isfinite(self.value), "FaultSpec.value", "a finite number", self.value)

    @property
    def kind(self) -> FaultKind:
        """``"sensor"`` or ``"actuator"``."""
        return "sensor" if self.target.startswith("sensor:") else "actuator"

    @property
    def name(self) -> str:
        """The sensor or actuator name, e.g. ``"ahrs"`` or ``"lon_L"``."""
        return self.target.partition(":")[2]

    @property
    def label(self) -> str:
        """The mode as events name it: ``"channel:theta"`` for a channel fault, ``"stuck:theta"`` and
        ``"bias:theta"`` for a frozen or biased channel, the mode itself (``"no_signal"``, ``"noisy"``,
        ``"stuck"``, ``"bias"``, ``"floating"``, ``"loss"``) otherwise (a ``noisy`` fault restricted to
        one channel is still ``"noisy"``: the monitor has no per-channel noisy mode).
        """
        if self.mode == "channel" or (self.mode in ("stuck", "bias") and self.channel is not None):
            return f"{self.mode}:{self.channel}"
        return self.mode

    def active_at(self, t_s: float) -> bool:
        """Whether the fault is in effect at scenario time ``t_s``: ``start_s <= t_s < end_s``."""
        return self.start_s <= t_s and (self.end_s is None or t_s < self.end_s)

    def overlaps(self, other: FaultSpec) -> bool:
        """Whether the two faults' half-open time windows share any instant."""
        self_end = math.inf if self.end_s is None else self.end_s
        other_end = math.inf if other.end_s is None else other.end_s
        return self.start_s < other_end and other.start_s < self_end


@dataclass(frozen=True, slots=True)
class Scenario:
    """A complete fault-injection scenario.

    Parameters
    ----------
    name
        Scenario name (written to ``result.json``).
    duration_s
        Length of the run, s.
    seed
        Seed of the run's random generator (``numpy.random.default_rng(seed)``).
    manoeuvre
        The hover-to-climb command.
    plant
        How the simulated plant departs from the monitor's model.
    faults
        The injected faults, in file order; faults on one target never overlap in time.
    source
        Where the scenario came from (the file name), for messages.
    """

    name: str
    duration_s: float
    seed: int
    manoeuvre: Manoeuvre
    plant: PlantOptions = field(default_factory=PlantOptions)
    faults: tuple[FaultSpec, ...] = ()
    source: str = "<scenario>"

    def active_faults(self, t_s: float) -> tuple[FaultSpec, ...]:
        """The faults in effect at scenario time ``t_s``, in file order."""
        return tuple(f for f in self.faults if f.active_at(t_s))


# --------------------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------------------


def parse_scenario(
    data: Mapping[str, object],
    *,
    source: str,
    sensors: Mapping[str, Sequence[str]],
    actuators: Sequence[str],
) -> Scenario:
    """Validate a decoded scenario document and build the :class:`Scenario`.

    Parameters
    ----------
    data
        The TOML document as :func:`tomllib.load` returns it.
    source
        The file name (or other origin) that starts every error message.
    sensors
        The vehicle's sensor names, each mapped to its channel names in order.
    actuators
        The vehicle's actuator names.

    Returns
    -------
    Scenario
        The complete scenario, faults in file order.

    Raises
    ------
    ConfigError
        If anything is missing, unknown, of the wrong type or out of range. Every problem found is
        reported, one per line, as ``<source>: <key path>: expected ..., got ...``.
    """
    parser = _Parser(source=source, sensors=sensors, actuators=tuple(actuators))
    scenario = parser.scenario(data)
    if parser.found or scenario is None:
        parser.found.raise_if_any()
        raise ConfigError(f"{source}: no scenario")
    return scenario


class _Parser:
    """Walks one document, collecting problems (:class:`~fdi_monitor.model.schema.Problems`) instead of
    stopping at the first."""

    def __init__(self, *, source: str, sensors: Mapping[str, Sequence[str]], actuators: tuple[str, ...]):
        self.source = source
        self.found = Problems(source)
        self.sensors = sensors
        self.actuators = actuators

    # ---- reporting ----------------------------------------------------------------------------

    def problem(self, path: str, expected: str, got: str) -> None:
        self.found.add(path, f"expected {expected}, got {got}")

    def missing(self, path: str, expected: str) -> None:
        self.problem(path, expected, "nothing (required key is missing)")

    # ---- structure ----------------------------------------------------------------------------

    def table(self, path: str, raw: object, allowed: tuple[str, ...]) -> Mapping[str, object] | None:
        """``raw`` as a table, reporting a wrong type and every key not in ``allowed``."""
        if not isinstance(raw, Mapping):
            self.problem(path, "a table", _found(raw))
            return None
        for key in raw:
            if key not in allowed:
                key_text = str(key)
                hint = difflib.get_close_matches(key_text, allowed, n=1)
                suggestion = f" (did you mean {hint[0]!r}?)" if hint else ""
                self.problem(
                    _join(path, key_text),
                    f"only the keys {_quoted(allowed)}",
                    f"unknown key {key_text!r}{suggestion}",
                )
        return raw

    # ---- leaves -------------------------------------------------------------------------------

    def number(
        self,
        path: str,
        raw: object,
        expected: str,
        ok: Callable[[float], bool] = lambda _x: True,
    ) -> float | None:
        """``raw`` as a finite float satisfying ``ok``; ``expected`` describes the accepted values.

        TOML ints are accepted for numbers; bools are not, although Python's ``bool`` is an ``int``.
        """
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            self.problem(path, expected, _found(raw))
            return None
        number = float(raw)
        if not math.isfinite(number) or not ok(number):
            self.problem(path, expected, repr(number) if isinstance(raw, float) else repr(raw))
            return None
        return number

    def integer(self, path: str, raw: object, expected: str, ok: Callable[[int], bool]) -> int | None:
        if isinstance(raw, bool) or not isinstance(raw, int):
            self.problem(path, expected, _found(raw))
            return None
        if not ok(raw):
            self.problem(path, expected, repr(raw))
            return None
        return raw

    def string(self, path: str, raw: object, expected: str) -> str | None:
        if not isinstance(raw, str):
            self.problem(path, expected, _found(raw))
            return None
        return raw

    # ---- sections -----------------------------------------------------------------------------

    def scenario(self, data: Mapping[str, object]) -> Scenario | None:
        top = self.table("(document)", data, _TOP_KEYS)
        if top is None:
            return None

        name: str | None = None
        if "name" not in top:
            self.missing("name", "a non-empty string")
        else:
            name = self.string("name", top["name"], "a non-empty string")
            if name is not None and not name.strip():
                self.problem("name", "a non-empty string", repr(name))
                name = None

        duration_s: float | None = None
        if "duration_s" not in top:
            self.missing("duration_s", "a number > 0")
        else:
            duration_s = self.number("duration_s", top["duration_s"], "a number > 0", lambda x: x > 0.0)

        seed: int | None = None
        if "seed" not in top:
            self.missing("seed", "an integer >= 0")
        else:
            seed = self.integer("seed", top["seed"], "an integer >= 0", lambda n: n >= 0)

        manoeuvre: Manoeuvre | None = None
        if "manoeuvre" not in top:
            self.missing("manoeuvre", f"a table with the keys {_quoted(_MANOEUVRE_KEYS)}")
        else:
            manoeuvre = self.manoeuvre(top["manoeuvre"], duration_s)

        plant = PlantOptions()
        if "plant" in top:
            parsed_plant = self.plant(top["plant"])
            plant = parsed_plant if parsed_plant is not None else plant

        faults = self.faults(top["faults"], duration_s) if "faults" in top else ()

        if name is None or duration_s is None or seed is None or manoeuvre is None or self.found:
            return None
        return Scenario(
            name=name,
            duration_s=duration_s,
            seed=seed,
            manoeuvre=manoeuvre,
            plant=plant,
            faults=faults,
            source=self.source,
        )

    def manoeuvre(self, raw: object, duration_s: float | None) -> Manoeuvre | None:
        table = self.table("manoeuvre", raw, _MANOEUVRE_KEYS)
        if table is None:
            return None

        start_s: float | None = None
        start_expected, start_ok = _start_rule(duration_s)
        if "climb_start_s" not in table:
            self.missing("manoeuvre.climb_start_s", start_expected)
        else:
            start_s = self.number("manoeuvre.climb_start_s", table["climb_start_s"], start_expected, start_ok)

        rate_mps: float | None = None
        rate_expected = f"a number with |value| <= {MAX_CLIMB_RATE_MPS:g} (m/s)"
        if "climb_rate_mps" not in table:
            self.missing("manoeuvre.climb_rate_mps", rate_expected)
        else:
            rate_mps = self.number(
                "manoeuvre.climb_rate_mps",
                table["climb_rate_mps"],
                rate_expected,
                lambda x: abs(x) <= MAX_CLIMB_RATE_MPS,
            )

        if start_s is None or rate_mps is None:
            return None
        return Manoeuvre(climb_start_s=start_s, climb_rate_mps=rate_mps)

    def plant(self, raw: object) -> PlantOptions | None:
        table = self.table("plant", raw, _PLANT_KEYS)
        if table is None:
            return None
        scatter: float | None = 0.0
        if "derivative_scatter" in table:
            scatter = self.number(
                "plant.derivative_scatter",
                table["derivative_scatter"],
                f"a number in [0, {MAX_DERIVATIVE_SCATTER:g}]",
                lambda x: 0.0 <= x <= MAX_DERIVATIVE_SCATTER,
            )
        choices: dict[str, str | None] = {"kind": None, "turbulence": "none"}
        ok = True
        for key, allowed in (("kind", PLANT_KINDS), ("turbulence", TURBULENCE_LEVELS)):
            if key in table:
                value = self.string(f"plant.{key}", table[key], f"one of {_quoted(allowed)}")
                if value is not None and value not in allowed:
                    self.problem(f"plant.{key}", f"one of {_quoted(allowed)}", repr(value))
                    value = None
                ok = ok and value is not None
                choices[key] = value
        if scatter is None or not ok:
            return None
        turbulence = choices["turbulence"] or "none"
        return PlantOptions(derivative_scatter=scatter, kind=choices["kind"], turbulence=turbulence)

    def faults(self, raw: object, duration_s: float | None) -> tuple[FaultSpec, ...]:
        if isinstance(raw, str | bytes) or not isinstance(raw, Sequence):
            self.problem("faults", "an array of tables ([[faults]])", _found(raw))
            return ()
        parsed: list[tuple[int, FaultSpec]] = []
        for index, entry in enumerate(raw):
            fault = self.fault(f"faults[{index}]", entry, duration_s)
            if fault is not None:
                parsed.append((index, fault))
        # Two windows on one target would make the injected truth ambiguous (which mode wins?).
        for later, (index, fault) in enumerate(parsed):
            for earlier_index, earlier in parsed[:later]:
                if earlier.target == fault.target and earlier.overlaps(fault):
                    self.problem(
                        f"faults[{index}]",
                        f"a time window not overlapping faults[{earlier_index}] on the same target "
                        f"{fault.target!r} ({_window(earlier)})",
                        _window(fault),
                    )
        return tuple(fault for _, fault in parsed)

    def fault(self, path: str, raw: object, duration_s: float | None) -> FaultSpec | None:
        table = self.table(path, raw, _FAULT_KEYS)
        if table is None:
            return None
        before = len(self.found.lines)

        kind, name = self.target(f"{path}.target", table)

        mode: str | None = None
        modes = _ALL_MODES if kind is None else _MODES_BY_KIND[kind]
        mode_expected = f"one of {_quoted(modes)}" + ("" if kind is None else f" for {_article(kind)}")
        if "mode" not in table:
            self.missing(f"{path}.mode", mode_expected)
        else:
            mode = self.string(f"{path}.mode", table["mode"], mode_expected)
            if mode is not None and mode not in modes:
                self.problem(f"{path}.mode", mode_expected, repr(mode))
                mode = None

        start_s: float | None = None
        start_expected, start_ok = _start_rule(duration_s)
        if "start_s" not in table:
            self.missing(f"{path}.start_s", start_expected)
        else:
            start_s = self.number(f"{path}.start_s", table["start_s"], start_expected, start_ok)

        end_s: float | None = None
        if "end_s" in table:
            low = start_s if start_s is not None else 0.0
            low_text = f"start_s ({start_s:g})" if start_s is not None else "start_s"
            high_text = "" if duration_s is None else f" and <= duration_s ({duration_s:g})"
            end_s = self.number(
                f"{path}.end_s",
                table["end_s"],
                f"a number > {low_text}{high_text}",
                lambda x: x > low and (duration_s is None or x <= duration_s),
            )

        channel: str | None = None
        if "channel" in table:
            channel = self.string(f"{path}.channel", table["channel"], "a channel name (string)")
            if channel is not None and kind == "sensor" and name is not None:
                channels = tuple(self.sensors[name])
                if channel not in channels:
                    self.problem(
                        f"{path}.channel", f"one of {_quoted(channels)} (channels of {name!r})", repr(channel)
                    )
                    channel = None

        scale: float | None = None
        if "scale" in table:
            scale_expected, scale_ok = _scale_rule(mode)
            scale = self.number(f"{path}.scale", table["scale"], scale_expected, scale_ok)

        value: float | None = None
        if "value" in table:
            value = self.number(f"{path}.value", table["value"], "a finite number (the bias)")

        if kind is not None and mode is not None:
            if mode == "noisy" and scale is None and "scale" not in table:
                scale = DEFAULT_NOISE_SCALE
            # Presence rules look at the raw keys: a present-but-invalid field was reported above.
            for key, expected in _option_rules(
                kind, mode, table.get("channel"), table.get("scale"), table.get("value")
            ):
                got = "nothing (required key is missing)" if key not in table else _found(table[key])
                self.problem(f"{path}.{key}", expected, got)

        if len(self.found.lines) > before or kind is None or name is None or mode is None or start_s is None:
            return None
        return FaultSpec(
            target=f"{kind}:{name}",
            mode=mode,
            start_s=start_s,
            end_s=end_s,
            channel=channel,
            scale=scale,
            value=value,
        )

    def target(self, path: str, table: Mapping[str, object]) -> tuple[FaultKind | None, str | None]:
        """The fault's kind and name; the kind survives an unknown name so the mode can still be checked."""
        expected = "'sensor:<name>' or 'actuator:<name>'"
        if "target" not in table:
            self.missing(path, expected)
            return None, None
        target = self.string(path, table["target"], expected)
        if target is None:
            return None, None
        kind_text, _, name = target.partition(":")
        kind = _kind_of(kind_text)
        if kind is None:
            self.problem(path, expected, repr(target))
            return None, None
        known: Sequence[str] = tuple(self.sensors) if kind == "sensor" else self.actuators
        if name not in known:
            known_targets = _quoted([f"{kind}:{n}" for n in known])
            self.problem(path, f"a known {kind}, one of {known_targets}", repr(target))
            return kind, None
        return kind, name


# --------------------------------------------------------------------------------------------------
# Shared rules and message helpers
# --------------------------------------------------------------------------------------------------


def _option_rules(
    kind: str, mode: str, channel: object, scale: object, value: object
) -> list[tuple[str, str]]:
    """Which of the optional fields ``mode`` requires or forbids: ``(key, expected)`` per violation.

    Shared by :class:`FaultSpec` and the parser so both enforce the same table.
    """
    violations: list[tuple[str, str]] = []
    if kind == "actuator":
        if channel is not None:
            violations.append(("channel", "no channel for an actuator fault"))
    elif mode == "channel" and channel is None:
        violations.append(("channel", "a channel name for mode 'channel'"))
    elif mode not in _CHANNEL_MODES and channel is not None:
        violations.append(
            ("channel", f"no channel for mode {mode!r} (only modes {_quoted(_CHANNEL_MODES)} take one)")
        )
    if mode == "loss" and scale is None:
        violations.append(("scale", "a number in (0, 1) (the remaining effectiveness) for mode 'loss'"))
    elif mode not in ("noisy", "loss") and scale is not None:
        violations.append(("scale", f"no scale for mode {mode!r} (only modes 'noisy' and 'loss' take one)"))
    if mode == "bias" and value is None:
        violations.append(("value", "a finite number (the bias) for mode 'bias'"))
    elif mode != "bias" and value is not None:
        violations.append(("value", f"no value for mode {mode!r} (only mode 'bias' takes one)"))
    return violations


def _scale_rule(mode: str | None) -> tuple[str, Callable[[float], bool]]:
    """What ``scale`` must be: a sigma factor > 1 (``noisy``), a remaining effectiveness in (0, 1)
    (``loss``)."""
    if mode == "loss":
        return "a number in (0, 1) (the remaining effectiveness)", lambda x: 0.0 < x < 1.0
    return "a number > 1 (sigma factor)", lambda x: x > 1.0


def _require(condition: bool, path: str, expected: str, got: object) -> None:
    if not condition:
        raise ConfigError(f"{path}: expected {expected}, got {got!r}")


def _start_rule(duration_s: float | None) -> tuple[str, Callable[[float], bool]]:
    """What a start time must be: >= 0, and before the end of the run when the duration is known."""
    if duration_s is None:
        return "a number >= 0", lambda x: x >= 0.0
    return f"a number >= 0 and < duration_s ({duration_s:g})", lambda x: 0.0 <= x < duration_s


def _join(path: str, key: str) -> str:
    """``path.key``, quoting a key the way TOML would when it is not a bare key (keeps one line)."""
    if not _BARE_KEY.fullmatch(key):
        key = json.dumps(key)
    return key if path == "(document)" else f"{path}.{key}"


def _quoted(names: Sequence[str]) -> str:
    return ", ".join(repr(n) for n in names)


def _kind_of(text: str) -> FaultKind | None:
    if text == "sensor":
        return "sensor"
    if text == "actuator":
        return "actuator"
    return None


def _article(kind: str) -> str:
    return "an actuator" if kind == "actuator" else "a sensor"


def _window(fault: FaultSpec) -> str:
    end = "end" if fault.end_s is None else f"{fault.end_s:g}"
    return f"[{fault.start_s:g}, {end}) s"


def _found(raw: object) -> str:
    """Describe a value of the wrong type the way a TOML author would recognise it."""
    if isinstance(raw, bool):
        return f"boolean {'true' if raw else 'false'}"
    if isinstance(raw, int):
        return f"integer {raw}"
    if isinstance(raw, float):
        return f"float {raw!r}"
    if isinstance(raw, str):
        return f"string {_short(repr(raw))}"
    if isinstance(raw, Mapping):
        return "a table"
    if isinstance(raw, list | tuple):
        return "an array"
    if raw is None:
        return "None"
    return f"{type(raw).__name__} {_short(repr(raw))}"


def _short(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."
