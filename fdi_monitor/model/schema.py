"""The one way a configuration file is checked: every problem collected, each in the same format.

Every file parser (vehicle, scenario, monitor configuration, sensor map, SITL configuration) reads its
decoded TOML through a :class:`Problems` of its file, which records each problem as one line::

    <file>: <key>: expected <what was expected>, got <what was there>

(``config/monitor.toml: decision.declare_probability: expected a probability in [0, 1], got 1.5``) and
raises them together as one :class:`~fdi_monitor.errors.ConfigError` at the end, so a user fixes a
file in one go and nothing is half-applied. Keys are dotted TOML paths, list items indexed from 0
(``faults[1].mode``).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence

from fdi_monitor.errors import ConfigError

__all__ = ["Problems", "bounds", "is_number", "join", "suggest"]


def is_number(value: object) -> bool:
    """A finite int or float (TOML's booleans are not numbers)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def bounds(lo: float, hi: float, inclusive: bool = True) -> str:
    """How a range reads to a user: ``in [0, 1]``, ``>= 0``, ``> 1``, ``in (0, 1)``."""
    if math.isinf(hi):
        return f"{'>=' if inclusive else '>'} {lo:g}"
    return f"in [{lo:g}, {hi:g}]" if inclusive else f"in ({lo:g}, {hi:g})"


def suggest(name: str, options: Sequence[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest option, or nothing."""
    hint = difflib.get_close_matches(name, list(options), n=1)
    return f" (did you mean {hint[0]!r}?)" if hint else ""


def join(path: str, key: str | int) -> str:
    """``a.b`` + ``c`` -> ``a.b.c``; ``faults`` + 1 -> ``faults[1]``; ``""`` + ``c`` -> ``c``."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


class Problems:
    """The problems found in one file (``source``, as the user named it)."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.lines: list[str] = []

    def __bool__(self) -> bool:
        return bool(self.lines)

    def add(self, key: str, what: str) -> None:
        """One problem: ``<source>: <key>: <what>`` (no key: ``<source>: <what>``)."""
        self.lines.append(f"{self.source}: {key}: {what}" if key else f"{self.source}: {what}")

    def expected(self, key: str, expected: str, got: object) -> None:
        """``<key>: expected <expected>, got <got!r>``."""
        self.add(key, f"expected {expected}, got {got!r}")

    def raise_if_any(self) -> None:
        """Raise every problem found as one :class:`ConfigError`, one line each."""
        if self.lines:
            raise ConfigError("\n".join(self.lines))

    # ---- readers: each returns None (and records why) when the value is not usable ------------------
    def table(self, value: object, key: str) -> Mapping[str, object] | None:
        if not isinstance(value, Mapping):
            self.add(key, f"expected a table, got {type(value).__name__}")
            return None
        return value

    def unknown_keys(self, table: Mapping[str, object], key: str, allowed: Sequence[str]) -> None:
        """Every key of ``table`` not in ``allowed`` (a misspelt setting would otherwise be ignored)."""
        for k in table:
            if k not in allowed:
                self.add(join(key, str(k)), f"unknown key; expected one of {', '.join(allowed)}"
                         f"{suggest(str(k), allowed)}")

    def number(self, value: object, key: str, *, lo: float = -math.inf, hi: float = math.inf,
               inclusive: bool = True, what: str = "a number") -> float | None:
        """A finite number in the range (``what`` names it: "a probability", "a rate in Hz")."""
        if not is_number(value):
            self.expected(key, f"{what} (a finite number)" if what != "a number" else "a finite number", value)
            return None
        x = float(value)  # type: ignore[arg-type]
        if not (lo <= x <= hi if inclusive else lo < x < hi):
            self.expected(key, f"{what} {bounds(lo, hi, inclusive)}", value)
            return None
        return x

    def integer(self, value: object, key: str, *, lo: int | None = None, hi: int | None = None) -> int | None:
        if isinstance(value, bool) or not isinstance(value, int):
            self.expected(key, "an integer", value)
            return None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            if lo is not None and hi is not None:
                rng = f"in {lo}..{hi}"
            else:
                rng = f">= {lo}" if lo is not None else f"<= {hi}"
            self.expected(key, f"an integer {rng}", value)
            return None
        return value

    def string(self, value: object, key: str, *, choices: Sequence[str] | None = None) -> str | None:
        if not isinstance(value, str) or not value:
            self.expected(key, "a non-empty string" if choices is None else f"one of {', '.join(choices)}", value)
            return None
        if choices is not None and value not in choices:
            self.add(key, f"expected one of {', '.join(choices)}, got {value!r}{suggest(value, choices)}")
            return None
        return value

    def strings(self, value: object, key: str) -> list[str] | None:
        """A list of strings (an empty list is a list)."""
        if not isinstance(value, list):
            self.expected(key, "a list of strings", value)
            return None
        out: list[str] = []
        for i, item in enumerate(value):
            if not isinstance(item, str):
                self.expected(join(key, i), "a string", item)
            else:
                out.append(item)
        return out if len(out) == len(value) else None
