"""One agent's consensus transport inside a network namespace, for ``test_netns_deadlink.py``.

``python -m tests.e2e.deadlink_peer --mission M --id I --puts N`` opens agent I's
real :class:`onboard.zenoh_transport.ConsensusTransport` (mTLS, access control,
the session configuration the agent uses), waits until its neighbours are
connected and prints ``READY``; after a line on stdin it publishes N samples
back to back (no pacing: the dead link's TCP buffer fills within milliseconds,
long before the lease could close the transport) and prints one line
``PUTS <n> MAX <s> TOTAL <s>``: the longest single put and the whole burst,
in wall seconds.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from ffcommon.credentials import load_agent_credentials
from ffcommon.mission import load_mission
from ffcommon.reference import ReferenceSample
from onboard.zenoh_transport import ConsensusTransport


def main(argv: list[str] | None = None) -> int:
    """Run (see module docs); returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", required=True)
    ap.add_argument("--id", required=True, type=int)
    ap.add_argument("--puts", type=int, default=2000)
    ap.add_argument("--peers", type=int, default=1, help="transports to wait for before READY")
    args = ap.parse_args(argv)
    mission = load_mission(args.mission)
    creds = load_agent_credentials(mission.security.keystore, args.id)
    transport = ConsensusTransport(mission.name, mission.team, mission.graph, args.id, creds,
                                   lambda: 0.0, max_age_s=1e9, reliable=True)
    with transport:
        if not transport.wait_connected(args.peers, 30.0):
            print(f"NOT CONNECTED ({transport.connected_peers()} of {args.peers} peers)", flush=True)
            return 1
        print("READY", flush=True)
        sys.stdin.readline()
        worst = 0.0
        start = time.monotonic()
        for k in range(args.puts):
            t0 = time.monotonic()
            transport.publish(k + 1, ReferenceSample.hover(k * 0.004, np.zeros(3)), True)
            worst = max(worst, time.monotonic() - t0)
        print(f"PUTS {args.puts} MAX {worst:.4f} TOTAL {time.monotonic() - start:.4f}", flush=True)
        sys.stdin.readline()
    return 0


if __name__ == "__main__":
    sys.exit(main())
