"""Shared fixtures: the bundled vehicle model and scenario files, loaded once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from fdi_monitor.config import load_vehicle
from fdi_monitor.core.vehicle import VehicleModel

ROOT = Path(__file__).resolve().parent.parent
VEHICLE_FILE = ROOT / "config" / "eagle_eye.toml"
SCENARIOS = ROOT / "config" / "scenarios"


@pytest.fixture(scope="session")
def model() -> VehicleModel:
    return load_vehicle(VEHICLE_FILE)
