"""Shared fixtures: the bundled vehicle model and scenario files, loaded once per session."""

from __future__ import annotations

import os

# pymavlink's mavutil picks MAVLink 1 unless this is set before its first import (docs/dependencies.md);
# the tests use mavutil as a ground station would, so they ask for MAVLink 2 first thing.
os.environ["MAVLINK20"] = "1"

import socket
from pathlib import Path

import pytest

from fdi_monitor.config import load_vehicle
from fdi_monitor.model.vehicle import VehicleModel

ROOT = Path(__file__).resolve().parent.parent
VEHICLE_FILE = ROOT / "config" / "eagle_eye.toml"
SCENARIOS = ROOT / "config" / "scenarios"


@pytest.fixture(scope="session")
def model() -> VehicleModel:
    return load_vehicle(VEHICLE_FILE)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
