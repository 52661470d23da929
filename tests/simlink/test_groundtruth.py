"""Ground-truth log: record, events, summary, read back, errors."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from simlink.errors import GroundTruthError
from simlink.groundtruth import ARRAYS, GroundTruthLog, load_groundtruth
from simlink.world import World
from tests.simlink.simhelpers import box_obstacle, quiet


def _crash_world() -> World:
    m = dataclasses.replace(quiet(), obstacles=(box_obstacle("wall", [3.0, -3.0, -8.0], [3.2, 3.0, 0.0]),))
    world = World(m, [1, 2])
    world.set_initial_state(1, [0.0, 0.0, -4.0], velocity_ned=[4.0, 0.0, 0.0], hover=True)
    return world


def test_log_round_trip_with_collision_and_lost_events(tmp_path: Path) -> None:
    world = _crash_world()
    steps = 300
    with GroundTruthLog(tmp_path / "run", world, capacity=16) as log:  # small capacity: it must grow
        log.record()
        for k in range(steps):
            world.step({2: np.full(4, 0.1)} if k == 10 else {}, {2: True} if k == 10 else {})
            log.record()
            if k == 100:
                log.event({"type": "lost", "vehicle_id": 2})
        assert log.samples == steps + 1
    gt = load_groundtruth(tmp_path / "run")
    assert set(ARRAYS) <= set(gt.arrays)
    k, n = steps + 1, 2
    assert gt.vehicle_ids == (1, 2)
    assert gt.arrays["position_ned"].shape == (k, n, 3)
    assert gt.arrays["quaternion"].shape == (k, n, 4)
    assert gt.arrays["rotor_speeds_rad_s"].shape == (k, n, 4)
    assert gt.arrays["armed"].dtype == bool and gt.arrays["armed"].shape == (k, n)
    np.testing.assert_allclose(gt.time_s, np.arange(k) * world.control_period_s)
    np.testing.assert_allclose(gt.arrays["position_ned"][-1, 0], world.state(1).position_ned)
    np.testing.assert_allclose(gt.arrays["position_ned"][:, 0, 0], 4.0 * gt.time_s, atol=1e-9)
    assert not gt.arrays["armed"][10, 1] and gt.arrays["armed"][11, 1]
    np.testing.assert_allclose(gt.arrays["commands"][11, 1], 0.1)
    assert gt.arrays["landed"][:, 1].all()  # 0.1 is far below hover thrust
    col = gt.column(1)
    assert col == 0
    types = [e["type"] for e in gt.events]
    assert types == ["lost", "collision", "collision_end"]
    lost, first, end = gt.events
    assert first["kind"] == "obstacle" and first["a"] == 1 and first["b"] == "wall"
    assert first["time_s"] == pytest.approx((3.0 - 0.4) / 4.0, abs=world.physics_step_s)
    assert lost["vehicle_id"] == 2 and lost["time_s"] == pytest.approx(101 * world.control_period_s)
    assert end["depth_m"] >= first["depth_m"] and end["depth_m"] == pytest.approx(0.4 + 0.1, abs=1e-3)  # box half + plate half
    s = gt.summary
    assert s["samples"] == k and s["duration_s"] == pytest.approx(steps * world.control_period_s)
    assert s["collision_count"] == 1 and s["collisions"][0]["depth_m"] == pytest.approx(end["depth_m"])
    assert s["lost_vehicles"] == [2]
    assert s["min_obstacle_clearance_m"] == pytest.approx(-0.5, abs=1e-3)
    assert s["min_vehicle_separation_m"] == pytest.approx(world.min_clearances()[1])
    with pytest.raises(GroundTruthError, match="no vehicle 9"):
        gt.column(9)


def test_events_are_on_disk_before_close_and_json_is_strict(tmp_path: Path) -> None:
    world = World(quiet(), [1])  # one vehicle, no obstacles: both clearances are infinite
    log = GroundTruthLog(tmp_path, world)
    log.record()
    log.event({"type": "note", "value": np.float64(1.5), "arr": np.arange(2)})
    lines = (tmp_path / "events.jsonl").read_text().splitlines()
    assert json.loads(lines[0]) == {"time_s": 0.0, "type": "note", "value": 1.5, "arr": [0, 1]}
    with pytest.raises(GroundTruthError, match="without a 'type'"):
        log.event({"value": 1})
    log.close()
    log.close()  # idempotent
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["min_obstacle_clearance_m"] is None and summary["min_vehicle_separation_m"] is None
    with pytest.raises(GroundTruthError, match="closed"):
        log.event({"type": "late"})


def test_load_rejects_missing_and_malformed_logs(tmp_path: Path) -> None:
    with pytest.raises(GroundTruthError, match="summary.json: missing"):
        load_groundtruth(tmp_path)
    world = World(quiet(), [1])
    with GroundTruthLog(tmp_path, world) as log:
        log.record()
    (tmp_path / "events.jsonl").write_text("{not json\n")
    with pytest.raises(GroundTruthError, match=r"events.jsonl:1: not JSON"):
        load_groundtruth(tmp_path)
    (tmp_path / "events.jsonl").write_text("")
    summary = json.loads((tmp_path / "summary.json").read_text())
    summary["version"] = 99
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(GroundTruthError, match="version 99"):
        load_groundtruth(tmp_path)
    summary["version"] = 1
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    np.savez(tmp_path / "groundtruth.npz", time_s=np.zeros(2))
    with pytest.raises(GroundTruthError, match="missing arrays"):
        load_groundtruth(tmp_path)


def test_a_crash_on_the_ground_is_one_collision_event_without_an_end(tmp_path: Path) -> None:
    world = World(quiet(), [1])
    world.set_initial_state(1, [0.0, 0.0, -3.0])  # rotors stopped: it falls
    with GroundTruthLog(tmp_path, world) as log:
        log.record()
        for _ in range(250):
            world.step({}, {})
            log.record()
    gt = load_groundtruth(tmp_path)
    assert [(e["type"], e["kind"]) for e in gt.events] == [("collision", "ground")]
    assert gt.events[0]["speed_m_s"] == pytest.approx(np.sqrt(2 * 9.80665 * 3.0), abs=0.02)
    assert gt.summary["collision_count"] == 1
    assert gt.arrays["landed"][-1, 0] and not gt.arrays["landed"][0, 0]
