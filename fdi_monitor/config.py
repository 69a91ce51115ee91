"""Loading configuration files: the file-reading edge in front of the pure parsers in ``fdi_monitor.core``.

Every failure to read or decode a file becomes a :class:`~fdi_monitor.core.errors.ConfigError` whose
message starts with the file's path, so a user can fix the file without reading code.
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fdi_monitor.core.errors import ConfigError
from fdi_monitor.core.monitor_config import MonitorConfig, parse_monitor_config
from fdi_monitor.core.scenario import Scenario, parse_scenario
from fdi_monitor.core.vehicle import VehicleModel, assemble, parse_vehicle

__all__ = [
    "DEFAULT_MONITOR",
    "DEFAULT_VEHICLE",
    "load_monitor_config",
    "load_scenario",
    "load_toml",
    "load_vehicle",
    "read_signing_key",
]

#: The bundled Eagle-Eye model (in the source tree next to the packages).
DEFAULT_VEHICLE = Path(__file__).resolve().parent.parent / "config" / "eagle_eye.toml"

# tomllib (Python 3.11) reports the position only inside the message: "Invalid value (at line 2, column 5)"
# or "... (at end of document)".
_POSITION = re.compile(
    r"\s*\(at (?:line (?P<line>\d+), column (?P<column>\d+)|(?P<end>end of document))\)\s*$"
)


def load_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and decode one TOML file.

    Parameters
    ----------
    path
        The file to read.

    Returns
    -------
    dict
        The document as :func:`tomllib.load` returns it.

    Raises
    ------
    ConfigError
        If the file is missing or unreadable, is not UTF-8, or is not valid TOML (the message then gives
        the line and column tomllib reports).
    """
    source = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError as exc:
        raise ConfigError(f"{source}: file not found") from exc
    except IsADirectoryError as exc:
        raise ConfigError(f"{source}: expected a file, got a directory") from exc
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read file ({exc.strerror or exc})") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{source}: expected UTF-8 text, got an undecodable byte at offset {exc.start}"
        ) from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        match = _POSITION.search(message)
        if match is None:
            raise ConfigError(f"{source}: invalid TOML: {message}") from exc
        where = "end of document" if match["end"] else f"line {match['line']}, column {match['column']}"
        raise ConfigError(f"{source}: {where}: invalid TOML: {message[: match.start()]}") from exc


def load_scenario(
    path: str | os.PathLike[str],
    vehicle_sensors: Mapping[str, Sequence[str]],
    vehicle_actuators: Sequence[str],
) -> Scenario:
    """Read a scenario file (DESIGN.md §4) and check it against the vehicle's names.

    Parameters
    ----------
    path
        The scenario file, e.g. ``config/scenarios/paper-combined.toml``.
    vehicle_sensors
        The vehicle's sensor names, each mapped to its channel names.
    vehicle_actuators
        The vehicle's actuator names.

    Raises
    ------
    ConfigError
        If the file cannot be read or decoded, or any key is missing, unknown or invalid; the message
        lists every problem, each starting with the path.
    """
    return parse_scenario(
        load_toml(path), source=str(path), sensors=vehicle_sensors, actuators=vehicle_actuators
    )


def load_vehicle(path: str | os.PathLike[str] = DEFAULT_VEHICLE) -> VehicleModel:
    """Read a vehicle-model file (``config/eagle_eye.toml``) and assemble its matrices.

    Raises
    ------
    ConfigError
        If the file cannot be read or decoded, or any key is missing, malformed or of the wrong shape;
        the message lists every problem, each starting with the path and naming the key.
    """
    return assemble(parse_vehicle(load_toml(path), source=str(path)))


#: The bundled monitor configuration.
DEFAULT_MONITOR = DEFAULT_VEHICLE.parent / "monitor.toml"


def load_monitor_config(path: str | os.PathLike[str] = DEFAULT_MONITOR, *, n_states: int = 10) -> MonitorConfig:
    """Read ``config/monitor.toml`` (FDI tuning, decisions, staleness).

    Raises
    ------
    ConfigError
        If the file cannot be read or any key is unknown, of the wrong type or out of range.
    """
    return parse_monitor_config(load_toml(path), source=str(path), n_states=n_states)


def read_signing_key(path: str | os.PathLike[str]) -> bytes:
    """A 32-byte key: the raw bytes, or 64 hexadecimal digits (a passphrase file is not accepted)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the signing key ({exc.strerror or exc})") from exc
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise ConfigError(f"{path}: expected a 32-byte signing key (raw or 64 hex digits), got {len(data)} bytes")
