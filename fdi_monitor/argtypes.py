"""argparse types shared by the two command lines (``fdi-monitor`` and ``eagle-eye-sitl``)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

__all__ = ["config_file", "positive_float", "seed_arg"]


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


def config_file(text: str) -> Path:
    """argparse type of ``--vehicle``, ``--scenario`` and ``--config``: a path, where ``config/...`` that
    does not exist here names the bundled file (:func:`fdi_monitor.config.resolve_config_path`)."""
    from fdi_monitor.config import resolve_config_path

    return resolve_config_path(text)
