"""The case study's acceptance (issue 8), checked on a run's metrics by every end-to-end test that flies it."""

from __future__ import annotations

PAPER_LEADER_E_P_RMS_M = 0.0372
"""The paper's leader position-error RMS under disturbances (the paper's figure): the bound to meet."""


def assert_case_study_metrics(m: dict) -> None:
    """Formation ≤ 1e-3 m, no collision, clearance and separation kept, reconstruction < 1e-3 m within 2 s,
    everyone in the target, leader e_p RMS within the paper's."""
    assert m["formation_error_m"] <= 1e-3, m["formation_error_m"]
    assert m["collisions"] == 0
    assert m["min_obstacle_clearance_m"] > 0.0
    assert m["min_vehicle_separation_m"] > 1.0
    assert m["reconstruction_error_m"] < 1e-3
    assert m["reconstruction_time_s"] <= 2.0
    assert m["all_in_target"] is True
    assert m["leader_e_p_rms"] <= PAPER_LEADER_E_P_RMS_M
