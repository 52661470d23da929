"""SITL speed: lockstep real-time factor of ``simlink`` with one hover-responder process per vehicle.

::

    python benchmarks/sitl_speed.py --vehicles N [--duration S] [--json OUT]

Runs ``simlink --demo-hover`` as a subprocess (the simulator process plus N
responder processes talking MAVLink HIL over loopback UDP, in lockstep) and
reports simulated seconds per wall second, measured from the first control
period to the last (start-up excluded), with where the wall time of a step
goes (encode + send, waiting for the answers, world step) and the CPU time
per step of the simulator and of each responder. Up to five vehicles fly the case
study's team; more vehicles fly a generated mission with the same vehicle
and obstacles and a 3 m grid of start points. The machine's load average
is recorded next to the result: on a shared machine it decides the number.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASE_STUDY = ROOT / "missions" / "case_study.toml"


def team_mission_text(n: int, base_text: str | None = None) -> str:
    """The case study with its team replaced by ``n`` vehicles on a 3 m grid west of the obstacles.

    Formation offsets follow the grid (so formation points stay apart and clear of the
    obstacles); the communication graph is leader → 2 and a chain 2–3–…–n.
    """
    text = base_text if base_text is not None else CASE_STUDY.read_text(encoding="utf-8")
    text, removed = re.subn(r"^\[\[team\.vehicle\]\]\n(?:(?!\[).*\n)*", "", text, flags=re.MULTILINE)
    if not removed:
        raise ValueError("no [[team.vehicle]] table in the base mission")
    grid = [(-3.0 * (k // 5) + 0.0, 3.0 * (k % 5 - 2)) for k in range(n)]
    lead = grid[0]
    blocks = [f"[[team.vehicle]]\nid = {k + 1}\ninitial_position_m = [{x}, {y}, 0.0]\n"
              f"formation_offset_m = [{x - lead[0]}, {y - lead[1]}, 0.0]\n" for k, (x, y) in enumerate(grid)]
    text, ok = re.subn(r"^(zenoh_base_port = .*\n)", lambda m: m.group(1) + "\n" + "\n".join(blocks), text,
                       count=1, flags=re.MULTILINE)
    if not ok:
        raise ValueError("no zenoh_base_port line in the base mission's [team]")
    edges = [[1, 2]] + [[i, i + 1] for i in range(2, n)]
    text, ok = re.subn(r"^edges = .*$", f"edges = {edges}", text, count=1, flags=re.MULTILINE)
    if not ok:
        raise ValueError("no graph.edges line in the base mission")
    return text


def run(vehicles: int, duration_s: float, base_port: int, workdir: Path) -> dict:
    """One benchmark run; returns the flat result."""
    if vehicles <= 5:
        mission = CASE_STUDY
        subset = ["--vehicles", ",".join(str(v) for v in range(1, vehicles + 1))]
    else:
        mission = workdir / f"team{vehicles}.toml"
        mission.write_text(team_mission_text(vehicles), encoding="utf-8")
        subset = []
    out = workdir / "run.json"
    load_before = os.getloadavg()[0]
    argv = [sys.executable, "-m", "simlink.cli", "--mission", str(mission), "--demo-hover", "--duration",
            str(duration_s), "--hil-base-port", str(base_port), "--start-timeout", "600", "--quiet", "--json",
            str(out), *subset]
    t0 = time.monotonic()
    p = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=3600)
    if p.returncode != 0:
        raise RuntimeError(f"simlink exited with code {p.returncode}: {p.stderr.strip()}")
    s = json.loads(out.read_text(encoding="utf-8"))
    return {
        "benchmark": "sitl_speed",
        "vehicles": vehicles,
        "mode": s["mode"],
        "control_period_s": s["control_period_s"],
        "sim_seconds": s["sim_seconds"],
        "wall_seconds": s["wall_seconds"],
        "realtime_factor": s["realtime_factor"],
        "sim_cpu_us_per_step": s["sim_cpu_us_per_step"],
        "responder_cpu_us_per_step": s.get("responder_cpu_us_per_step"),
        "send_us_per_step": s["send_us_per_step"],
        "wait_us_per_step": s["wait_us_per_step"],
        "world_us_per_step": s["world_us_per_step"],
        "start_wall_seconds": s["start_wall_seconds"],
        "total_wall_seconds": time.monotonic() - t0,
        "hover_error_max_m": s.get("hover_error_max_m"),
        "hover_error_rms_m": s.get("hover_error_rms_m"),
        "lost": s["lost"],
        "cpus": os.cpu_count(),
        "load_avg_1min_before": load_before,
        "load_avg_1min_after": os.getloadavg()[0],
        "mission": str(mission.relative_to(ROOT)) if mission.is_relative_to(ROOT) else mission.name,
    }


def main(argv: list[str] | None = None) -> int:
    """Command line; see the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=5, help="number of vehicles (1..250)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    ap.add_argument("--base-port", type=int, default=20800, help="vehicle i uses UDP port BASE + i")
    ap.add_argument("--json", type=Path, help="write the result as one flat JSON object")
    args = ap.parse_args(argv)
    if not 1 <= args.vehicles <= 250:
        print(f"sitl_speed: --vehicles must be 1..250, got {args.vehicles}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="sitl_speed_") as tmp:
        try:
            r = run(args.vehicles, args.duration, args.base_port, Path(tmp))
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            print(f"sitl_speed: {exc}", file=sys.stderr)
            return 1
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r, indent=1) + "\n", encoding="utf-8")
    print(f"sitl_speed: {r['vehicles']} vehicle(s), {r['mode']} at {1.0 / r['control_period_s']:.0f} Hz: "
          f"{r['sim_seconds']:.1f} sim s in {r['wall_seconds']:.2f} wall s = {r['realtime_factor']:.1f}x real time "
          f"(CPU per step: simulator {r['sim_cpu_us_per_step']:.0f} µs, each responder "
          f"{r['responder_cpu_us_per_step'] or float('nan'):.0f} µs; load {r['load_avg_1min_before']:.2f} on "
          f"{r['cpus']} cores, hover error max {r['hover_error_max_m'] or float('nan'):.3f} m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
