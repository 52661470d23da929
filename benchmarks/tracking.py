"""Tracking benchmark (paper Table I): one vehicle on the roulette under sinusoidal f_ext and μ_ext.

Usage::

    python benchmarks/tracking.py --mission missions/roulette.toml --controller {indi,smc} \\
        [--no-feedforward] [--via {inprocess,sitl}] --json OUT [--plot PNG]

The vehicle starts hovering at the curve's first point and enters the curve
through a C⁴ time warp of ``--run-in`` seconds (:class:`onboard.trajectories.RunInReference`);
the Table I figures are taken over the ``--duration`` seconds that follow
(default: the mission's ``sim.duration_s``, 30 s for the roulette, which is
also the window the paper's ISE values imply). Writes one flat JSON object
and prints a one-line summary. ``--plot`` flies INDI and SMC both and draws
the paper's Fig. 4 (trajectory and error norm).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from benchmarks.inprocess import (TrackingResult, indi_factory, run_tracking, smc_factory,  # noqa: E402
                                  tracking_metrics)
from ffcommon.errors import FormflightError  # noqa: E402
from ffcommon.mission import Mission, load_mission  # noqa: E402
from onboard.trajectories import RouletteReference, RunInReference  # noqa: E402

EXIT_USAGE = 2
"""Exit status for user errors (bad mission, unavailable path)."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="benchmarks/tracking.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--mission", required=True, help="mission file with a [reference] table (roulette)")
    p.add_argument("--controller", choices=("indi", "smc"), default="indi")
    p.add_argument("--no-feedforward", action="store_true", help="INDI without jerk/snap feed-forward (ablation)")
    p.add_argument("--via", choices=("inprocess", "sitl"), default="inprocess")
    p.add_argument("--json", required=True, metavar="OUT", help="write the flat JSON result here")
    p.add_argument("--plot", metavar="PNG", help="draw Fig. 4 (INDI vs SMC) here")
    p.add_argument("--run-in", type=float, default=4.0, metavar="S", help="time-warp run-in from hover (s)")
    p.add_argument("--start", choices=("hover", "on-trajectory"), default="hover",
                   help="hover at the first point + run-in (default), or placed on the curve at t = 0 "
                        "(flat attitude and rates, no run-in)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="measured window after the run-in (s); default sim.duration_s")
    p.add_argument("--seed", type=int, default=None, help="sensor-noise seed (default: the mission's)")
    p.add_argument("--base-port", type=int, default=31000, metavar="PORT",
                   help="--via sitl: HIL port base (GCS +100, zenoh +200)")
    return p


def _reference(mission: Mission, run_in_s: float, duration_s: float) -> RunInReference:
    if mission.reference is None:
        raise FormflightError(f"{mission.path}: the mission has no [reference] table to track")
    base = RouletteReference.from_mission(mission.reference)
    return RunInReference(base, 0.0, run_in_s, duration_s)


def fly(mission: Mission, controller: str, feedforward: bool, run_in_s: float, duration_s: float,
        seed: int | None, on_trajectory: bool = False) -> TrackingResult:
    """Run one closed loop in process: hover start, run-in, then ``duration_s`` on the curve; or, with
    ``on_trajectory``, ``duration_s`` on the curve from a start on it (``run_in_s`` is then ignored)."""
    factory = smc_factory() if controller == "smc" else indi_factory(feedforward=feedforward)
    if on_trajectory:
        if mission.reference is None:
            raise FormflightError(f"{mission.path}: the mission has no [reference] table to track")
        return run_tracking(mission, factory, RouletteReference.from_mission(mission.reference), duration_s,
                            start="on_trajectory", seed=seed)
    ref = _reference(mission, run_in_s, duration_s)
    return run_tracking(mission, factory, ref, run_in_s + duration_s, start="hover", seed=seed)


def plot_fig4(results: dict[str, TrackingResult], t_from: float, path: str, mission: Mission,
              reference: RunInReference | RouletteReference) -> None:
    """The paper's Fig. 4: reference and flown paths (x–y), ‖e_p‖ over time, and what drives the error
    (reference jerk, external force)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1, ax2) = plt.subplots(3, 1, figsize=(8, 11), gridspec_kw={"height_ratios": [3, 2, 1]})
    first = next(iter(results.values()))
    ax0.plot(first.reference_position_ned[:, 1], first.reference_position_ned[:, 0], "k--", lw=1.2,
             label="reference")
    colours = {"INDI": "tab:blue", "SMC": "tab:red", "INDI, no feed-forward": "tab:green"}
    for name, r in results.items():
        ax0.plot(r.position_ned[:, 1], r.position_ned[:, 0], color=colours.get(name), lw=0.9, label=name)
        w = r.window(t_from)
        ax1.plot(w.time_s - t_from, w.position_error_m, color=colours.get(name), lw=0.9,
                 label=f"{name} (RMS {np.sqrt(np.mean(w.position_error_m ** 2)):.3f} m)")
    ax0.set_xlabel("y east (m)")
    ax0.set_ylabel("x north (m)")
    ax0.set_aspect("equal")
    ax0.legend(loc="best")
    ax0.set_title("Roulette tracking with sinusoidal f_ext, μ_ext and sensor noise")
    ax1.set_ylabel("‖e_p‖ (m)")
    ax1.set_yscale("log")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(loc="best")
    w = first.window(t_from)
    jerk = np.array([np.linalg.norm(reference.sample(t).position[3]) for t in w.time_s])
    f = np.array([np.linalg.norm(mission.disturbances.force.value(t)) for t in w.time_s])
    ax2.plot(w.time_s - t_from, jerk, color="k", lw=0.9, label="‖j_ref‖ (m/s³)")
    ax2.set_ylabel("‖j_ref‖ (m/s³)")
    ax2.set_xlabel("time after run-in (s)")
    ax2.grid(True, alpha=0.3)
    ax3 = ax2.twinx()
    ax3.plot(w.time_s - t_from, f, color="tab:orange", lw=0.9, label="‖f_ext‖ (N)")
    ax3.set_ylabel("‖f_ext‖ (N)", color="tab:orange")
    ax2.legend(loc="upper left")
    ax3.legend(loc="upper right")
    ax1.sharex(ax2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        mission = load_mission(args.mission)
        if args.no_feedforward and args.controller != "indi":
            print("tracking.py: --no-feedforward is the INDI ablation; it does not apply to --controller smc",
                  file=sys.stderr)
            return EXIT_USAGE
        if not args.run_in > 0.0:
            print(f"tracking.py: --run-in must be > 0 s, got {args.run_in}", file=sys.stderr)
            return EXIT_USAGE
        duration = mission.sim.duration_s if args.duration is None else args.duration
        if not duration > 0.0:
            print(f"tracking.py: --duration must be > 0 s, got {duration}", file=sys.stderr)
            return EXIT_USAGE
        on_traj = args.start == "on-trajectory"
        t_from = 0.0 if on_traj else args.run_in
        if args.via == "sitl" and on_traj:
            print("tracking.py: --via sitl starts from a take-off and hover; --start on-trajectory is in-process only",
                  file=sys.stderr)
            return EXIT_USAGE
        sitl_extra: dict[str, object] = {}
        if args.via == "sitl":
            from benchmarks.tracking_sitl import advance_disturbances, fly_sitl
            sitl = fly_sitl(Path(args.mission), args.controller, not args.no_feedforward, args.run_in, duration,
                            args.seed, base_port=args.base_port)
            result = sitl.result
            inproc = tracking_metrics(fly(mission, args.controller, not args.no_feedforward, args.run_in, duration,
                                          args.seed).window(t_from))
            sitl_extra = {"fit_error_m": sitl.fit_error_m, "fit_yaw_error_rad": sitl.fit_yaw_error_rad,
                          "segments": sitl.n_segments, "trajectory_file_bytes": sitl.file_bytes,
                          "formation_start_vehicle_time_s": sitl.formation_start_s,
                          "saturation_source": "ground-truth commands at 0 or 1 (the agent logs no diagnostics)"}
            for key in ("e_p_rms", "e_p_max", "e_p_ise", "e_psi_rms", "e_psi_max", "e_psi_ise", "max_tilt_rad",
                        "max_thrust_fraction", "saturation_time_s"):
                sitl_extra[f"inprocess_{key}"] = inproc[key]
            sitl_extra["inprocess_controller_update_us"] = inproc["controller_update_us"]
            # the same in-process loop meeting the disturbance at the SITL flight's phase (curve flown later)
            aligned = tracking_metrics(fly(advance_disturbances(mission, sitl.formation_start_s), args.controller,
                                           not args.no_feedforward, args.run_in, duration, args.seed).window(t_from))
            for key in ("e_p_rms", "e_p_max", "e_p_ise", "e_psi_rms", "e_psi_max", "e_psi_ise"):
                sitl_extra[f"inprocess_same_disturbance_{key}"] = aligned[key]
        else:
            result = fly(mission, args.controller, not args.no_feedforward, args.run_in, duration, args.seed, on_traj)
    except FormflightError as exc:
        print(f"tracking.py: {exc}", file=sys.stderr)
        return EXIT_USAGE
    window = result.window(t_from)
    metrics = tracking_metrics(window)
    full = tracking_metrics(result)
    out: dict[str, object] = {
        "benchmark": "tracking",
        "mission": mission.name,
        "controller": args.controller,
        "feedforward": bool(args.controller == "indi" and not args.no_feedforward),
        "via": args.via,
        "start": ("on the curve at t = 0 (flat attitude and rates)" if on_traj
                  else "hover at the first curve point, C4 time-warp run-in"),
        "run_in_s": 0.0 if on_traj else args.run_in,
        "seed": mission.sim.seed if args.seed is None else args.seed,
        **metrics,
        "e_p_max_including_run_in": full["e_p_max"],
        "e_psi_max_including_run_in": full["e_psi_max"],
        **sitl_extra,
    }
    if args.via == "sitl":
        # the agent process does not report its controller's compute time
        for key in ("controller_update_us", "controller_update_us_p99"):
            out.pop(key)
        for key in ("e_p_rms", "e_p_max", "e_p_ise", "e_psi_rms", "e_psi_max", "e_psi_ise"):
            ref = float(sitl_extra[f"inprocess_{key}"])
            out[f"sitl_over_inprocess_{key}"] = float(metrics[key]) / ref if ref > 0.0 else None
            ref = float(sitl_extra[f"inprocess_same_disturbance_{key}"])
            out[f"sitl_over_inprocess_same_disturbance_{key}"] = float(metrics[key]) / ref if ref > 0.0 else None
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    if args.plot:
        runs: dict[str, TrackingResult] = {}
        for name, ctrl, ff in (("INDI", "indi", True), ("SMC", "smc", True)):
            if ctrl == args.controller and ff == (not args.no_feedforward or ctrl == "smc"):
                runs[name] = result
            else:
                runs[name] = fly(mission, ctrl, ff, args.run_in, duration, args.seed, on_traj)
        if args.no_feedforward:
            runs["INDI, no feed-forward"] = result
        plot_fig4(runs, t_from, args.plot, mission,
                  RouletteReference.from_mission(mission.reference) if on_traj
                  else _reference(mission, args.run_in, duration))
    label = args.controller + ("-noff" if args.no_feedforward else "") + (" on-trajectory" if on_traj else "")
    print(f"tracking {label} {args.via}: e_p RMS {metrics['e_p_rms']:.4f} m, max {metrics['e_p_max']:.4f} m, "
          f"ISE {metrics['e_p_ise']:.4f}; e_psi RMS {metrics['e_psi_rms']:.4f} rad, max {metrics['e_psi_max']:.4f} rad; "
          f"tilt {metrics['max_tilt_rad']:.2f} rad, thrust {metrics['max_thrust_fraction']:.2f}, "
          f"saturated {metrics['saturation_time_s']:.2f} s; update {metrics['controller_update_us']:.1f} us"
          + (f"; in-process e_p RMS {sitl_extra['inprocess_e_p_rms']:.4f} m "
             f"({sitl_extra['inprocess_same_disturbance_e_p_rms']:.4f} m with the disturbance at the SITL phase), "
             f"fit error {sitl_extra['fit_error_m']:.1e} m"
             if sitl_extra else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
