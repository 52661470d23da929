"""Staging attacks against a real agent process over signed MAVLink and MAVLink FTP (issue "Hardening").

* defect 7: a start flies the file whose CRC it named, whatever is uploaded before its time;
* defect 8: a scheduled take-off gets the same altitude range as NAV_TAKEOFF, and a plausible time;
* defect 9: valid-CRC files beyond the vehicle's limits, or starting away from it, are refused;
* defect 12: a file stages only from its own phase's path; the FTP folder has a quota;
* defect 15 (over the wire): reserved header bytes and sub-millisecond segments are refused.

One agent (the roulette mission's vehicle) serves every test of this file; its vehicle time stands at 0
until the last test starts the simulator. Ports 16000-16249.
"""

from __future__ import annotations

import errno
import math
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from benchmarks.tracking_sitl import hermite_polynomial
from ffcommon import gcslink, trajfile
from ffcommon.mavftp import FtpErrorCode, Opcode
from ffcommon.mission import load_mission
from ffcommon.polynomial import PiecewisePolynomial
from groundstation.cli import plan_mission
from groundstation.errors import CommandRejected
from onboard.ftp_server import MAX_ENTRIES, MAX_FILE_BYTES, MAX_TOTAL_BYTES
from onboard.phases import Phase, PhaseMachine, rest_to_rest
from onboard.plan_check import check_plan, plan_limits
from onboard.trajectories import RouletteReference, RunInReference
from tests.security._traj_support import VEHICLE, SingleAgent, move_file, patched

BASE = 16000
HOVER = (0.0, 0.0, -4.0)
"""Where the roulette vehicle hovers after its take-off (NED, m)."""
TAKEOFF_S = 1.0
FORMATION_S = 7.0
"""Take-off at 1 s, 4 s climb: the earliest formation start the phase machine accepts is 5 s."""
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def agent(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SingleAgent]:
    a = SingleAgent(tmp_path_factory.mktemp("staging"), BASE)
    try:
        yield a
    finally:
        a.close()


def _wiggle(mission_name: str) -> bytes:
    """A 20th-order Bernstein curve with four 0.5 m wiggles in 2 s around the hover point (CRC valid)."""
    s = np.linspace(0.0, 1.0, 400)
    basis = np.stack([math.comb(20, i) * s ** i * (1 - s) ** (20 - i) for i in range(21)], axis=1)
    b, *_ = np.linalg.lstsq(basis, 0.5 * np.sin(8 * np.pi * s), rcond=None)
    coeffs = np.zeros((1, 4, 21))
    coeffs[0, 0], coeffs[0, 2] = b, HOVER[2]
    poly = PiecewisePolynomial(0.0, np.array([2.0]), coeffs, "bernstein")
    return trajfile.encode(trajfile.TrajectoryFile(VEHICLE, "formation", mission_name, poly, np.zeros(4)))


def _attack(kind: str, agent: SingleAgent) -> bytes:
    m = agent.mission
    good = move_file(m, HOVER, (3.0, 0.0, -4.0), 4.0)
    if kind == "reserved 13":
        return patched(good, 13, "<B", 1)
    if kind == "reserved 20":
        return patched(good, 20, "<I", 7)
    if kind == "1e-300 s segment":
        return patched(good, trajfile.HEADER_SIZE, "<d", 1e-300)
    if kind == "1e5 m/s":
        return move_file(m, HOVER, (50.0, 0.0, -4.0), 1e-3)
    if kind == "1000 km away":
        return move_file(m, (1e6, 0.0, -4.0), (1e6, 3.0, -4.0), 4.0)
    return _wiggle(m.name)


def _start_distance(text: str) -> float:
    """The distance of a "trajectory starts D m from the vehicle" refusal (m)."""
    found = re.search(r"trajectory starts (\d+\.\d+) m from the vehicle", text)
    assert found is not None, text
    return float(found.group(1))


@pytest.mark.slow
def test_scheduled_takeoff_altitude_and_time_are_checked(agent: SingleAgent) -> None:
    link = agent.link
    for alt in (1e6, 0.3, 51.0):  # what the adversarial pass got accepted
        with pytest.raises(CommandRejected) as exc:
            link.schedule_takeoff(TAKEOFF_S, alt)
        assert exc.value.result == mavlink.MAV_RESULT_DENIED
        assert "outside [0.5, 50] m (MIS_TAKEOFF_ALT)" in exc.value.text, exc.value.text
        with pytest.raises(CommandRejected) as exc:
            link.takeoff(alt)  # NAV_TAKEOFF: the same check, before "not armed"
        assert "outside [0.5, 50] m (MIS_TAKEOFF_ALT)" in exc.value.text
    with pytest.raises(CommandRejected) as exc:
        link.schedule_takeoff(2e6, 4.0)  # 23 days ahead
    assert "more than 3600 s ahead" in exc.value.text
    assert link.schedule_takeoff(TAKEOFF_S, math.nan).result == mavlink.MAV_RESULT_ACCEPTED  # NaN: MIS_TAKEOFF_ALT
    assert link.schedule_takeoff(TAKEOFF_S, 4.0).result == mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.slow
@pytest.mark.parametrize("kind, words", [
    ("reserved 13", "reserved header bytes 13..15 (010000)"), ("reserved 20", "and 20..23 (00000007)"),
    ("1e-300 s segment", "segment 0 lasts 1e-300 s"),
    ("1e5 m/s", "speed up to"), ("1000 km away", "x reaches"), ("20th-order wiggle", "limit 32.38 m/s²"),
])
def test_valid_crc_files_beyond_the_limits_are_refused(agent: SingleAgent, kind: str, words: str) -> None:
    data = _attack(kind, agent)
    text = agent.upload_refused(data, gcslink.trajectory_path("formation"))
    assert words in text and "previous plan kept" in text, text
    agent.link.schedule_takeoff(TAKEOFF_S, 4.0)  # so that a start would be accepted if the file were staged
    with pytest.raises(CommandRejected) as exc:
        agent.link.start_trajectory("formation", FORMATION_S, gcslink.plan_crc(data))
    assert exc.value.reason_code == gcslink.UploadReason.CORRUPT and words in exc.value.text


@pytest.mark.slow
def test_a_file_stages_only_from_its_own_phase_path(agent: SingleAgent) -> None:
    m, link = agent.mission, agent.link
    link.schedule_takeoff(TAKEOFF_S, 4.0)
    mission_file = move_file(m, (3.0, 0.0, -4.0), (6.0, 0.0, -4.0), 4.0, "mission")
    text = agent.upload_refused(mission_file, gcslink.trajectory_path("formation"))
    assert "file is for the mission phase, expected formation" in text
    with pytest.raises(CommandRejected) as exc:
        link.start_trajectory("mission", FORMATION_S + 4.0, gcslink.plan_crc(mission_file))
    assert exc.value.reason_code == gcslink.UploadReason.NONE_STAGED
    elsewhere = move_file(m, HOVER, (0.0, 2.0, -4.0), 4.0)
    text = agent.upload_refused(elsewhere, "/traj/spare.fftj")
    assert "staged from /traj/formation.fftj or /traj/mission.fftj only" in text
    with pytest.raises(CommandRejected):
        link.start_trajectory("formation", FORMATION_S, gcslink.plan_crc(elsewhere))


@pytest.mark.slow
def test_the_ftp_folder_has_a_quota_of_bytes_and_entries(agent: SingleAgent) -> None:
    link = agent.link
    enospc = bytes([FtpErrorCode.FAIL_ERRNO, errno.ENOSPC])
    assert link._ftp_path_op(Opcode.CREATE_DIRECTORY, "/q").opcode == Opcode.ACK  # noqa: SLF001
    big = []
    refused = None
    for k in range(MAX_TOTAL_BYTES // MAX_FILE_BYTES + 2):  # sparse 4 MiB files: fast to make, count in full
        path = f"/q/big{k}.bin"
        opened = link._ftp_path_op(Opcode.CREATE_FILE, path)  # noqa: SLF001
        link._ftp_request(Opcode.TERMINATE_SESSION, session=opened.session)  # noqa: SLF001
        big.append(path)
        refused = link._ftp_path_op(Opcode.TRUNCATE_FILE, path, offset=MAX_FILE_BYTES)  # noqa: SLF001
        if refused.opcode == Opcode.NAK:
            break
    assert refused.opcode == Opcode.NAK and refused.data == enospc
    assert len(big) - 1 <= MAX_TOTAL_BYTES // MAX_FILE_BYTES  # the files that fitted: at most 16 MiB
    # a write that would grow the (still empty) last file by 4 MiB, within the per-file cap, is refused too
    opened = link._ftp_path_op(Opcode.OPEN_FILE_WO, big[-1])  # noqa: SLF001
    reply = link._ftp_request(Opcode.WRITE_FILE, session=opened.session,  # noqa: SLF001
                              offset=MAX_FILE_BYTES - 200, data=bytes(200))
    assert reply.opcode == Opcode.NAK and reply.data == enospc
    link._ftp_request(Opcode.TERMINATE_SESSION, session=opened.session)  # noqa: SLF001
    for path in big:
        assert link._ftp_path_op(Opcode.REMOVE_FILE, path).opcode == Opcode.ACK  # noqa: SLF001
    made = []
    for k in range(MAX_ENTRIES + 1):
        reply = link._ftp_path_op(Opcode.CREATE_DIRECTORY, f"/q/d{k}")  # noqa: SLF001
        if reply.opcode == Opcode.NAK:
            assert reply.data == enospc
            break
        made.append(f"/q/d{k}")
    assert 0 < len(made) < MAX_ENTRIES
    assert sum(1 for _ in link.list_directory("/q")) == len(made)
    for path in made:
        link._ftp_path_op(Opcode.REMOVE_DIRECTORY, path)  # noqa: SLF001
    link._ftp_path_op(Opcode.REMOVE_DIRECTORY, "/q")  # noqa: SLF001
    # the quota is free again: a trajectory upload still works
    link.upload_trajectory(move_file(agent.mission, HOVER, (1.0, 0.0, -4.0), 4.0), "formation")


@pytest.mark.slow
def test_a_start_flies_the_file_it_named_and_files_must_start_at_the_vehicle(agent: SingleAgent) -> None:
    m, link = agent.mission, agent.link
    link.schedule_takeoff(TAKEOFF_S, 4.0)
    north = move_file(m, HOVER, (3.0, 0.0, -4.0), 4.0)
    east = move_file(m, HOVER, (0.0, 3.0, -4.0), 4.0)
    link.upload_trajectory(north, "formation")
    assert link.start_trajectory("formation", FORMATION_S, gcslink.plan_crc(north)).result == 0
    t0 = link._clock()  # noqa: SLF001
    link.upload_trajectory(east, "formation")  # before the start time: staged for a later start, not this one
    agent.pump_until(lambda: any(f"crc {gcslink.plan_crc(east):08x}" in t for t in agent.texts_since(t0)), 5.0)
    agent.fly(40.0)
    agent.pump_until(lambda: link.telemetry.time_boot_s > FORMATION_S + 5.5, 120.0)
    assert link.telemetry.phase == Phase.FORMATION
    np.testing.assert_allclose(link.telemetry.position_m, [3.0, 0.0, -4.0], atol=0.15)  # north's end, not east's
    # in the air: a file must start within 1 m of the vehicle, at staging and at the start
    text = agent.upload_refused(move_file(m, (10.0, 0.0, -4.0), (12.0, 0.0, -4.0), 4.0),
                                gcslink.trajectory_path("formation"))
    assert _start_distance(text) == pytest.approx(7.0, abs=0.2) and "(at most 1 m)" in text, text
    with pytest.raises(CommandRejected) as exc:
        link.start_trajectory("formation", link.vehicle_time_s() + 2.0, gcslink.plan_crc(east))
    assert _start_distance(exc.value.text) == pytest.approx(3.0, abs=0.2), exc.value.text


def test_a_pending_start_keeps_its_file_in_the_phase_machine() -> None:
    m = PhaseMachine(1, True, np.zeros(4), climb_time_s=1.0)
    m.arm(0.0)
    m.takeoff(0.0, np.zeros(3), 0.0, 4.0)
    m.tick(1.1, np.array(HOVER), gcs_alive=True, observer_ok=True)
    a = trajfile.TrajectoryFile(1, "formation", "t", rest_to_rest(0.0, 2.0, np.array(HOVER), np.array([3.0, 0, -4]),
                                                                  0.0, 0.0), np.zeros(4))
    b = trajfile.TrajectoryFile(1, "formation", "t", rest_to_rest(0.0, 2.0, np.array(HOVER), np.array([0, 3.0, -4]),
                                                                  0.0, 0.0), np.zeros(4))
    assert m.stage(a).accepted and m.start("formation", 2.0, 1.1).accepted
    assert m.stage(b).accepted and m.staged("formation") is b
    m.tick(2.0, np.array(HOVER), gcs_alive=True, observer_ok=True)
    np.testing.assert_allclose(m.reference(4.5).position[0], [3.0, 0.0, -4.0], atol=1e-9)


@pytest.mark.slow
def test_the_onboard_limits_accept_the_shipped_plans_and_refuse_the_attacks() -> None:
    """The case study's plan (planned once here) and the tracking benchmark's roulette file pass, each in
    milliseconds; the attack files fail with proven figures far past the limits."""
    case = load_mission(ROOT / "missions" / "case_study.toml")
    files = plan_mission(case, "all", None, say=lambda s: None)
    limits = plan_limits(case)
    for data in (*files.formation.values(), *files.mission.values()):
        verdict = check_plan(trajfile.decode(data).polynomial, limits)
        assert verdict.passed, verdict.problem
        assert verdict.check_s < 0.05
        assert verdict.max_thrust_accel_m_s2 < 0.4 * limits.max_thrust_accel_m_s2
    roulette = load_mission(ROOT / "missions" / "roulette.toml")
    reference = RunInReference(RouletteReference.from_mission(roulette.reference), 0.0, 3.0, 22.44)
    verdict = check_plan(hermite_polynomial(reference, 0.0, reference.end_time_s), plan_limits(roulette))
    assert verdict.passed, verdict.problem
    assert 40.0 < verdict.max_jerk_m_s3 < 50.0  # the roulette's ≈ 41 m/s³, within 10 % of a proven bound
    wiggle = check_plan(trajfile.decode(_wiggle("t")).polynomial, plan_limits(roulette))
    assert not wiggle.passed and wiggle.max_thrust_accel_m_s2 > 79.0  # ≥ 0.5 (4π)² m/s², the true peak
