"""One run of ``benchmarks/live_hover.py``: a floating lon_L injected through a real MAVProxy in pure hover,
with the default probe, is declared on lon_L (the measurement works end to end; the benchmark's own
table is in benchmarks/results/probe.md)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

from benchmarks.live_hover import INJECT_AT_S, fly, table

_HAVE_MAVPROXY = shutil.which("mavproxy.py") is not None or (Path(sys.executable).parent / "mavproxy.py").exists()
pytestmark = [pytest.mark.network, pytest.mark.skipif(not _HAVE_MAVPROXY, reason="MAVProxy is not installed")]


def test_a_live_floating_cyclic_in_hover_is_declared_through_mavproxy(tmp_path: Path) -> None:
    run = fly("always", 1, 10.0, tmp_path)
    assert run.inject_s is not None and abs(run.inject_s - INJECT_AT_S) < 0.1
    assert run.lon_l is not None, run
    assert run.lon_l[1] in ("floating", "loss", "stuck"), run  # the probe's naming trade-off (probe.md)
    assert run.delay_s is not None and 0.0 < run.delay_s < 5.0, run
    assert run.others == [], run
    assert "| always | 1 |" in table([run])
