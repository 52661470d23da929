"""The paper's case study end to end: ``gcs run`` with simlink, five agents and the GCS as processes.

Asserts the acceptance figures of the case study from the run's metrics, and
that a second run in lockstep gives the same metrics. Ports 25000-25999.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.e2e._acceptance import assert_case_study_metrics
from tests.onboard._agent_sitl import mission_copy

pytestmark = pytest.mark.slow

WALL_CLOCK_KEYS = {"landed_s", "sim_seconds"}
"""Metrics that depend on when the GCS noticed something (landing is commanded after the run)."""


def _run(tmp_path: Path, mission: Path, name: str, plan: Path | None = None) -> dict:
    out = tmp_path / name
    extra = ["--plan", str(plan)] if plan is not None else []
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "run", str(mission), "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    return json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict, Path]:
    tmp = tmp_path_factory.mktemp("case_study")
    mission = mission_copy(tmp, "case_study.toml", 25000)
    first = _run(tmp, mission, "run1")
    # the fast planner's local search is time-boxed, so re-planning may differ under load: the repeat flies
    # the same plan, which is what lockstep determinism is about
    return first, _run(tmp, mission, "run2", plan=tmp / "run1" / "plan"), tmp


def test_case_study_meets_the_paper(runs: tuple[dict, dict, Path]) -> None:
    m, _, tmp = runs
    assert_case_study_metrics(m)
    assert m["lost_vehicles"] == []
    report = tmp / "run1" / "report"
    for name in ("index.html", "fig5_formation.png", "fig6_mission.png", "reconstruction_error.png",
                 "formation_and_clearance.png"):
        assert (report / name).stat().st_size > 1000, name
    tlogs = sorted((tmp / "run1" / "tlogs").glob("vehicle_*.tlog"))
    assert len(tlogs) == 5 and all(t.stat().st_size > 10000 for t in tlogs)
    # the run's tlogs open with pymavlink's mavlogdump and hold the upload and the telemetry
    mavlogdump = shutil.which("mavlogdump.py")
    assert mavlogdump is not None
    out = subprocess.run([sys.executable, mavlogdump, "--types", "FILE_TRANSFER_PROTOCOL,LOCAL_POSITION_NED",
                          str(tlogs[0])], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert sum(" FILE_TRANSFER_PROTOCOL " in line for line in out.stdout.splitlines()) > 10
    assert sum(" LOCAL_POSITION_NED " in line for line in out.stdout.splitlines()) > 10


def test_lockstep_runs_repeat_exactly(runs: tuple[dict, dict, Path]) -> None:
    a, b, _ = runs
    keys = sorted(set(a) - WALL_CLOCK_KEYS)
    assert keys == sorted(set(b) - WALL_CLOCK_KEYS)
    for k in keys:
        if isinstance(a[k], float):
            assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-12), k
        else:
            assert a[k] == b[k], k
