"""Wire 2 figures: the agent server's per-call cost, command round trips, uploads through a lossy link.

    python -m benchmarks.gcs_link [--json OUT] [--uploads 5] [--loss 0.2] [--port-base 23800]

* ``poll_idle_us``: mean cost of one :meth:`onboard.gcs_server.GcsServer.poll`
  with nothing arriving and no peer (what the agent pays every 4 ms before a GCS connects);
* ``poll_streaming_us``: mean per-call cost at 250 calls/s with one peer and
  the default telemetry rates (most calls idle, some send telemetry);
* ``command_rtt_ms_*``: arm/disarm round trips from the GCS client to a server process, signed;
* ``upload_*``: trajectory uploads (≈ 7.6 kB) through a relay dropping ``--loss`` of the
  datagrams both ways: wall time, FTP retransmissions, whole-file attempts, all verified by CRC.
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import tempfile
import time
from pathlib import Path

from benchmarks.gcslink_harness import ServerProcess, UdpRelay, make_mission, trajectory_bytes
from ffcommon import gcslink
from ffcommon.mavsign import LinkSigning
from ffcommon.mission import load_mission
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from onboard.gcs_server import GcsServer, ServerConfig
from onboard.kinematic_agent import KinematicAgent
from onboard.params import standard_parameters


def poll_costs(mission_path: Path, port: int, staging: Path) -> tuple[float, float]:
    """(idle µs per poll, streaming µs per poll) of an in-process server."""
    mission = load_mission(mission_path)
    agent = KinematicAgent(mission, 1)
    server = GcsServer(ServerConfig(1, port, staging_dir=staging), agent, standard_parameters(mission, 1),
                       LinkSigning(bytes(32)))
    try:
        n = 200_000
        t0 = time.perf_counter()
        for _ in range(n):
            server.poll()
        idle = (time.perf_counter() - t0) / n * 1e6
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        server._note_peer(sink.getsockname())  # noqa: SLF001 — a peer without a handshake, for the measurement
        calls, busy = 0, 0.0
        period = 0.004
        end = time.monotonic() + 3.0
        next_call = time.monotonic()
        while time.monotonic() < end:
            now = time.monotonic()
            if now < next_call:
                time.sleep(next_call - now)
            next_call += period
            t0 = time.perf_counter()
            server.poll()
            busy += time.perf_counter() - t0
            calls += 1
            server._peers[sink.getsockname()] = time.monotonic()  # noqa: SLF001 — keep the fake peer alive
        sink.close()
        return idle, busy / calls * 1e6
    finally:
        server.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, default=None, help="write the figures as one flat JSON object")
    ap.add_argument("--uploads", type=int, default=5, help="uploads through the lossy relay")
    ap.add_argument("--loss", type=float, default=0.2, help="drop probability per datagram, each way")
    ap.add_argument("--port-base", type=int, default=23800, help="ports base+1 (process) and base+51 (in-process)")
    args = ap.parse_args()
    out: dict[str, float | int | str] = {}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        mission_path = make_mission(tmp, args.port_base)
        out["poll_idle_us"], out["poll_streaming_us"] = poll_costs(mission_path, args.port_base + 51, tmp / "stg0")
        key = gcs_signing_key(load_mission(mission_path), 1)
        data = trajectory_bytes(1, segments=20, order=10, seed=3)
        with ServerProcess(mission_path, 1, tmp / "stg"):
            with VehicleLink(1, "127.0.0.1", args.port_base + 1, key=key) as link:
                link.wait_heartbeat(10.0)
                rtts = []
                for _ in range(20):
                    for call in (link.arm, link.disarm):
                        t0 = time.perf_counter()
                        call()
                        rtts.append((time.perf_counter() - t0) * 1e3)
                out["command_rtt_ms_median"] = statistics.median(rtts)
                out["command_rtt_ms_max"] = max(rtts)
                clean = link.upload_trajectory(data, "formation")
                out["upload_clean_s"] = clean.duration_s
            with UdpRelay(args.port_base + 1, loss=args.loss, seed=1) as relay, \
                    VehicleLink(1, "127.0.0.1", relay.port, key=key, request_timeout_s=0.1, retries=40) as link:
                link.wait_heartbeat(10.0)
                reports = [link.upload_trajectory(data, "formation") for _ in range(args.uploads)]
                ok = all(link.remote_crc32(gcslink.trajectory_path("formation")) == r.crc32 for r in reports[-1:])
                dropped = sum(relay.dropped)
                passed = sum(relay.passed)
    out.update({
        "upload_bytes": len(data), "upload_loss_each_way": args.loss, "uploads": len(reports),
        "upload_lossy_s_mean": statistics.mean(r.duration_s for r in reports),
        "upload_lossy_s_max": max(r.duration_s for r in reports),
        "upload_retransmissions_mean": statistics.mean(r.retransmissions for r in reports),
        "upload_attempts_max": max(r.attempts for r in reports), "upload_verified": int(ok),
        "relay_drop_fraction": dropped / max(dropped + passed, 1),
    })
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    print(f"gcs_link: poll idle {out['poll_idle_us']:.2f} µs, streaming {out['poll_streaming_us']:.2f} µs/call; "
          f"command RTT median {out['command_rtt_ms_median']:.2f} ms; {len(data)} B upload clean "
          f"{out['upload_clean_s'] * 1e3:.0f} ms, {args.loss:.0%} loss each way "
          f"{out['upload_lossy_s_mean']:.2f} s mean "
          f"({out['upload_retransmissions_mean']:.1f} retransmissions, verified={bool(ok)})")


if __name__ == "__main__":
    main()
