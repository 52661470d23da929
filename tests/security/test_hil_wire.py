"""The agent's end of the HIL wire under attack: spoofed, replayed, far-future and NaN sensor frames.

The process tests play the simulator against a real ``onboard`` process
(``tests.onboard._agent_sitl.HilSimulator``): frames from the simulator's own
address and from another socket. Nothing they send may kill the agent, be
flown, or move its clock: a take-off scheduled for t = 1 s arms at 0.5 s and
climbs at 1 s, not when a frame stamped +100 s arrives. Ports 15710-15949
(``mission_copy`` bases 15710 and 15730: HIL +1, GCS +101, zenoh +201).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ffcommon import hilwire
from ffcommon.measurement import Measurement
from ffcommon.mission import load_mission
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from groundstation.sitl import SitlLayout, agent_argv, ensure_keys
from groundstation.supervisor import ProcessSupervisor
from onboard.flight import FlightCore, default_failsafe
from onboard.phases import ARM_LEAD_S, Phase
from tests.gcslink_support import wait_until
from tests.onboard._agent_sitl import ROOT, HilSimulator, mission_copy

PERIOD_US = 4000  # 250 Hz (roulette.toml)


def _hover(time_s: float) -> Measurement:
    return Measurement(time_s, np.array([0.0, 0.0, -9.80665]), np.zeros(3), np.array([0.0, 0.0, -1.0]), np.zeros(3),
                       np.array([1.0, 0.0, 0.0, 0.0]), np.full(4, 476.0))


def _with(m: Measurement, field: str, index: int, value: float) -> Measurement:
    a = getattr(m, field).copy()
    if index < 0:
        a[:] = value
    else:
        a[index] = value
    return replace(m, **{field: a})


BAD_VALUES = {  # what a broken or hostile sensor frame may carry, one value each
    "accel NaN": ("accel_frd", 0, math.nan),
    "accel 17 g": ("accel_frd", 2, -17.0 * 9.80665),
    "gyro inf": ("gyro_frd", 1, math.inf),
    "gyro 2100 deg/s": ("gyro_frd", 0, math.radians(2100.0)),
    "position NaN": ("position_ned", 2, math.nan),
    "position 20 km": ("position_ned", 0, 20_000.0),
    "velocity 150 m/s": ("velocity_ned", 1, 150.0),
    "quaternion zero": ("quaternion", -1, 0.0),
    "quaternion norm 1.01": ("quaternion", 0, 1.01),
    "rotor backwards": ("rotor_speeds_rad_s", 3, -50.0),
    "rotor 200 000 rpm": ("rotor_speeds_rad_s", 0, 200_000.0 * 2.0 * math.pi / 60.0),
}


def test_checked_decode_refuses_every_value_that_is_not_finite_or_plausible() -> None:
    enc, dec = hilwire.SensorFrameEncoder(1), hilwire.SensorFrameDecoder()
    good = enc.encode(PERIOD_US, _hover(0.004))
    assert dec.decode_checked(good) is not None
    for name, (field, index, value) in BAD_VALUES.items():
        data = enc.encode(PERIOD_US, _with(_hover(0.004), field, index, value))
        assert dec.decode(data) is not None, name  # the codec reads it ...
        assert dec.decode_checked(data) is None, name  # ... the vehicle does not fly it
    assert dec.stats.implausible == len(BAD_VALUES)
    # a frame on the limits is flown: 16 g, 2000 deg/s, 10 km, 100 m/s (float32 on the wire: just inside)
    edge = _with(_with(_with(_with(_hover(0.008), "accel_frd", 2, -15.999 * 9.80665), "gyro_frd", 0,
                             math.radians(1999.9)), "position_ned", 1, -9999.0), "velocity_ned", 0, 99.9)
    assert dec.decode_checked(enc.encode(2 * PERIOD_US, edge)) is not None
    n = 20_000
    t0 = time.perf_counter()
    for _ in range(n):
        dec.decode(good)
    t1 = time.perf_counter()
    for _ in range(n):
        dec.decode_checked(good)
    t2 = time.perf_counter()
    print(f"decode {1e6 * (t1 - t0) / n:.2f} us, decode_checked {1e6 * (t2 - t1) / n:.2f} us per datagram")


def test_frame_time_gate_flies_only_the_next_frames_of_the_run() -> None:
    g = hilwire.FrameTimeGate(max_ahead_s=2.0, rebase_after_s=2.0)
    assert g.admits(5.0, 0.0) and not g.accept(5.0, 0.0)  # the first frame: any time (an agent may join late)
    assert g.admits(5.004, 0.1) and not g.accept(5.004, 0.1)
    assert not g.admits(5.004, 0.2) and not g.admits(1.0, 0.2)  # repeated, replayed
    assert not g.admits(105.004, 0.2)  # +100 s
    assert g.admits(7.0, 0.2) and g.admits(5.5, 0.2)  # skipped frames (real time), up to lost_timeout_s ahead
    assert (g.old, g.ahead, g.last_s) == (2, 1, 5.004)
    assert not g.admits(105.0, 2.0)  # 1.9 s of wall time without a flown frame: still the old time base
    assert g.admits(105.0, 2.2) and g.accept(105.0, 2.2) and g.rebases == 1  # 2.1 s: a new time base
    assert g.admits(105.004, 2.3) and not g.accept(105.004, 2.3)
    assert not g.admits(hilwire.MAX_FRAME_TIME_S + 1.0, 10.0) and g.ahead == 3
    with pytest.raises(hilwire.HilWireError, match="positive"):
        hilwire.FrameTimeGate(math.nan, 1.0)


def _climbing_core() -> FlightCore:
    mission = load_mission(ROOT / "missions" / "roulette.toml")
    core = FlightCore(mission, 1, default_failsafe(mission))
    core.phases.arm(0.0)
    core.controller.reset(_hover(0.0))
    core.phases.takeoff(0.0, np.zeros(3), 0.0, 3.0)
    for k in range(10):
        core.step(_hover(k * 0.004), None, True)
    return core


def test_a_controller_fault_is_a_failsafe_landing_not_an_exit() -> None:
    core = _climbing_core()
    calls = []
    good_update = core.controller.update

    def broken(meas: Measurement, ref: object) -> np.ndarray:
        calls.append(meas.time_s)
        raise np.linalg.LinAlgError("Array must not contain infs or NaNs")

    core.controller.update = broken
    out = core.step(_hover(0.04), None, True)
    assert calls == [0.04, 0.04]  # tried, restarted, tried again
    vehicle = core.mission.vehicle
    span = vehicle.rotor_speed_max_rad_s - vehicle.rotor_speed_min_rad_s
    np.testing.assert_allclose(out.u, (vehicle.hover_rotor_speed_rad_s - vehicle.rotor_speed_min_rad_s) / span)
    assert out.armed and core.phases.phase == Phase.LANDING
    assert core.phases.failsafe_reason == "failsafe: controller failed at t = 0.040 s (LinAlgError), hover thrust"
    core.controller.update = lambda meas, ref: np.full(4, np.nan)  # no exception, but commands no rotor takes
    nan_out = core.step(_hover(0.044), None, True)
    assert nan_out.u.tolist() == out.u.tolist()
    core.controller.update = good_update
    later = core.step(_hover(0.048), None, True)
    assert np.isfinite(later.u).all() and core.phases.phase == Phase.LANDING
    # the events of a period go out with the next one (STATUSTEXT)
    assert nan_out.events[:2] == ("controller restarted at t = 0.040 s (LinAlgError)",
                                  "phase TAKEOFF -> LANDING at t = 0.040 s (failsafe: controller failed at t = 0.040 s "
                                  "(LinAlgError), hover thrust: landing)")
    assert later.events[0] == "controller restarted at t = 0.044 s (commands not finite)"


def test_a_controller_fault_cured_by_a_restart_is_reported_only() -> None:
    core = _climbing_core()
    good_update = core.controller.update
    fails = [1]

    def once(meas: Measurement, ref: object) -> np.ndarray:
        if fails:
            fails.pop()
            raise ValueError("transient")
        return good_update(meas, ref)

    core.controller.update = once
    core.step(_hover(0.04), None, True)
    out = core.step(_hover(0.044), None, True)
    assert core.phases.phase == Phase.TAKEOFF and not core.phases.failsafe_reason
    assert any("controller restarted at t = 0.040 s (ValueError)" in e for e in out.events)


def test_a_fault_on_the_ground_cancels_the_schedule() -> None:
    mission = load_mission(ROOT / "missions" / "roulette.toml")
    core = FlightCore(mission, 1, default_failsafe(mission))
    assert core.phases.schedule_takeoff(0.0, 1.0, 3.0).accepted
    core.phases.fault(0.2, "sensor time base changed")
    assert core.phases.events == ["failsafe: sensor time base changed (on the ground: schedule cancelled)"]
    assert core.phases.failsafe_reason == "failsafe: sensor time base changed"
    outs = [core.step(_hover(0.2 + k * 0.004), None, True) for k in range(300)]  # past the take-off time
    assert core.phases.phase == Phase.IDLE and not any(o.armed for o in outs)


def _agent(tmp_path: Path, base: int, sup: ProcessSupervisor) -> tuple[HilSimulator, VehicleLink]:
    path = mission_copy(tmp_path, "roulette.toml", base)
    mission = load_mission(path)
    ensure_keys(mission)
    sim = HilSimulator(mission, 1)
    sup.start("agent-1", agent_argv(path, SitlLayout(tmp_path / "run"), 1, ("--no-zenoh",)))
    sim.wait_hello()
    link = VehicleLink(1, "127.0.0.1", mission.team.member(1).gcs_port, key=gcs_signing_key(mission, 1),
                       background_heartbeat=True)
    link.wait_heartbeat(60)
    return sim, link


def _texts(link: VehicleLink) -> list[str]:
    return [t for _, _, t in link.statustexts]


@pytest.mark.slow
def test_spoofed_replayed_and_far_future_frames_fire_no_scheduled_takeoff(tmp_path: Path) -> None:
    with ProcessSupervisor(tmp_path / "logs") as sup:
        sim, link = _agent(tmp_path, 15710, sup)
        with sim, link:
            assert link.schedule_takeoff(1.0, 3.0).result == 0
            for k in range(50):
                sim.step(k * PERIOD_US)
            far = 100_000_000  # +100 s: would fire the take-off (and arm) at once
            sim.spoof(sim.frame(far))  # another process on the host
            sim.spoof(sim.frame(50 * PERIOD_US))  # ... with the very next period
            sim.send(sim.frame(far))  # the simulator's own address: a glitch or a forged source
            sim.send(sim.frame(49 * PERIOD_US + 2_100_000))  # beyond lost_timeout_s (2 s) ahead
            sim.send(sim.frame(10 * PERIOD_US))  # a replay
            sim.send(sim.frame(49 * PERIOD_US))  # the last period again
            armed_at = [sim.step(k * PERIOD_US).armed for k in range(50, 300)]
            assert wait_until(lambda: any(t.startswith("phase ARMED -> TAKEOFF") for t in _texts(link)), 10,
                              link.pump)
            assert all(c.time_us < 300 * PERIOD_US for c in sim.answers), "a forged frame was answered"
            # climbing; then the simulator is silent for more than lost_timeout_s and comes back on another
            # time base (restarted, or it ran on without this vehicle): flown, but the vehicle lands
            time.sleep(2.2)
            sim.step(50_000_000)
            sim.step(50_004_000)
            assert wait_until(lambda: any("TAKEOFF -> LANDING" in t for t in _texts(link)), 10, link.pump)
            sup.check()
    first_armed = 50 + armed_at.index(True)
    assert first_armed * PERIOD_US == round((1.0 - ARM_LEAD_S) * 1e6)  # armed 0.5 s before the climb, not earlier
    texts = _texts(link)
    assert "phase IDLE -> ARMED at t = 0.500 s" in texts
    assert "phase ARMED -> TAKEOFF at t = 1.000 s" in texts
    # the spoofed datagrams never reached the agent (connected socket); the four from the simulator's address did
    assert "sensor frames refused: 0 implausible, 2 old, 2 too far ahead; last flown t = 0.196 s" in texts
    assert "sensor time base changed to t = 50.000 s after 2 s without a usable frame" in texts
    assert ("phase TAKEOFF -> LANDING at t = 50.000 s (failsafe: sensor time base changed: landing)" in texts)


@pytest.mark.slow
def test_nan_and_implausible_frames_while_climbing_kill_nothing_and_are_not_flown(tmp_path: Path) -> None:
    with ProcessSupervisor(tmp_path / "logs") as sup:
        sim, link = _agent(tmp_path, 15730, sup)
        with sim, link:
            for k in range(5):
                sim.step(k * PERIOD_US)
            assert link.arm().result == 0
            assert link.takeoff(3.0).result == 0
            for k in range(5, 30):
                sim.step(k * PERIOD_US)
            sim.spoof(sim.frame((k + 1) * PERIOD_US, _with(sim.on_ground((k + 1) * 0.004), "accel_frd", 0, math.nan)))
            bad = list(BAD_VALUES.values())[:8]  # eight frames from the simulator's address: reported at 8
            answers = []
            for field, index, value in bad:
                k += 1
                t_us = k * PERIOD_US
                sim.send(sim.frame(t_us, _with(sim.on_ground(t_us * 1e-6), field, index, value)))
                answers.append(sim.step(t_us))  # the same period, now sane: flown
            for k in range(k + 1, k + 50):
                answers.append(sim.step(k * PERIOD_US))
            assert wait_until(lambda: any(t.startswith("sensor frames refused: 8") for t in _texts(link)), 10,
                              link.pump)
            sup.check()  # alive
    assert all(a.armed and all(math.isfinite(u) for u in a.controls) for a in answers)
    assert len({a.time_us for a in sim.answers if a.time_us > 0}) == len([a for a in sim.answers if a.time_us > 0])
    texts = _texts(link)
    assert any(t.startswith("phase ARMED -> TAKEOFF") for t in texts)
    assert "sensor frames refused: 8 implausible, 0 old, 0 too far ahead; last flown t = 0.144 s" in texts
    assert not any("failsafe" in t or "controller" in t for t in texts), texts  # nothing reached the controller
