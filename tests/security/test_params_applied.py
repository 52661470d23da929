"""INDI gains set over the signed MAVLink link reach the controller the agent flies; a retune does not step.

The agent class runs in this process with its GCS server on real UDP; a
:class:`groundstation.mavclient.VehicleLink` signs and sends PARAM_SET. Before
the fix the set was acknowledged and the controller kept its gains.
Ports: 16500-16599 (hil 16501.., gcs 16601.., zenoh 16701..).
"""

from __future__ import annotations

import select
import threading
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ffcommon.control_config import IndiGains
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.measurement import Measurement
from ffcommon.mission import Mission, load_mission
from ffcommon.quaternion import from_euler_zyx
from ffcommon.reference import ReferenceSample
from groundstation.errors import LinkError
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from groundstation.sitl import ensure_keys
from onboard.agent import Agent, AgentOptions
from onboard.controllers import make_controller
from onboard.errors import ParamError
from onboard.indi import IndiController
from onboard.params import indi_parameter_names, standard_parameters
from simlink.world import World
from tests.onboard._agent_sitl import mission_copy

BASE = 16500
ROOT = Path(__file__).resolve().parents[2]


def _hover(mission: Mission, time_s: float, position: tuple[float, float, float] = (0.0, 0.0, -4.0)) -> Measurement:
    w = mission.vehicle.hover_rotor_speed_rad_s
    return Measurement(time_s=time_s, accel_frd=np.array([0.0, 0.0, -GRAVITY_M_S2]), gyro_frd=np.zeros(3),
                       position_ned=np.array(position), velocity_ned=np.zeros(3),
                       quaternion=from_euler_zyx(0.0, 0.0, 0.0), rotor_speeds_rad_s=np.full(4, w))


@pytest.fixture()
def served_agent(tmp_path: Path) -> Iterator[tuple[Agent, VehicleLink, Mission]]:
    """The case study's leader as an :class:`Agent` (INDI, signed link, no zenoh), its GCS server polled by a
    thread, and a signed GCS link to it."""
    path = mission_copy(tmp_path, "case_study.toml", BASE)
    mission = load_mission(path)
    ensure_keys(mission)
    vid = mission.team.leader
    member = mission.team.member(vid)
    options = AgentOptions(sim_host="127.0.0.1", sim_port=member.hil_port, gcs_host="127.0.0.1",
                           gcs_port=member.gcs_port, signing=True, staging_dir=tmp_path / "stg", log_dir=None,
                           controller="indi", zenoh=False, zenoh_auth="mtls", startup_timeout_s=5.0,
                           sim_timeout_s=5.0)
    agent = Agent(mission, vid, options)
    stop = threading.Event()

    def serve() -> None:
        fd = agent.server.fileno()
        while not stop.is_set():
            select.select([fd], [], [], 0.02)
            agent.server.poll()

    try:
        assert agent.prepare() is not None
        server = threading.Thread(target=serve, name="test-gcs-server", daemon=True)
        server.start()
        with VehicleLink(vid, "127.0.0.1", member.gcs_port, key=gcs_signing_key(mission, vid),
                         request_timeout_s=0.5, retries=6) as link:
            link.wait_heartbeat(10.0)
            try:
                yield agent, link, mission
            finally:
                stop.set()
                server.join(5.0)
    finally:
        stop.set()
        agent.close()


@pytest.mark.slow
def test_param_set_of_an_indi_gain_over_the_signed_link_changes_the_flown_controller(
        served_agent: tuple[Agent, VehicleLink, Mission]) -> None:
    agent, link, mission = served_agent
    old = float(mission.controller.indi.k_x[0])
    assert link.get_param("IND_KX_X") == old
    assert link.set_param("IND_KX_X", 50.0) == 50.0
    assert link.set_param("IND_FILT_HZ", 20.0) == 20.0
    with pytest.raises(LinkError, match="outside"):
        link.set_param("IND_KX_X", 1.0e4)  # the old limits took this
    with pytest.raises(LinkError, match="outside"):
        link.set_param("IND_KXI_Z", 0.0)  # switching the attitude loop off
    link.close()  # the server thread stops with the fixture; from here this thread alone touches the agent
    agent.step(_hover(mission, mission.sim.control_period_s, (0.0, 0.0, 0.0)))  # applies between periods

    flown = agent.controller
    assert isinstance(flown, IndiController)
    np.testing.assert_array_equal(flown.gains.k_x, [50.0, old, float(mission.controller.indi.k_x[2])])
    assert flown.gains.filter_cutoff_hz == 20.0
    # its output for the same input differs from the mission's controller's, by the gain alone
    twin = make_controller(mission)
    same = make_controller(mission)
    same.retune(flown.gains)
    meas = _hover(mission, 1.0)
    ref = ReferenceSample.hover(1.0, np.array([0.002, 0.0, -4.0]))  # small: no rotor saturates
    outputs = []
    for c in (flown, twin, same):
        c.reset(meas)
        outputs.append(c.update(meas, ref))
    assert not np.allclose(outputs[0], outputs[1], rtol=0.0, atol=1e-6)
    np.testing.assert_array_equal(outputs[0], outputs[2])


def test_gain_limits_are_a_band_around_the_missions_gains_and_only_offered_with_indi() -> None:
    mission = load_mission(ROOT / "missions" / "case_study.toml")
    table = standard_parameters(mission, 1)
    kx = table.spec("IND_KX_X")
    assert (kx.minimum, kx.maximum) == (24.0, 54.0)  # 36 / 1.5, 36 * 1.5
    filt = table.spec("IND_FILT_HZ")
    assert (filt.minimum, filt.maximum) == (10.0, 100.0)  # 0.4 of 250 Hz
    with pytest.raises(ParamError, match="outside"):
        table.set("IND_KV_Y", 1.0e4)
    smc = standard_parameters(mission, 1, controller="smc")
    assert not any(name in smc for name in indi_parameter_names())
    table.make_read_only("IND_KX_X")
    with pytest.raises(ParamError, match="read-only"):
        table.set("IND_KX_X", 40.0)


def _hover_thrust(mission: Mission, gains_at: tuple[int, IndiGains] | None, steps: int) -> tuple[np.ndarray, float]:
    """Commanded thrust (N) per period of the case study's leader hovering on the simulator's World, with
    ``gains_at = (period, gains)`` retuned in; and the largest distance from the hover point (m)."""
    vid = mission.team.leader
    world = World(mission, (vid,), seed=mission.sim.seed)
    p0 = np.array([0.0, 0.0, -4.0])
    world.set_initial_state(vid, p0, 0.0, hover=True)
    controller = make_controller(mission)
    controller.reset(world.sensors(vid))
    thrust = np.empty(steps)
    worst_m = 0.0
    for k in range(steps):
        m = world.sensors(vid)
        if gains_at is not None and k == gains_at[0]:
            controller.retune(gains_at[1])
        u = controller.update(m, ReferenceSample.hover(m.time_s, p0))
        thrust[k] = controller.diagnostics.thrust_n
        world.step({vid: u}, {vid: True})
        worst_m = max(worst_m, float(np.linalg.norm(world.state_array()[0, 0:3] - p0)))
    assert controller.gains == (gains_at[1] if gains_at is not None else mission.controller.indi)
    return thrust, worst_m


def test_a_retune_in_hover_does_not_step_the_command() -> None:
    """Every gain 1.5× up and the cut-off 30 → 15 Hz while hovering (with the mission's noise and disturbances).

    Against the same seeded run without the retune, the commanded thrust of the switching period moves less
    than its period-to-period jitter: the gains scale errors near zero, and the filters' state is carried
    across the new cut-off (keeping the raw direct-form state would cut the filtered thrust and with it the
    command by about 4.8 N of the 7.3 N hover thrust).
    """
    mission = load_mission(ROOT / "missions" / "case_study.toml")
    g = mission.controller.indi
    up = replace(g, k_x=g.k_x * 1.5, k_v=g.k_v * 1.5, k_xi=g.k_xi * 1.5, k_omega=g.k_omega * 1.5,
                 filter_cutoff_hz=15.0)
    switch, steps = 250, 500
    plain, _ = _hover_thrust(mission, None, steps)
    tuned, worst_m = _hover_thrust(mission, (switch, up), steps)
    np.testing.assert_array_equal(tuned[:switch], plain[:switch])
    jitter = float(np.max(np.abs(np.diff(plain[switch - 100:switch]))))
    assert abs(tuned[switch] - plain[switch]) < 0.5 * jitter, (tuned[switch] - plain[switch], jitter)
    assert worst_m < 0.02, worst_m
