"""MAVSDK, an independent MAVLink implementation, discovers the simulated vehicles.

The simulator copies every vehicle's HEARTBEAT (1 Hz wall clock, also
while it waits for its agents) and a 10 Hz HIL_STATE_QUATERNION to each
``--monitor HOST:PORT``; MAVSDK listens there with ``udpin``. Ports 20500-20599.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from mavsdk import Autopilot, ComponentType, Configuration, ConnectionResult, Mavsdk, Vehicle

from tests.simlink._sitl import Processes, finish, mission_with_port, simlink_argv

pytestmark = pytest.mark.slow


def test_mavsdk_discovers_every_simulated_vehicle(tmp_path: Path) -> None:
    mission = mission_with_port(tmp_path, 20500)
    monitor_port = 20590
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert sdk.add_any_connection(f"udpin://127.0.0.1:{monitor_port}") == ConnectionResult.SUCCESS
        with Processes() as procs:
            # no agents: the simulator waits for hellos (and times out, exit 3) while it heartbeats
            sim = procs.start(simlink_argv("--mission", str(mission), "--monitor", f"127.0.0.1:{monitor_port}",
                                           "--start-timeout", "30"))
            found: dict[int, object] = {}
            deadline = time.monotonic() + 40
            while len(found) < 5 and time.monotonic() < deadline and sim.poll() is None:
                for system in sdk.get_systems():
                    if system.is_connected():
                        found[system.get_system_id()] = system
                time.sleep(0.2)
            assert sorted(found) == [1, 2, 3, 4, 5]
            for system in found.values():
                assert system.has_autopilot()
                assert system.vehicle_type() == Vehicle.MULTICOPTER
                assert system.autopilot_type() == Autopilot.GENERIC
            sim.terminate()
            rc, _, err = finish(sim, 30)
            assert "Traceback" not in err
    finally:
        sdk.destroy()
