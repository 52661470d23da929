"""Cost of the simulator's physics per control period: ``World.step``, sensor reads, ground-truth logging.

Runs N vehicles of a mission in hover (open loop on the hover command, the
mission's disturbances on) in-process, without any network, and reports the
wall time per control period. This is the floor under the lockstep SITL's
speed (``benchmarks/sitl_speed.py`` adds the HIL wire and the processes).

    python benchmarks/world_speed.py --vehicles 5 --json out.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ffcommon.errors import FormflightError
from ffcommon.mission import load_mission
from simlink.groundtruth import GroundTruthLog
from simlink.world import World

DEFAULT_MISSION = Path(__file__).resolve().parents[1] / "missions" / "case_study.toml"


def run(mission_path: Path, vehicles: int, sim_seconds: float) -> dict[str, float | int | str]:
    """Time ``World.step`` alone, then with every vehicle's sensors and state read and the log recorded.

    Times are the median over blocks of 250 control periods (``*_best``: the fastest block).

    Returns
    -------
    dict
        One flat record (see the keys below); ``realtime_factor`` is for the full loop.
    """
    mission = load_mission(mission_path)
    ids = list(range(1, vehicles + 1))
    world = World(mission, ids)
    for k, v in enumerate(ids):
        world.set_initial_state(v, [-5.0 - 3.0 * (k // 10), 3.0 * (k % 10), -4.0], hover=True)
    world.step({}, {})  # compile / load the numba kernels outside the timing
    n = int(round(sim_seconds / world.control_period_s))

    block = 250  # timed in blocks; the median block is robust to other processes on the machine
    blocks = max(1, n // block)
    n = blocks * block
    step_blocks = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(block):
            world.step({}, {})
        step_blocks.append(time.perf_counter() - t0)

    full_blocks = []
    with tempfile.TemporaryDirectory() as tmp:
        log = GroundTruthLog(tmp, world, capacity=n + 16)
        for _ in range(blocks):
            t0 = time.perf_counter()
            for _ in range(block):
                for v in ids:
                    world.sensors(v)
                    world.state(v)
                world.step({}, {})
                log.record()
            full_blocks.append(time.perf_counter() - t0)
        log.close()
    step_only = float(np.median(step_blocks)) * blocks
    full = float(np.median(full_blocks)) * blocks

    period = world.control_period_s
    return {
        "benchmark": "world_speed",
        "mission": mission.name,
        "vehicles": vehicles,
        "control_period_s": period,
        "physics_step_s": world.physics_step_s,
        "sim_seconds": n * period,
        "steps": n,
        "step_us_per_period": step_only / n * 1e6,
        "step_us_per_vehicle": step_only / n / vehicles * 1e6,
        "full_us_per_period": full / n * 1e6,
        "full_us_per_vehicle": full / n / vehicles * 1e6,
        "step_us_per_vehicle_best": min(step_blocks) / block / vehicles * 1e6,
        "wall_seconds": float(sum(full_blocks)),
        "realtime_factor": n * period / full,
        "collisions": len(world.collisions),
    }


def main(argv: list[str] | None = None) -> int:
    """Command line: ``--vehicles N --seconds S --mission FILE --json OUT``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=5, help="number of vehicles (default 5)")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per measurement (default 20)")
    ap.add_argument("--mission", type=Path, default=DEFAULT_MISSION, help="mission file (default: the case study)")
    ap.add_argument("--json", type=Path, default=None, help="write the result as one flat JSON object here")
    args = ap.parse_args(argv)
    if args.vehicles < 1 or args.seconds <= 0:
        print("world_speed: --vehicles must be ≥ 1 and --seconds > 0", file=sys.stderr)
        return 2
    try:
        r = run(args.mission, args.vehicles, args.seconds)
    except FormflightError as exc:
        print(f"world_speed: {exc}", file=sys.stderr)
        return 2
    print(f"world_speed: {r['vehicles']} vehicles, {r['control_period_s'] * 1e3:.0f} ms period, "
          f"step {r['step_us_per_vehicle']:.1f} µs/vehicle, with sensors+state+log "
          f"{r['full_us_per_vehicle']:.1f} µs/vehicle, {r['realtime_factor']:.0f}x real time")
    if args.json is not None:
        args.json.write_text(json.dumps(r) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
