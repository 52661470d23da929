"""The GCS side of the multi-host test, run inside the GCS namespace (``ip netns exec <gcs> python -m ...``).

It flies the mission the way ``gcs run`` does (``groundstation.mission_control``:
upload by MAVLink FTP, the whole timeline scheduled in vehicle time before the
simulator starts, watch, hover, land) over the per-vehicle hosts of the
mission, and talks to the test on stdin/stdout so the test can inject a fault
at a given vehicle time:

- prints ``SCHEDULED`` and waits for a line (the test starts the simulator);
- with ``--fault``: once the leader's mission phase has run ``--fault-after``
  vehicle seconds, prints ``FAULT <vehicle time>`` and waits for a line;
  ``impair`` and ``flap`` then print ``HEAL <vehicle time>`` after ``--window``
  vehicle seconds; ``gcs`` sets FS_GCS_ACTION first, goes silent for FS_GCS_TIMEOUT + 2
  wall seconds, prints ``HEAL`` and reconnects; ``kill VID`` stops watching
  that vehicle;
- writes the flight times and what it saw to ``--out`` (JSON) and exits 0,
  or prints ``FAILED <why>`` and exits 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from ffcommon.mission import load_mission
from groundstation.mission_control import HOVER, IDLE, MISSION, PHASE_NAMES, MissionControl, MissionFailed
from groundstation.planfiles import read_plan


def _line(text: str) -> None:
    print(text, flush=True)


def _await_go() -> None:
    sys.stdin.readline()


def _fresh(mc: MissionControl, seconds: float = 0.5) -> None:
    """Read telemetry for ``seconds``: what queued up while we waited on the test is old."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        mc.pump()


def main(argv: list[str] | None = None) -> int:
    """Fly (see module docs); returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", required=True, type=Path)
    ap.add_argument("--plan", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--tlogs", type=Path, default=None)
    ap.add_argument("--fault", choices=("none", "impair", "cut", "flap", "gcs", "kill"), default="none")
    ap.add_argument("--fault-after", type=float, default=6.0, help="vehicle seconds into the mission phase")
    ap.add_argument("--window", type=float, default=1.0, help="impair: vehicle seconds of impairment")
    ap.add_argument("--kill", type=int, default=0, help="kill: the vehicle that is killed")
    ap.add_argument("--gcs-action", type=float, default=1.0, help="gcs: FS_GCS_ACTION to set (1 = hold)")
    args = ap.parse_args(argv)
    mission = load_mission(args.mission)
    files = read_plan(args.plan, mission)
    seen: dict = {"fault": args.fault}
    # a fresh checkout compiles every kernel on first start: minutes on a loaded 2-core machine
    mc = MissionControl.connect(mission, args.tlogs, lambda s: None, require_sensors=False, timeout_s=300.0)
    try:
        mc.upload(files)
        if args.fault == "gcs":
            for link in mc.links.values():
                seen.setdefault("fs_gcs_action_before", []).append(link.get_param("FS_GCS_ACTION"))
                link.set_param("FS_GCS_ACTION", args.gcs_action)
            seen["fs_gcs_timeout_s"] = mc.links[mission.team.leader].get_param("FS_GCS_TIMEOUT")
        mc.schedule(files, takeoff_time_s=1.0)
        _line("SCHEDULED")
        _await_go()
        leader = mission.team.leader
        if args.fault != "none":
            t_fault = mc.times.mission_start_s + args.fault_after
            mc._wait(lambda: mc.links[leader].telemetry.phase == MISSION and mc.vehicle_time_s() >= t_fault,
                     300, "fault time", mc._describe)
            seen["fault_vehicle_time_s"] = mc.vehicle_time_s()
            seen["fault_wall_time"] = time.time()
            _line(f"FAULT {seen['fault_vehicle_time_s']:.3f}")
            _await_go()
            if args.fault in ("impair", "flap"):
                _fresh(mc)
                t0, w0 = mc.vehicle_time_s(), time.monotonic()
                mc._wait(lambda: mc.vehicle_time_s() >= t0 + args.window, 600, "impairment", mc._describe)
                seen["impaired_vehicle_s"] = mc.vehicle_time_s() - t0
                seen["impaired_wall_s"] = time.monotonic() - w0
                _line(f"HEAL {mc.vehicle_time_s():.3f}")
                _await_go()
            elif args.fault == "gcs":
                # The links are down: nothing goes out or comes in. Outlast the agents' time-out, then heal.
                time.sleep(seen["fs_gcs_timeout_s"] + 2.0)
                t_back = time.monotonic()
                _line("HEAL")
                _await_go()
                mc._wait(lambda: all(l.telemetry.heartbeat_at_s > t_back for l in mc.links.values()), 60,
                         "reconnect", mc._describe)
                mc.pump(0.2)
                seen["phases_after_gcs_loss"] = {str(v): PHASE_NAMES.get(p, p) for v, p in mc.phases().items()}
                seen["all_hold"] = all(p == HOVER for p in mc.phases().values())
                mc.land()
                seen["landed"] = all(p == IDLE for p in mc.phases().values())
                args.out.write_text(json.dumps({"times": dataclasses.asdict(mc.times), **seen}), encoding="utf-8")
                _line("DONE")
                return 0
            elif args.fault == "kill":
                mc.links.pop(args.kill).close()
            _fresh(mc)
        mc.watch(600)
        if mission.mission_phase is not None:
            mc.hover(mission.mission_phase.hover_time_s)
        mc.land()
        args.out.write_text(json.dumps({"times": dataclasses.asdict(mc.times), **seen}), encoding="utf-8")
        _line("DONE")
        return 0
    except MissionFailed as exc:
        _line(f"FAILED {exc}")
        return 1
    finally:
        mc.close()


if __name__ == "__main__":
    sys.exit(main())
