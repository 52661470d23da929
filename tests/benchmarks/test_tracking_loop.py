"""Closed loop in process: INDI, its ablation and the SMC baseline on a short piece of the roulette,
a 3 N step in hover, and the benchmark CLI's user-facing behaviour."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks import tracking
from benchmarks.inprocess import indi_factory, run_tracking, smc_factory, tracking_metrics
from benchmarks.step_disturbance import step_response
from ffcommon.mission import load_mission
from onboard.trajectories import RouletteReference, RunInReference

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "roulette.toml"
RUN_IN_S = 2.0
WINDOW_S = 3.0


@pytest.fixture(scope="module")
def short_runs() -> dict[str, dict[str, float]]:
    """2 s run-in from hover, then 3 s of the roulette at full speed, disturbances and noise on."""
    m = load_mission(MISSION)
    ref = RunInReference(RouletteReference.from_mission(m.reference), 0.0, RUN_IN_S, WINDOW_S)
    out = {}
    for name, factory in (("indi", indi_factory()), ("noff", indi_factory(feedforward=False)),
                          ("smc", smc_factory())):
        r = run_tracking(m, factory, ref, RUN_IN_S + WINDOW_S)
        out[name] = tracking_metrics(r.window(RUN_IN_S))
    return out


def test_indi_tracks_the_roulette_to_centimetres(short_runs: dict[str, dict[str, float]]) -> None:
    m = short_runs["indi"]
    assert m["e_p_rms"] < 0.02
    assert m["e_p_max"] < 0.04
    assert m["e_psi_rms"] < 0.02
    assert m["max_tilt_rad"] > 0.8  # the roulette really was flown at speed
    assert m["duration_s"] == pytest.approx(WINDOW_S)


def test_feedforward_ablation_and_smc_are_clearly_worse(short_runs: dict[str, dict[str, float]]) -> None:
    indi = short_runs["indi"]["e_p_rms"]
    assert short_runs["noff"]["e_p_rms"] > 3.0 * indi
    assert short_runs["smc"]["e_p_rms"] > 2.0 * indi
    assert short_runs["smc"]["e_p_rms"] < 0.06  # a working, tuned baseline, not a diverging one


@pytest.mark.parametrize("force_n, axis", [(3.0, 0), (2.0, 1), (1.0, 0)])
def test_step_force_in_hover_is_rejected_without_a_limit_cycle(force_n: float, axis: int) -> None:
    res = step_response(load_mission(MISSION), "indi", force_n, axis, with_sinusoids=False, duration_s=3.0)
    # the vehicle's attitude authority bounds the 3 N peak from below at ≈ 8 cm (docs/control.md)
    assert res["peak_deviation_m"] < 0.13 * force_n / 3.0 + 0.01
    # settled, not ringing: a too-stiff outer loop turns the saturated attitude loop into a limit cycle
    assert res["deviation_2s_after_m"] < 0.005
    assert res["deviation_before_step_m"] < 0.005


def test_bad_mission_is_a_clean_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = tracking.main(["--mission", str(tmp_path / "nope.toml"), "--json", str(tmp_path / "o.json")])
    assert code == 2
    err = capsys.readouterr().err
    assert "nope.toml" in err and "no such file" in err and "Traceback" not in err
    case = ROOT / "missions" / "case_study.toml"
    assert tracking.main(["--mission", str(case), "--json", str(tmp_path / "o.json")]) == 2
    assert "no [reference]" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_writes_one_flat_json_object(tmp_path: Path) -> None:
    out = tmp_path / "indi.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "tracking.py"), "--mission", str(MISSION),
                           "--controller", "indi", "--run-in", "1.5", "--duration", "1.0", "--json", str(out)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("\n") == 1 and proc.stdout.startswith("tracking indi inprocess")
    data = json.loads(out.read_text())
    for key in ("e_p_rms", "e_p_max", "e_p_ise", "e_psi_rms", "e_psi_max", "e_psi_ise", "max_tilt_rad",
                "max_thrust_fraction", "saturation_time_s", "controller_update_us"):
        assert isinstance(data[key], float) and np.isfinite(data[key])
    assert all(not isinstance(v, (dict, list)) for v in data.values())
    assert data["e_p_rms"] < 0.03


def test_indi_started_on_the_trajectory_absorbs_the_thrust_transient() -> None:
    m = load_mission(MISSION)
    r = run_tracking(m, indi_factory(), RouletteReference.from_mission(m.reference), 2.0, start="on_trajectory")
    assert r.tilt_rad[0] > 0.9  # really placed on the curve, tilted, not level
    metrics = tracking_metrics(r)
    assert metrics["e_p_max"] < 0.04
    assert metrics["e_p_rms"] < 0.02
