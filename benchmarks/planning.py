"""Planning benchmark: one phase of one mission, fast or exact, one flat JSON object.

Usage::

    python benchmarks/planning.py --mission missions/case_study.toml --phase formation \\
        [--mode fast|exact] [--solver SCIP] [--time-limit 60] --json OUT

Prints a one-line summary; writes ``wall_s`` (build + solve), ``build_s``,
``solve_s``, ``certify_s``, ``cost``, ``lower_bound``, ``gap``,
``n_binaries``, ``certified``, ``min_obstacle_clearance_m``,
``min_pair_separation_m``, ``max_thrust_n``, ``max_tilt_rad``,
``max_body_rate_rad_s`` and the machine load. A planner error gives a JSON
object with ``certified = false`` and the ``error`` reason, and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ffcommon.errors import FormflightError  # noqa: E402
from ffcommon.mission import load_mission  # noqa: E402
from groundstation.planner import plan_phase  # noqa: E402
from groundstation.planner.errors import PlannerError, SolverTimeoutError  # noqa: E402


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def run(mission_path: str, phase: str, mode: str, solver: str | None, time_limit_s: float | None) -> dict:
    """Plan once and return the flat result record."""
    mission = load_mission(mission_path)
    record: dict = {"mission": mission.name, "phase": phase, "mode": mode,
                    "solver": solver or (mission.planner.solver if mode == "exact" else "Clarabel"),
                    "load_1min": os.getloadavg()[0], "cpus": os.cpu_count()}
    t0 = time.perf_counter()
    try:
        plan = plan_phase(mission, phase, mode=mode, solver=solver, time_limit_s=time_limit_s)
    except PlannerError as exc:
        record.update({"wall_s": time.perf_counter() - t0, "certified": False, "error": exc.reason,
                       "message": str(exc), "cost": None,
                       "gap": _finite(exc.best_gap) if isinstance(exc, SolverTimeoutError) else None})
        return record
    c = plan.certificate
    record.update({
        "wall_s": plan.wall_s, "build_s": plan.build_s, "solve_s": plan.solve_s, "certify_s": plan.certify_s,
        "cost": plan.cost, "lower_bound": _finite(plan.lower_bound), "gap": _finite(plan.gap),
        "status": plan.status, "solver": plan.solver, "n_binaries": plan.n_binaries,
        "n_continuous": plan.n_continuous, "n_vehicles": len(plan.trajectories),
        "certified": bool(c.passed), "min_obstacle_clearance_m": _finite(c.min_obstacle_clearance_m),
        "min_pair_separation_m": _finite(c.min_pair_separation_m), "min_pair_margin_m": _finite(c.min_pair_margin_m),
        "max_thrust_n": c.max_thrust_n, "min_thrust_n": c.min_thrust_n, "max_tilt_rad": c.max_tilt_rad,
        "max_body_rate_rad_s": c.max_body_rate_rad_s, "detail": plan.detail,
    })
    return record


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", required=True, help="mission TOML file")
    ap.add_argument("--phase", required=True, choices=("formation", "mission"))
    ap.add_argument("--mode", default="fast", choices=("fast", "exact"))
    ap.add_argument("--solver", default=None, help="MIQP solver for exact mode (cvxpy name, default from the mission)")
    ap.add_argument("--time-limit", type=float, default=None, help="solver wall-time limit (s)")
    ap.add_argument("--json", default=None, help="write the flat JSON record here")
    args = ap.parse_args(argv)
    try:
        rec = run(args.mission, args.phase, args.mode, args.solver, args.time_limit)
    except (FormflightError, ValueError) as exc:  # bad mission file, or a mission without that phase
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        Path(args.json).write_text(json.dumps(rec, indent=1) + "\n", encoding="utf-8")
    if "error" in rec:
        print(f"planning {rec['mission']} {args.phase} {args.mode}: FAILED ({rec['error']}) {rec['message']} "
              f"after {rec['wall_s']:.2f} s")
        return 2
    gap = "n/a" if rec["gap"] is None else f"{rec['gap']:.2%}"
    print(f"planning {rec['mission']} {args.phase} {args.mode}: wall {rec['wall_s']:.3f} s (build {rec['build_s']:.3f}, "
          f"solve {rec['solve_s']:.3f}), cost {rec['cost']:.6g}, gap {gap}, {rec['n_binaries']} binaries, "
          f"certified {rec['certified']}, clearance {rec['min_obstacle_clearance_m']}, "
          f"pair sep {rec['min_pair_separation_m']}, load {rec['load_1min']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
