"""Which plant flies a scenario: the linear model's own (:class:`sim_bridge.sim.Simulation`) or a JSBSim
aircraft (:class:`sim_bridge.jsbsim_plant.JsbsimSimulation`), by the scenario's ``[plant] kind``; absent,
JSBSim when the vehicle file was generated from a JSBSim aircraft (``[origin] jsbsim_aircraft``)."""

from __future__ import annotations

from fdi_monitor.errors import ConfigError
from fdi_monitor.model.scenario import Scenario
from fdi_monitor.model.vehicle import VehicleModel
from sim_bridge.sim import Simulation


def plant_kind(model: VehicleModel, scenario: Scenario) -> str:
    """``"linear"`` or ``"jsbsim"`` for this vehicle and scenario."""
    if scenario.plant.kind is not None:
        return scenario.plant.kind
    return "jsbsim" if isinstance(model.spec.origin.get("jsbsim_aircraft"), str) else "linear"


def make_simulation(model: VehicleModel, scenario: Scenario, *, seed: int | None = None) -> Simulation:
    """The plant for ``scenario`` (same interface whichever it is)."""
    kind = plant_kind(model, scenario)
    if kind == "jsbsim":
        from sim_bridge.jsbsim_plant import JsbsimSimulation

        return JsbsimSimulation(model, scenario, seed=seed)
    if scenario.plant.turbulence != "none":
        raise ConfigError(
            f"{scenario.source}: plant.turbulence: JSBSim's turbulence needs plant.kind = \"jsbsim\" (the linear "
            f"plant's turbulence is the vehicle file's process noise), got {scenario.plant.turbulence!r}"
        )
    return Simulation(model, scenario, seed=seed)
