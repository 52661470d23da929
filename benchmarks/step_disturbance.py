"""Disturbance rejection: a hovering vehicle under a 3 N step force (anchor: [14], 4 cm under a 3.7 N rope pull).

Usage::

    python benchmarks/step_disturbance.py --mission missions/roulette.toml [--controller {indi,smc}] \\
        [--force 3.0] [--axis {x,y,z}] [--with-sinusoids] --json OUT

The vehicle hovers at the mission reference's centre (or 4 m up) with the
mission's sensor noise; at t = 1 s a constant force of ``--force`` newtons
along ``--axis`` (NED) is switched on and held. The mission's sinusoidal
f_ext/μ_ext are switched off unless ``--with-sinusoids`` so the step is
seen alone. Reports the peak deviation from the hover point after the step
and the deviation 2 s after it, plus (horizontal steps) the peak a
time-optimal attitude manoeuvre would leave on a linearised model
(:func:`time_optimal_peak_estimate`), as one flat JSON object and a one-line
summary.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from benchmarks.inprocess import indi_factory, run_tracking, smc_factory  # noqa: E402
from ffcommon.errors import FormflightError  # noqa: E402
from ffcommon.mission import Disturbances, Mission, Sinusoid3, load_mission  # noqa: E402
from ffcommon.reference import ReferenceSample  # noqa: E402

STEP_TIME_S: float = 1.0
"""When the step force is switched on (s)."""


class HoverReference:
    """A constant hover reference (a minimal :class:`onboard.trajectories.ReferenceSource`)."""

    def __init__(self, position_ned: np.ndarray, duration_s: float) -> None:
        self._p = np.asarray(position_ned, dtype=float)
        self.start_time_s = 0.0
        self.end_time_s = float(duration_s)

    def sample(self, time_s: float) -> ReferenceSample:
        """The hover point, at rest."""
        return ReferenceSample.hover(time_s, self._p)


def time_optimal_peak_estimate(mission: Mission, force_n: float, horizon_s: float = 1.5, h: float = 0.004) -> float:
    """Smallest peak deviation any controller could reach against the step, on a linearised model (m).

    Pitch axis only: ``ẍ = F/m − g θ``, ``θ̈ = α``, ``α̇ = (α_c − α)/τ_m`` with
    ``|α_c| ≤ μ_max / J_y``, where μ_max is the pitch moment of front rotors at
    ω_max and rear rotors at ω_min (collective thrust free). Minimising
    ``max |x|`` subject to coming to rest is a linear programme (cvxpy). It
    is an estimate, not a proof: it linearises the tilt and keeps the
    thrust at hover.
    """
    import cvxpy as cp

    v = mission.vehicle
    arm = v.arm_length_m / np.sqrt(2.0)
    mu_max = 4.0 * arm * v.thrust_coefficient * 0.5 * (v.rotor_speed_max_rad_s ** 2 - v.rotor_speed_min_rad_s ** 2)
    alpha_max = mu_max / float(np.asarray(v.inertia_kg_m2)[1])
    d = force_n / v.mass_kg
    n = int(round(horizon_s / h))
    x, vel, th, om, al = (cp.Variable(n + 1) for _ in range(5))
    ac = cp.Variable(n)
    peak = cp.Variable()
    g = 9.80665
    tau = v.motor_time_constant_s
    cons = [x[0] == 0, vel[0] == 0, th[0] == 0, om[0] == 0, al[0] == 0, cp.abs(ac) <= alpha_max,
            x[1:] == x[:-1] + h * vel[:-1], vel[1:] == vel[:-1] + h * (d - g * th[:-1]),
            th[1:] == th[:-1] + h * om[:-1], om[1:] == om[:-1] + h * al[:-1],
            al[1:] == al[:-1] + h * (ac - al[:-1]) / tau, vel[n] == 0, om[n] == 0, cp.abs(x) <= peak]
    cp.Problem(cp.Minimize(peak), cons).solve()
    return float(peak.value)


def step_response(mission: Mission, controller: str, force_n: float, axis: int, with_sinusoids: bool,
                  duration_s: float = 4.0, seed: int | None = None) -> dict[str, float]:
    """Fly the step test in process; returns the figures of the JSON output."""
    if not with_sinusoids:
        zero = Sinusoid3(np.zeros(3), np.zeros(3), np.zeros(3))
        mission = replace(mission, disturbances=Disturbances(zero, zero))
    p0 = mission.reference.center_m if mission.reference is not None else np.array([0.0, 0.0, -4.0])
    force = np.zeros(3)
    force[axis] = force_n

    def wrench(t: float) -> tuple[np.ndarray, np.ndarray]:
        return (force if t >= STEP_TIME_S - 1e-9 else np.zeros(3)), np.zeros(3)

    factory = smc_factory() if controller == "smc" else indi_factory()
    r = run_tracking(mission, factory, HoverReference(p0, duration_s), STEP_TIME_S + duration_s, wrench=wrench,
                     seed=seed)
    after = r.window(STEP_TIME_S)
    before = r.window(0.0, STEP_TIME_S)
    e = after.position_error_m
    late = r.window(STEP_TIME_S + 2.0).position_error_m
    return {"peak_deviation_m": float(e.max()),
            "time_of_peak_s": float(after.time_s[int(np.argmax(e))] - STEP_TIME_S),
            "deviation_2s_after_m": float(late.max()),
            "deviation_before_step_m": float(before.position_error_m.max()),
            "controller_update_us": float(np.median(r.update_us))}


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    p = argparse.ArgumentParser(prog="benchmarks/step_disturbance.py", description="3 N step force in hover")
    p.add_argument("--mission", required=True)
    p.add_argument("--controller", choices=("indi", "smc"), default="indi")
    p.add_argument("--force", type=float, default=3.0, help="step force (N)")
    p.add_argument("--axis", choices=("x", "y", "z"), default="x")
    p.add_argument("--with-sinusoids", action="store_true", help="keep the mission's sinusoidal f_ext, μ_ext")
    p.add_argument("--json", required=True, metavar="OUT")
    args = p.parse_args(argv)
    try:
        mission = load_mission(args.mission)
    except FormflightError as exc:
        print(f"step_disturbance.py: {exc}", file=sys.stderr)
        return 2
    axis = "xyz".index(args.axis)
    res = step_response(mission, args.controller, args.force, axis, args.with_sinusoids)
    if axis < 2:
        res["linearised_time_optimal_peak_m"] = time_optimal_peak_estimate(mission, args.force)
    out = {"benchmark": "step_disturbance", "mission": mission.name, "controller": args.controller,
           "force_n": args.force, "axis": args.axis, "with_sinusoids": args.with_sinusoids, **res}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(f"step_disturbance {args.controller}: {args.force} N along {args.axis}: peak deviation "
          f"{res['peak_deviation_m'] * 100:.2f} cm at +{res['time_of_peak_s']:.2f} s, "
          f"{res['deviation_2s_after_m'] * 100:.2f} cm 2 s later"
          + (f" (time-optimal estimate {res['linearised_time_optimal_peak_m'] * 100:.1f} cm)"
             if "linearised_time_optimal_peak_m" in res else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
