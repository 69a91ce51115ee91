"""The project's exception tree.

One root, :class:`FdiError`; each subclass also inherits the matching built-in so callers that only
know Python's own exceptions still catch them (the python-control habit: ``ControlDimension(ValueError)``).
"""

from __future__ import annotations


class FdiError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(FdiError, ValueError):
    """A configuration, vehicle-model or scenario file is malformed.

    The message names the file, the offending key (dotted path, e.g. ``faults[1].mode``) and what was
    expected, so a user can fix the file without reading code.
    """


class InputError(FdiError, ValueError):
    """A measurement, command or packet handed to the pipeline is not acceptable (NaN, wrong length,
    unknown sensor, time going backwards)."""


class LinkError(FdiError, OSError):
    """A MAVLink link could not be opened or used (bad connection string, socket error)."""
