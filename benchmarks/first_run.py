"""First-run benchmark: the README's main command on an empty kernel cache, then again, and an agent's
first heartbeat.

Usage::

    python benchmarks/first_run.py [--repeats 5] --json benchmarks/results/first_run.json

Protocol:

1. ``git clone`` of the committed HEAD into a temporary folder (no ``__pycache__``,
   no compiled kernels), run with this interpreter and its installed packages
   (``PYTHONPATH`` = the clone, so the clone's code runs; the install itself is not timed).
2. **cold**: ``gcs run missions/case_study.toml --out runs/case_study`` (the README's command) with
   an empty kernel cache (``FORMFLIGHT_KERNEL_CACHE`` = a new folder); wall time from
   start to exit, and the ``flight code ready in N s`` line ``gcs run`` prints.
3. **warm**: the same command again (the cache now filled, bytecode compiled).
4. **first heartbeat**: one agent (``onboard --id <first follower> --no-zenoh``) started
   alone, a GCS link (signed) sending a heartbeat every 10 ms from before the start (the agent
   answers a new peer at once); wall time from ``Popen`` to the first HEARTBEAT received
   (resolution 10 ms), with the filled cache ``--repeats`` times
   and once with an empty one, and the ``system_status`` each reported.

Prints one line; writes one flat JSON object. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

ROOT = Path(__file__).resolve().parents[1]
MAIN_COMMAND = ("run", "missions/case_study.toml", "--out", "runs/case_study")
"""The README's main command, report included."""


def _env(clone: Path, cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "FORMFLIGHT_KERNEL_CACHE")}
    env.update(PYTHONPATH=str(clone), FORMFLIGHT_KERNEL_CACHE=str(cache), PYTHONUNBUFFERED="1")
    return env


def _main_command(clone: Path, cache: Path, out: str) -> dict:
    argv = [sys.executable, "-m", "groundstation.cli", *MAIN_COMMAND[:3], out, *MAIN_COMMAND[4:]]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=clone, env=_env(clone, cache), capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    ready = re.search(r"flight code ready in (\d+) s", proc.stdout)
    metrics_path = clone / out / "metrics.json"
    metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else {}
    return {"wall_s": wall, "exit_code": proc.returncode, "prepare_s": float(ready.group(1)) if ready else None,
            "formation_error_m": metrics.get("formation_error_m"), "collisions": metrics.get("collisions"),
            "tail": proc.stdout.splitlines()[-1:] + proc.stderr.splitlines()[-2:]}


def _first_heartbeat(clone: Path, cache: Path, base_port: int) -> tuple[float, int]:
    from benchmarks.gcslink_harness import make_mission
    from ffcommon.mission import load_mission
    from groundstation.keys import gcs_signing_key
    from groundstation.mavclient import VehicleLink

    with tempfile.TemporaryDirectory() as tmp:
        path = make_mission(Path(tmp), base_port)
        mission = load_mission(path)
        vid = mission.team.followers[0]
        with VehicleLink(vid, "127.0.0.1", mission.team.member(vid).gcs_port,
                         key=gcs_signing_key(mission, vid)) as link:
            t0 = time.perf_counter()
            proc = subprocess.Popen([sys.executable, "-m", "onboard.cli", "--mission", str(path), "--id", str(vid),
                                     "--no-zenoh"], cwd=clone, env=_env(clone, cache),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                # a heartbeat every 10 ms, not the GCS's 1 Hz: the agent answers a new peer at once, so the
                # time measured is when its link opened, not when the next 1 Hz heartbeat happened to come
                while link.telemetry.heartbeat_at_s == -math.inf and time.perf_counter() - t0 < 120.0:
                    link.send_heartbeat()
                    link.pump(0.01)
                took = time.perf_counter() - t0
                hb = link.telemetry
            finally:
                proc.terminate()
                proc.wait(60)
    return took, hb.system_status


def run(repeats: int) -> dict:
    """The whole protocol (see the module docstring); the flat result record."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    record: dict = {"commit": commit, "cpus": os.cpu_count(), "load_1min_before": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        cache = Path(tmp) / "kernels"
        cold = _main_command(clone, cache, "runs/case_study")
        warm = _main_command(clone, cache, "runs/case_study_again")
        record.update({f"cold_{k}": v for k, v in cold.items()})
        record.update({f"warm_{k}": v for k, v in warm.items()})
        warm_hb = [_first_heartbeat(clone, cache, 19400 + 10 * i) for i in range(repeats)]
        cold_hb = _first_heartbeat(clone, Path(tmp) / "empty-kernels", 19400 + 10 * repeats)
    record.update({
        "first_heartbeat_warm_s": [t for t, _ in warm_hb],
        "first_heartbeat_warm_median_s": statistics.median(t for t, _ in warm_hb),
        "first_heartbeat_warm_max_s": max(t for t, _ in warm_hb),
        "first_heartbeat_warm_status": sorted({s for _, s in warm_hb}),
        "first_heartbeat_cold_s": cold_hb[0], "first_heartbeat_cold_status": cold_hb[1],
    })
    return record


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--repeats", type=int, default=5, help="warm first-heartbeat measurements")
    ap.add_argument("--json", type=Path, required=True, help="where to write the result")
    args = ap.parse_args()
    r = run(args.repeats)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(r, indent=1) + "\n", encoding="utf-8")
    print(f"first run: cold {r['cold_wall_s']:.0f} s (exit {r['cold_exit_code']}, flight code ready in "
          f"{r['cold_prepare_s']} s), warm {r['warm_wall_s']:.0f} s (exit {r['warm_exit_code']}); first heartbeat "
          f"{r['first_heartbeat_warm_median_s']:.2f} s median / {r['first_heartbeat_warm_max_s']:.2f} s max warm, "
          f"{r['first_heartbeat_cold_s']:.2f} s cold (status {r['first_heartbeat_cold_status']})")
    return 0 if r["cold_exit_code"] == 0 and r["warm_exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
