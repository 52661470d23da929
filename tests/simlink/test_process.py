"""Process-level tests: ``simlink`` as a subprocess, agents over real UDP, lockstep, lost vehicles, garbage.

Ports 20200-20499 (this file's range inside the simulator tests' 20000-20999).
"""

from __future__ import annotations

import os
import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from ffcommon import hilwire
from ffcommon.mission import load_mission
from simlink.groundtruth import load_groundtruth
from tests.simlink._sitl import Processes, finish, mission_with_port, read_json, responder_argv, simlink_argv

pytestmark = pytest.mark.slow


def _hover_target(mission: Path, vehicle: int) -> np.ndarray:
    m = load_mission(mission)
    p0 = m.team.member(vehicle).initial_position_m
    return np.array([p0[0], p0[1], -m.takeoff.altitude_m])


def test_pymavlink_client_drives_one_vehicle_in_lockstep(tmp_path: Path) -> None:
    """The test process is the agent, with pymavlink: the world waits for every answer."""
    mission = mission_with_port(tmp_path, 20200)
    port = 20201
    m = load_mission(mission)
    hover_u = (m.vehicle.hover_rotor_speed_rad_s - m.vehicle.rotor_speed_min_rad_s) / (
        m.vehicle.rotor_speed_max_rad_s - m.vehicle.rotor_speed_min_rad_s)
    steps = 50
    with Processes() as procs:
        sim = procs.start(simlink_argv("--mission", str(mission), "--vehicles", "1", "--duration", str(steps * 0.004),
                                       "--lost-timeout", "5", "--start-timeout", "60", "--json",
                                       str(tmp_path / "run.json"), "--log", str(tmp_path / "log")))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(0.2)
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
        parser = mavlink2.MAVLink(None)
        deadline = time.monotonic() + 60
        times: list[int] = []
        kinds: set[str] = set()
        sock.sendto(mav.heartbeat_encode(18, 8, 0, 0, 0, 3).pack(mav), ("127.0.0.1", port))
        try:
            while len(times) < steps and time.monotonic() < deadline:
                try:
                    data = sock.recv(65535)
                except TimeoutError:
                    sock.sendto(mav.heartbeat_encode(18, 8, 0, 0, 0, 3).pack(mav), ("127.0.0.1", port))
                    continue
                for msg in parser.parse_buffer(data) or []:
                    kinds.add(msg.get_type())
                    if msg.get_type() != "HIL_SENSOR":
                        continue
                    times.append(msg.time_usec)
                    if len(times) == 10:
                        # lockstep: without our answer the simulator must not go on
                        t_wait = time.monotonic()
                        with pytest.raises(TimeoutError):
                            while time.monotonic() - t_wait < 0.6:
                                more = sock.recv(65535)
                                assert not any(x.get_type() == "HIL_SENSOR" for x in parser.parse_buffer(more) or [])
                    out = mav.hil_actuator_controls_encode(msg.time_usec, [hover_u] * 4 + [0.0] * 12, 128, 1)
                    sock.sendto(out.pack(mav), ("127.0.0.1", port))
                    mav.seq = (mav.seq + 1) % 256
        finally:
            sock.close()
        rc, out, err = finish(sim, 60)
    assert rc == 0, err
    assert times == [4000 * k for k in range(steps)]
    assert {"HIL_SENSOR", "ODOMETRY", "HEARTBEAT", "HIL_STATE_QUATERNION"} <= kinds
    summary = read_json(tmp_path / "run.json")
    assert summary["steps"] == steps and summary["lost"] == "" and summary["stale_commands"] == 0
    gt = load_groundtruth(tmp_path / "log")
    assert gt.arrays["armed"][1:].all() and not gt.arrays["armed"][0].any()
    np.testing.assert_allclose(gt.arrays["commands"][1:, 0, :], hover_u, rtol=1e-6)


def _hover_run(tmp_path: Path, name: str, base: int, seed: int, vehicles: str | None, duration: float) -> Path:
    mission = mission_with_port(tmp_path, base)
    args = ["--mission", str(mission), "--demo-hover", "--duration", str(duration), "--seed", str(seed),
            "--log", str(tmp_path / name), "--json", str(tmp_path / f"{name}.json"), "--start-timeout", "120"]
    if vehicles:
        args += ["--vehicles", vehicles]
    with Processes() as procs:
        rc, out, err = finish(procs.start(simlink_argv(*args)), 240)
    assert rc == 0, err
    assert "hover error" in out
    return mission


def test_hover_responder_takes_one_vehicle_off(tmp_path: Path) -> None:
    mission = _hover_run(tmp_path, "one", 20210, seed=3, vehicles="1", duration=8.0)
    gt = load_groundtruth(tmp_path / "one")
    assert gt.vehicle_ids == (1,)
    assert len(gt.time_s) == 2001
    p = gt.arrays["position_ned"][:, 0, :]
    assert p[0, 2] == 0.0 and gt.arrays["landed"][0, 0]
    # after the 4 s climb and 2 s settle it holds the hover point within a few cm despite the disturbances
    late = gt.time_s >= 6.0
    err = np.linalg.norm(p[late] - _hover_target(mission, 1), axis=1)
    assert err.max() < 0.06
    s = read_json(tmp_path / "one.json")
    assert s["vehicles"] == 1 and s["hover_error_max_m"] < 0.06


def test_five_vehicles_are_deterministic_for_a_seed(tmp_path: Path) -> None:
    mission = _hover_run(tmp_path, "a", 20220, seed=11, vehicles=None, duration=3.0)
    _hover_run(tmp_path, "b", 20230, seed=11, vehicles=None, duration=3.0)
    _hover_run(tmp_path, "c", 20240, seed=12, vehicles=None, duration=3.0)
    a, b, c = (load_groundtruth(tmp_path / n) for n in "abc")
    assert a.vehicle_ids == (1, 2, 3, 4, 5)
    assert set(a.arrays) == set(b.arrays)
    for name in a.arrays:
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)
    # the seed matters (sensor noise reaches the controllers): another seed, other trajectories
    assert not np.array_equal(a.arrays["position_ned"], c.arrays["position_ned"])
    # and every vehicle is climbing towards its hover point
    z = a.arrays["position_ned"][-1, :, 2]
    assert np.all(z < -2.0)
    for col, vid in enumerate(a.vehicle_ids):
        xy = a.arrays["position_ned"][-1, col, :2]
        np.testing.assert_allclose(xy, _hover_target(mission, vid)[:2], atol=0.05)


def test_a_silent_vehicle_is_declared_lost_and_the_others_go_on(tmp_path: Path) -> None:
    mission = mission_with_port(tmp_path, 20250)
    duration = 4.0
    with Processes() as procs:
        sim = procs.start(simlink_argv("--mission", str(mission), "--duration", str(duration), "--lost-timeout", "0.5",
                                       "--start-timeout", "120", "--log", str(tmp_path / "log"), "--json",
                                       str(tmp_path / "run.json")))
        for v in (1, 2, 3, 4, 5):
            extra = ["--silent-after", "1.0"] if v == 3 else []
            procs.start(responder_argv(mission, v, *extra))
        rc, out, err = finish(sim, 240)
    assert rc == 0, err
    assert "vehicle 3 lost" in err
    s = read_json(tmp_path / "run.json")
    assert s["lost"] == "3" and s["sim_seconds"] == pytest.approx(duration)
    gt = load_groundtruth(tmp_path / "log")
    lost = [e for e in gt.events if e["type"] == "lost"]
    assert [e["vehicle_id"] for e in lost] == [3]
    assert lost[0]["time_s"] == pytest.approx(1.0)
    assert gt.summary["lost_vehicles"] == [3]
    assert len(gt.time_s) == int(duration / 0.004) + 1
    # vehicle 3 is held at its last command from t = 1 s on; the others keep being controlled
    cmds = gt.arrays["commands"]
    col3 = gt.column(3)
    after = gt.time_s > 1.01
    assert np.all(cmds[after, col3, :] == cmds[np.argmax(after), col3, :])
    for vid in (1, 2, 4, 5):
        c = gt.column(vid)
        assert np.ptp(cmds[after, c, 0]) > 0.0
        assert gt.arrays["position_ned"][-1, c, 2] < -2.0


def _garbage(rng: np.random.Generator, good: bytes, k: int) -> bytes:
    kind = k % 3
    if kind == 0:
        return rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8).tobytes()
    if kind == 1:
        return good[: int(rng.integers(1, len(good)))]
    bad = bytearray(good)
    bit = int(rng.integers(8, 8 * len(bad)))
    bad[bit // 8] ^= 1 << (bit % 8)
    return bytes(bad)


def test_garbage_datagrams_neither_crash_nor_stall_the_simulator(tmp_path: Path) -> None:
    mission = mission_with_port(tmp_path, 20260)
    port = 20261
    rng = np.random.default_rng(2)
    good = hilwire.ActuatorEncoder(1).encode(4000, [0.5] * 4, armed=True)
    sent = 0
    with Processes() as procs:
        sim = procs.start(simlink_argv("--mission", str(mission), "--vehicles", "1", "--duration", "6",
                                       "--start-timeout", "120", "--json", str(tmp_path / "run.json")))
        procs.start(responder_argv(mission, 1))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            deadline = time.monotonic() + 200
            # about 1000 datagrams per second until the run ends (bounded)
            while sim.poll() is None and sent < 50_000 and time.monotonic() < deadline:
                sock.sendto(_garbage(rng, good, sent), ("127.0.0.1", port))
                sent += 1
                if sent % 5 == 0:
                    time.sleep(0.005)
        finally:
            sock.close()
        rc, out, err = finish(sim, 240)
    assert rc == 0, err
    s = read_json(tmp_path / "run.json")
    assert s["sim_seconds"] == pytest.approx(6.0) and s["lost"] == ""
    assert sent > 100
    # every datagram that reached the simulator while it listened was dropped and counted: as garbage before the
    # responder's hello bound the port, as refused (another address than the responder's) after it
    assert 0 < s["garbage_datagrams"] + s["refused_datagrams"] <= sent
    assert s["refused_datagrams"] > 0


def _children_of(pid: int) -> list[int]:
    """Live child pids of ``pid`` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2:].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rfind(")") + 2:].split()[0] != "Z"


def _wait_for_children(pid: int, n: int, timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    kids: list[int] = []
    while time.monotonic() < deadline:
        kids = _children_of(pid)
        if len(kids) >= n:
            return kids
        time.sleep(0.1)
    raise AssertionError(f"expected {n} children of {pid}, found {kids}")


def test_a_dying_child_stops_the_demo_and_leaves_no_orphans(tmp_path: Path) -> None:
    mission = mission_with_port(tmp_path, 20270)
    with Processes() as procs:
        sim = procs.start(simlink_argv("--mission", str(mission), "--demo-hover", "--realtime", "--duration", "60",
                                       "--log", str(tmp_path / "log")))
        kids = _wait_for_children(sim.pid, 5, 60)
        time.sleep(1.0)
        os.kill(kids[2], signal.SIGKILL)
        rc, _, err = finish(sim, 30)
    assert rc == 4, err
    assert "exited with code -9" in err and "Traceback" not in err
    assert not any(_alive(k) for k in kids)
    assert (tmp_path / "log" / "summary.json").exists()


def test_sigterm_stops_the_demo_closes_the_log_and_leaves_no_orphans(tmp_path: Path) -> None:
    mission = mission_with_port(tmp_path, 20280)
    with Processes() as procs:
        sim = procs.start(simlink_argv("--mission", str(mission), "--demo-hover", "--realtime", "--duration", "60",
                                       "--log", str(tmp_path / "log")))
        kids = _wait_for_children(sim.pid, 5, 60)
        time.sleep(5.0)  # start-up (imports, numba cache) competes for the cores: let the world step a while
        sim.terminate()
        rc, _, err = finish(sim, 30)
    assert rc == 143, err
    assert "Traceback" not in err
    assert not any(_alive(k) for k in kids)
    gt = load_groundtruth(tmp_path / "log")
    assert len(gt.time_s) > 10


def test_ctrl_c_to_the_process_group_stops_everything_quietly(tmp_path: Path) -> None:
    mission = mission_with_port(tmp_path, 20290)
    with Processes() as procs:
        sim = procs.start(simlink_argv("--mission", str(mission), "--demo-hover", "--realtime", "--duration", "60",
                                       "--log", str(tmp_path / "log")), own_group=True)
        kids = _wait_for_children(sim.pid, 5, 60)
        time.sleep(1.0)  # children may still be importing: they must ignore the terminal's SIGINT anyway
        os.killpg(sim.pid, signal.SIGINT)
        rc, _, err = finish(sim, 30)
    assert rc == 130, err
    assert "Traceback" not in err and err.strip().endswith("simlink: interrupted")
    assert not any(_alive(k) for k in kids)
    assert (tmp_path / "log" / "summary.json").exists()
