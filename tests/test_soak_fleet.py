"""The fleet soak's short version: ``eagle-eye-sitl --vehicles 2`` (a separate process) and the fleet
monitor in-process on loopback, the two-minute soak's three faults on both vehicles (seeds 8 and 9).
Each vehicle is scored on its own: every fault declared on its target, nothing else declared, no input
lost, every covariance of both pipelines symmetric positive definite.

The ten vehicle-hours are ``python -m benchmarks.soak_fleet`` (not in CI; figures in
``benchmarks/results/soak_fleet.md``).
"""

from __future__ import annotations

import pytest

from benchmarks.soak_fleet import report, run_fleet_soak
from tests.test_soak import OPTIONS

pytestmark = [pytest.mark.network, pytest.mark.slow]


@pytest.mark.timeout(150)
def test_two_vehicle_fleet_soak() -> None:
    res = run_fleet_soak(OPTIONS, 2)
    text = report(res, "tests/test_soak_fleet.py")
    assert res.sitl_rc == 0, res.sitl_out
    assert [v.sysid for v in res.vehicles] == [1, 2]
    assert res.probe.kernel_drops == 0 and res.link_drops == 0, text
    for v in res.vehicles:
        assert v.samples_lost(res.expected_samples) == 0 and v.drops == 0 and v.restarts == 0, text
        assert len(v.score.outcomes) == 3
        assert all(o.declared and o.mode_as_documented for o in v.score.outcomes), text
        assert v.score.false_declarations == [], text
    assert res.false_declarations == []
    # both pipelines checked all along, and the two vehicles flew different noise (seeds 8 and 9)
    assert res.probe.checks >= 2 * 50 and res.probe.cholesky_failures == 0 and res.probe.nonfinite == 0, text
    assert res.probe.worst_asym <= 1e-12 and res.probe.min_eig > 0.0, text
    delays = [[o.delay_s for o in v.score.outcomes] for v in res.vehicles]
    assert delays[0] != delays[1], text
    assert res.vehicle_hours == pytest.approx(2 * OPTIONS.vehicle_s / 3600.0)
