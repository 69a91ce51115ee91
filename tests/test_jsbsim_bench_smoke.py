"""A short run of the JSBSim Monte-Carlo's unit of work and of its report: the benchmark's own code path,
on one failure, with the IMM and the chi-square peer fed the same samples."""

from __future__ import annotations

import pytest

from benchmarks.jsbsim_montecarlo import Case, fly, report
from fdi_monitor.model.scenario import Manoeuvre


@pytest.mark.slow
def test_one_elevator_failure_is_flown_scored_and_reported() -> None:
    case = Case("actuator:elevator", "floating")
    out = fly(case, "light", 3, 4.0, 8.0, Manoeuvre(climb_start_s=3.0, climb_rate_mps=2.0))
    declared = {(target, mode) for t, target, mode in out.imm if t >= 4.0}
    assert ("actuator:elevator", "floating") in declared
    assert all(t >= 4.0 for t, _, _ in out.imm)  # nothing before the onset
    text = report([out], seeds=1, duration_s=8.0, nominal_run_s=0.0, wall_s=out.wall_s)
    assert "actuator:elevator floating" in text
