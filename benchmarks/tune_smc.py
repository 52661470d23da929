"""Grid search that tuned the SMC baseline's defaults (so the comparison with INDI is fair).

Usage::

    python benchmarks/tune_smc.py --mission missions/roulette.toml --json OUT

Flies the roulette benchmark (same start, run-in, window, noise and
disturbances as ``benchmarks/tracking.py``) for every combination of the
surface pole λ (``(s + λ)³``: λ0 = λ³, λ1 = 3λ², λ2 = 3λ), the switching
gain η, the boundary layer φ, the feedback-snap bound and two inner-loop gain sets, and reports the
best e_p RMS. A candidate counts only if it is also stable (e_p RMS below
1 m) with another noise seed and with the sinusoidal disturbances switched
off, and keeps a hovering vehicle within 1 m under 1, 2 and 3 N steps, so
the pick is not a lucky run at the edge of stability (without the snap bound
λ = 8 flew the disturbed roulette but diverged in calm air). The grid here
is the last, refined one; earlier coarser grids (λ 5–10, η 10–60, φ 0.5–2,
snap bound 75–150 or none, the INDI inner gains as well as the third-party
ones the paper's sources quote) pointed to this corner, and those third-party inner gains always won. Writes one flat JSON object (the best candidate and its
figures) and prints a one-line summary.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from dataclasses import replace
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from benchmarks.inprocess import run_tracking, smc_factory, tracking_metrics  # noqa: E402
from ffcommon.errors import FormflightError  # noqa: E402
from ffcommon.mission import Disturbances, Mission, Sinusoid3, load_mission  # noqa: E402
from onboard.trajectories import RouletteReference, RunInReference  # noqa: E402

INNER_SETS: dict[str, tuple[list[float], list[float]]] = {
    "indi_inner": ([262.0, 262.0, 200.0], [25.0, 25.0, 30.0]),
    "ref_inner": ([175.0, 175.0, 82.0], [19.0, 19.5, 19.2]),
}
"""Inner-loop (K_ξ, K_Ω) candidates: the INDI defaults and the third-party values the paper's sources quote."""


def _score(mission: Mission, lam: float, eta: float, phi: float, snap: float, inner: str, seed: int | None,
           run_in: float, duration: float, calm: bool = False) -> dict[str, float]:
    kxi, kom = INNER_SETS[inner]
    if calm:
        zero = Sinusoid3(np.zeros(3), np.zeros(3), np.zeros(3))
        mission = replace(mission, disturbances=Disturbances(zero, zero))
    gains = replace(mission.controller.smc, surface=np.array([lam ** 3, 3 * lam ** 2, 3 * lam]),
                    switching_gain=np.full(3, eta), boundary_layer=phi, max_feedback_snap_m_s4=snap, k_xi=np.array(kxi), k_omega=np.array(kom))
    m = replace(mission, controller=replace(mission.controller, smc=gains))
    ref = RunInReference(RouletteReference.from_mission(m.reference), 0.0, run_in, duration)
    r = run_tracking(m, smc_factory(), ref, run_in + duration, seed=seed)
    return tracking_metrics(r.window(run_in))


def _survives_step(mission: Mission, lam: float, eta: float, phi: float, snap: float, inner: str) -> bool:
    """Whether the candidate keeps a hovering vehicle within 1 m under 1, 2 and 3 N steps (no divergence)."""
    from benchmarks.step_disturbance import step_response

    kxi, kom = INNER_SETS[inner]
    gains = replace(mission.controller.smc, surface=np.array([lam ** 3, 3 * lam ** 2, 3 * lam]),
                    switching_gain=np.full(3, eta), boundary_layer=phi, max_feedback_snap_m_s4=snap,
                    k_xi=np.array(kxi), k_omega=np.array(kom))
    m = replace(mission, controller=replace(mission.controller, smc=gains))
    return all(step_response(m, "smc", f, 0, False, duration_s=4.0)["peak_deviation_m"] < 1.0 for f in (1.0, 2.0, 3.0))


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    p = argparse.ArgumentParser(prog="benchmarks/tune_smc.py", description="grid search of the SMC gains")
    p.add_argument("--mission", required=True)
    p.add_argument("--json", required=True, metavar="OUT")
    p.add_argument("--run-in", type=float, default=4.0)
    p.add_argument("--duration", type=float, default=None)
    args = p.parse_args(argv)
    try:
        mission = load_mission(args.mission)
    except FormflightError as exc:
        print(f"tune_smc.py: {exc}", file=sys.stderr)
        return 2
    if mission.reference is None:
        print(f"tune_smc.py: {mission.path} has no [reference] table", file=sys.stderr)
        return 2
    duration = mission.sim.duration_s if args.duration is None else args.duration
    best: tuple[float, dict[str, object]] | None = None
    tried = 0
    for lam, eta, phi, snap, inner in itertools.product((8.0, 9.0, 10.0), (60.0, 120.0), (1.0, 2.0),
                                                         (100.0, 150.0), ("ref_inner",)):
        tried += 1
        m0 = _score(mission, lam, eta, phi, snap, inner, None, args.run_in, duration)
        if not m0["e_p_rms"] < 1.0:
            continue
        if best is not None and m0["e_p_rms"] >= best[0]:
            continue
        m1 = _score(mission, lam, eta, phi, snap, inner, mission.sim.seed + 1000, args.run_in, duration)
        if not m1["e_p_rms"] < 1.0:
            continue
        m2 = _score(mission, lam, eta, phi, snap, inner, None, args.run_in, duration, calm=True)
        if not m2["e_p_rms"] < 1.0:
            continue
        if not _survives_step(mission, lam, eta, phi, snap, inner):
            continue
        best = (m0["e_p_rms"], {"lambda": lam, "eta": eta, "phi": phi, "max_feedback_snap": snap, "inner": inner, **m0,
                                "e_p_rms_other_seed": m1["e_p_rms"], "e_p_rms_without_disturbances": m2["e_p_rms"]})
    if best is None:
        print("tune_smc.py: no stable candidate", file=sys.stderr)
        return 1
    out = {"benchmark": "tune_smc", "mission": mission.name, "candidates": tried, **best[1]}
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    b = best[1]
    print(f"tune_smc: best of {tried}: lambda {b['lambda']}, eta {b['eta']}, phi {b['phi']}, "
          f"snap bound {b['max_feedback_snap']}, {b['inner']}: "
          f"e_p RMS {b['e_p_rms']:.4f} m (other seed {b['e_p_rms_other_seed']:.4f} m, "
          f"calm {b['e_p_rms_without_disturbances']:.4f} m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
