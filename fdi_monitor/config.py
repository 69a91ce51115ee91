"""Loading configuration files: the file-reading edge in front of the pure parsers in ``fdi_monitor.model``.

Every failure to read or decode a file becomes a :class:`~fdi_monitor.errors.ConfigError` whose
message starts with the file's path, so a user can fix the file without reading code.
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fdi_monitor.errors import ConfigError
from fdi_monitor.model.monitor_config import MonitorConfig, parse_monitor_config
from fdi_monitor.model.scenario import Scenario, parse_scenario
from fdi_monitor.model.stability import check_stabilisable
from fdi_monitor.model.vehicle import VehicleModel, assemble
from fdi_monitor.model.vehicle_file import parse_vehicle

if TYPE_CHECKING:
    from fdi_monitor.mavlink.sensor_map import SensorMap

__all__ = [
    "CONFIG_DIR",
    "DEFAULT_MONITOR",
    "DEFAULT_SCENARIOS",
    "DEFAULT_SITL_CONFIG",
    "DEFAULT_VEHICLE",
    "bundled_config_dir",
    "load_monitor_config",
    "load_scenario",
    "load_sensor_map",
    "load_toml",
    "load_vehicle",
    "monitor_config_for",
    "read_signing_key",
    "resolve_config_path",
]


def bundled_config_dir() -> Path:
    """The bundled configuration: ``fdi_monitor/bundled/`` inside an installed wheel (the build copies
    the source tree's top-level ``config/`` there, see ``pyproject.toml``), else the source tree's
    ``config/`` (a checkout, or an editable install). Top-level ``config/`` is the one source of truth."""
    here = Path(__file__).resolve().parent
    wheel = here / "bundled"
    if (wheel / "eagle_eye.toml").is_file():
        return wheel
    return here.parent / "config"


#: Where the bundled vehicle, monitor, SITL and scenario files are.
CONFIG_DIR = bundled_config_dir()
#: The bundled Eagle-Eye model.
DEFAULT_VEHICLE = CONFIG_DIR / "eagle_eye.toml"
#: The bundled scenarios.
DEFAULT_SCENARIOS = CONFIG_DIR / "scenarios"
#: The bundled SITL configuration (who the SITL obeys).
DEFAULT_SITL_CONFIG = CONFIG_DIR / "sitl.toml"


def resolve_config_path(path: str | os.PathLike[str]) -> Path:
    """``path`` as given if it exists; else, for a relative path that starts with ``config/`` (how the
    README names the bundled files), the bundled file of that name, so the README's commands work from
    any directory once the package is installed. Anything else is returned unchanged (and its reader
    then reports it missing, by the name the user gave)."""
    p = Path(path)
    if p.exists() or p.is_absolute() or not p.parts or p.parts[0] != "config":
        return p
    bundled = CONFIG_DIR.joinpath(*p.parts[1:])
    return bundled if bundled.exists() else p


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
    """Read a scenario file (docs/files.md) and check it against the vehicle's names.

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


def load_vehicle(path: str | os.PathLike[str] = DEFAULT_VEHICLE, *, check_controllers: bool = True) -> VehicleModel:
    """Read a vehicle-model file (``config/eagle_eye.toml``), assemble its matrices and check that the
    model can be flown: ``(A, B)`` stabilisable, also with any one actuator floating, and a stabilising
    LQR of the file's ``[controller]`` for each of those hypotheses (what the built-in FCS and the MM-FTC
    design at start-up), so a bad model fails here, before anything is started. A caller that never
    controls the vehicle (tlog replay) passes ``check_controllers=False``: the design costs python-control's
    import, about a second.

    Raises
    ------
    ConfigError
        If the file cannot be read or decoded, or any key is missing, malformed or of the wrong shape,
        or the model is not stabilisable; the message lists every problem, each starting with the path
        and naming the key.
    """
    model = assemble(parse_vehicle(load_toml(path), source=str(path)))
    check_stabilisable(model)
    if check_controllers:
        _check_controllers(model)
    return model


def _check_controllers(model: VehicleModel) -> None:
    """Design the LQR bank once (nominal, each actuator floating), reporting every failing hypothesis."""
    from fdi_monitor.control.lqr import design_lqr

    spec = model.spec.controller
    problems: list[str] = []
    design_lqr(model, spec, label="nominal")  # if this fails, the floating hypotheses fail the same way
    for j, name in enumerate(model.actuators.names):
        Bd = model.Bd.copy()
        Bd[:, j] = 0.0
        try:
            design_lqr(model, spec, Bd=Bd, label=f"actuator:{name}:floating")
        except ConfigError as exc:
            problems.append(str(exc))
    if problems:
        raise ConfigError("\n".join(problems))


#: The bundled monitor configuration.
DEFAULT_MONITOR = CONFIG_DIR / "monitor.toml"


def monitor_config_for(vehicle_path: str | os.PathLike[str]) -> Path:
    """The monitor configuration that goes with a vehicle file: ``<name>-monitor.toml`` beside
    ``<name>.toml`` when it exists (a generated vehicle's tuning, e.g. ``config/vehicles/c172x-monitor.toml``
    for ``c172x.toml``), else the bundled :data:`DEFAULT_MONITOR`."""
    p = Path(vehicle_path)
    own = p.with_name(f"{p.stem}-monitor.toml")
    return own if own.is_file() else DEFAULT_MONITOR


def load_monitor_config(
    path: str | os.PathLike[str] = DEFAULT_MONITOR,
    *,
    n_states: int = 10,
    sensors: Sequence[str] | Mapping[str, Sequence[str]] | None = None,
    actuators: Sequence[str] | None = None,
) -> MonitorConfig:
    """Read ``config/monitor.toml`` (FDI tuning, decisions, staleness).

    ``sensors`` are the vehicle's sensor names that per-sensor keys (``fdi.measurement_variance_scale``)
    are checked against (or each sensor's channels, ``VehicleModel.sensor_channels()``, which also checks a
    per-channel list's length) (default: the bundled model's, which every valid vehicle file has); ``actuators``
    the names ``fdi.actuator_recovery_rates_per_h`` is checked against (default: when the banks are built).

    Raises
    ------
    ConfigError
        If the file cannot be read or any key is unknown, of the wrong type or out of range.
    """
    data = load_toml(path)
    if sensors is None:
        return parse_monitor_config(data, source=str(path), n_states=n_states, actuators=actuators)
    return parse_monitor_config(data, source=str(path), n_states=n_states, sensors=sensors, actuators=actuators)


def load_sensor_map(path: str | os.PathLike[str], model: VehicleModel) -> SensorMap:
    """The ``[sensor_map]`` section of a monitor configuration file, checked against ``model`` (the
    built-in map of docs/mavlink.md when the section is absent).

    Raises
    ------
    ConfigError
        If the file cannot be read, or the section names an unknown sensor, channel, message or field
        (see :func:`fdi_monitor.mavlink.sensor_map.parse_sensor_map`).
    """
    from fdi_monitor.mavlink.sensor_map import parse_sensor_map

    return parse_sensor_map(load_toml(path).get("sensor_map"), source=str(path), model=model)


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
