"""The per-period agent log: rows as recorded, NaN where there was no reference or estimate."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ffcommon.reference import ReferenceSample
from onboard.flight import AgentLog


def test_log_rows_grow_past_capacity_and_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    log = AgentLog(capacity=2)
    samples = [ReferenceSample(0.1 * k, rng.standard_normal((5, 3)), rng.standard_normal(3)) for k in range(5)]
    for k, s in enumerate(samples):
        log.record(0.1 * k, k % 8, s if k != 1 else None, s if k >= 3 else None, s.position[0], k % 2 == 0)
    assert len(log) == 5
    a = log.arrays()
    assert a["phase"].dtype == np.int8 and a["converged"].dtype == bool
    np.testing.assert_array_equal(a["time_s"], [0.1 * k for k in range(5)])
    np.testing.assert_array_equal(a["reference"][0], samples[0].to_vector())
    assert np.isnan(a["reference"][1]).all() and np.isnan(a["estimate"][:3]).all()
    np.testing.assert_array_equal(a["estimate"][4], samples[4].to_vector())
    np.testing.assert_array_equal(a["position_ned"][2], samples[2].position[0])
    log.save(tmp_path / "agent.npz")
    z = np.load(tmp_path / "agent.npz")
    for key, value in a.items():
        np.testing.assert_array_equal(z[key], value)
