"""Helpers for the tests that fly a short scenario through the FDI pipeline in-process: the bundled SITL
plant and FCS, every sample and command fed to a fresh :class:`FdiPipeline`."""

from __future__ import annotations

from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.fdi.samples import ActuatorCommand
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from sim_bridge.sim import Simulation


def events(model: VehicleModel, config: MonitorConfig, scenario: Scenario, ticks: int) -> list[Event]:
    """``scenario`` flown ``ticks`` base ticks, every sample and command to a fresh pipeline: its events."""
    sim = Simulation(model, scenario)
    pipe = FdiPipeline(model, config)
    for _ in range(ticks):
        out = sim.tick()
        pipe.on_samples(out.samples)
        pipe.on_command(ActuatorCommand(out.t_s, out.command_rad))
    return pipe.events


def declarations(model: VehicleModel, config: MonitorConfig, scenario: Scenario, ticks: int) -> list[Event]:
    """:func:`events`' declarations."""
    return [e for e in events(model, config, scenario, ticks) if e.action == "declared"]


def climb_declarations(model: VehicleModel, config: MonitorConfig, fault: FaultSpec, seed: int) -> list[Event]:
    """``fault`` in a slow climb (0.5 m/s from 2 s, 5 % derivative scatter), 601 ticks (6 s): the declarations,
    every one checked to fall at or after the fault's onset."""
    scenario = Scenario(
        name=f"{fault.target} {fault.mode}", duration_s=6.0, seed=seed,
        manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=0.5),
        plant=PlantOptions(derivative_scatter=0.05),
        faults=(fault,),
    )
    declared = declarations(model, config, scenario, 601)
    assert all(e.t_s >= fault.start_s for e in declared), declared
    return declared
