"""``benchmarks/tracking.py --via sitl``: the roulette flown by the onboard agent process against simlink.

A short flight (4 s run-in + 8 s of curve) in lockstep; ports 31500-31799.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks.inprocess import indi_factory, run_tracking, tracking_metrics
from benchmarks.tracking_sitl import advance_disturbances, fit_error, fly_sitl, hermite_polynomial
from ffcommon.mission import load_mission
from onboard.trajectories import RouletteReference, RunInReference

ROOT = Path(__file__).resolve().parents[2]
ROULETTE = ROOT / "missions" / "roulette.toml"
RUN_IN_S = 4.0
CURVE_S = 8.0
TABLE_I_INDI_E_P_RMS_M = 0.0372
"""The paper's INDI e_p RMS on the roulette (the paper's Table I): the bound to beat."""


def test_hermite_fit_of_the_run_in_reference_is_far_below_a_millimetre() -> None:
    mission = load_mission(ROULETTE)
    ref = RunInReference(RouletteReference.from_mission(mission.reference), 0.0, RUN_IN_S, 2.0)
    poly = hermite_polynomial(ref, 0.0, ref.end_time_s, 0.2)
    assert poly.n_segments == 30 and poly.order == 9
    ep, ey = fit_error(poly, ref, 0.0, n=601)
    assert ep < 1e-8 and ey < 1e-12
    t = 5.05  # inside a segment: velocity to snap match too
    np.testing.assert_allclose(poly.evaluate(t, 4)[:, :3], ref.sample(t).position, atol=1e-4)


@pytest.mark.slow
def test_sitl_tracking_meets_table_i_and_agrees_with_inprocess(tmp_path: Path) -> None:
    sitl = fly_sitl(ROULETTE, "indi", True, RUN_IN_S, CURVE_S, None, base_port=31500, work_dir=tmp_path)
    assert sitl.fit_error_m < 1e-6
    got = tracking_metrics(sitl.result.window(RUN_IN_S))
    assert got["duration_s"] == pytest.approx(CURVE_S, abs=0.005)
    mission = load_mission(ROULETTE)
    ref = RunInReference(RouletteReference.from_mission(mission.reference), 0.0, RUN_IN_S, CURVE_S)
    inproc = tracking_metrics(run_tracking(mission, indi_factory(), ref, RUN_IN_S + CURVE_S).window(RUN_IN_S))
    assert got["e_p_rms"] <= TABLE_I_INDI_E_P_RMS_M
    # the curve is flown 7 s later in SITL (take-off, settle), so f_ext and μ_ext meet it at another phase
    assert sitl.formation_start_s == pytest.approx(7.0)
    assert got["e_p_rms"] == pytest.approx(inproc["e_p_rms"], rel=0.25)
    assert got["e_p_max"] == pytest.approx(inproc["e_p_max"], rel=0.35)
    # at the same disturbance phase the process loop reproduces the in-process one closely
    same = tracking_metrics(run_tracking(advance_disturbances(mission, sitl.formation_start_s), indi_factory(), ref,
                                         RUN_IN_S + CURVE_S).window(RUN_IN_S))
    assert got["e_p_rms"] == pytest.approx(same["e_p_rms"], rel=0.05)
    assert got["e_p_max"] == pytest.approx(same["e_p_max"], rel=0.05)
    assert got["e_psi_rms"] == pytest.approx(same["e_psi_rms"], rel=0.15)


def test_advanced_disturbances_are_the_original_ones_later() -> None:
    mission = load_mission(ROULETTE)
    moved = advance_disturbances(mission, 7.0)
    for t in (0.0, 1.3, 4.0):
        np.testing.assert_allclose(moved.disturbances.force.value(t), mission.disturbances.force.value(t + 7.0),
                                   atol=1e-12)
        np.testing.assert_allclose(moved.disturbances.moment.value(t), mission.disturbances.moment.value(t + 7.0),
                                   atol=1e-12)


def test_sitl_refuses_an_on_trajectory_start(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from benchmarks.tracking import main

    rc = main(["--mission", str(ROULETTE), "--via", "sitl", "--start", "on-trajectory",
               "--json", str(tmp_path / "out.json")])
    assert rc == 2
    assert "on-trajectory is in-process only" in capsys.readouterr().err
    assert not (tmp_path / "out.json").exists()


def test_sitl_mission_copy_starts_on_the_ground_below_the_curve(tmp_path: Path) -> None:
    from benchmarks.tracking_sitl import sitl_mission_text

    text = sitl_mission_text(ROULETTE, tmp_path, 31900, np.array([7.8, -0.45, -4.0]), False, 5)
    (tmp_path / "m.toml").write_text(text, encoding="utf-8")
    m = load_mission(tmp_path / "m.toml")
    np.testing.assert_allclose(m.team.member(1).initial_position_m, [7.8, -0.45, 0.0])
    assert m.team.member(1).gcs_port == 32001 and not m.controller.indi.feedforward and m.sim.seed == 5
    assert m.security.keystore == tmp_path / "keys"
