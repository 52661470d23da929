"""Fill numba's on-disk cache while the image is built (``NUMBA_CACHE_DIR`` in the image).

Without it every container compiles the same kernels at start-up. Five agents
and the simulator compiling at once on two cores take minutes, and the GCS
gives up waiting for heartbeats. Runs the agent's flight core (which warms up
its controller, observer and trajectory kernels), the hover responder and a
2 s lockstep ``simlink --demo-hover`` on ports 28950+ (host network during
the build).

    python warm_numba.py MISSION
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
from pathlib import Path

from ffcommon import hilwire
from ffcommon.mission import load_mission
from onboard.flight import FlightCore, default_failsafe
from simlink.hover_responder import warm_up as responder_warm_up


def main(mission_path: str) -> int:
    """Warm every kernel the case study's processes use; returns simlink's exit code."""
    mission = load_mission(mission_path)
    for vid in (mission.team.leader, mission.team.followers[0]):
        FlightCore(mission, vid, default_failsafe(mission), "indi")
    responder_warm_up(mission.vehicle)
    hilwire.SensorFrameDecoder()  # the agent's compiled HIL codec is loaded (compiled here) when built
    hilwire.ActuatorEncoder(mission.team.leader)
    text = Path(mission_path).read_text(encoding="utf-8")
    text = re.sub(r"(?m)^hil_base_port = .*$", "hil_base_port = 28950", text)
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "mission.toml"
        copy.write_text(text, encoding="utf-8")
        proc = subprocess.run([sys.executable, "-m", "simlink.cli", "--mission", str(copy), "--lockstep",
                               "--demo-hover", "--duration", "2", "--quiet"], timeout=900)
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
