"""argparse types shared by the two command lines (``fdi-monitor`` and ``eagle-eye-sitl``)."""

from __future__ import annotations

import argparse
import math

__all__ = ["positive_float", "seed_arg"]


def seed_arg(text: str) -> int:
    """argparse type of ``--seed``: an integer >= 0 (numpy's seeds)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def positive_float(text: str) -> float:
    """argparse type of ``--speedup`` and other rates: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value
