"""Flood benchmark: a lockstep vehicle's control periods per second, and its GCS's command round trip, while
its GCS port is flooded with forged signed frames.

Usage::

    python benchmarks/flood.py [--window 6] [--rate 2000] --json benchmarks/results/flood.json

Protocol:

1. One vehicle (``missions/roulette.toml``'s team, ports 15400+): ``simlink`` in
   lockstep and the real agent process (``onboard``), as ``gcs run`` starts them
   (kernels from the cache), a signed GCS link (:class:`groundstation.mavclient.VehicleLink`).
   The vehicle arms, takes off to 4 m and hovers: the benchmark measures the
   flying control loop (flatness + INDI every period), not the idle one.
2. Windows of ``--window`` wall seconds each, in this order: **idle** (no flood),
   **flood, one source** (one socket sends ``--rate`` datagrams per second, each
   4096 bytes holding 157 forged frames: HEARTBEATs of system 255 with a signature made
   with a wrong key and a far-future timestamp; 2000/s is 8.2 MB/s), **flood, 256 sources**
   (the same datagrams round-robin from 256 sockets, so no source runs out of its
   allowance of rejected frames), **idle again**.
3. Per window: lockstep control periods per second = vehicle time elapsed (from
   ``LOCAL_POSITION_NED.time_boot_ms``) / wall time / control period; the
   GCS command round trip = wall time from sending ``MAV_CMD_REQUEST_MESSAGE`` to its
   ``COMMAND_ACK``, one command every 100 ms (p50, p99, max); the flooder's achieved
   datagram rate; the agent's CPU time per wall second (``/proc``).
4. The ratio reported is each flood window's periods per second over the first idle
   window's.

Prints one line; writes one flat JSON object. The flooder runs on the same two cores
as the agent and the simulator (its own CPU time is in the JSON): run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from benchmarks.e2e import mission_copy
from ffcommon.mavsign import sign_frame, signing_timestamp
from ffcommon.mission import load_mission
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from groundstation.sitl import SitlLayout, ensure_keys, start_team
from groundstation.supervisor import ProcessSupervisor
from onboard.phases import Phase

ROOT = Path(__file__).resolve().parents[1]
BASE_PORT = 15400
DATAGRAM_BYTES = 4096


def forged_datagram() -> bytes:
    """4096 bytes or just under: 157 HEARTBEATs of system 255 (26 bytes each), signed with a wrong key, stamped
    far in the future."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = bytearray(mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 0).pack(mav))
    frame[2] |= 0x01  # signed; the CRC does not cover the flag's block, so the frame stays well formed
    signed = sign_frame(bytes(range(32)), bytes(frame), 0, signing_timestamp(time.time()) + 10**10)
    return signed * (DATAGRAM_BYTES // len(signed))


def flooder(host: str, port: int, rate: float, sources: int, duration_s: float) -> None:
    """Send :func:`forged_datagram` at ``rate`` per second from ``sources`` sockets for ``duration_s``; prints
    ``ready`` when it starts, then the datagrams sent and the CPU seconds sending used."""
    data = forged_datagram()
    socks = []
    for _ in range(sources):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    sent, k = 0, 0
    print("ready", flush=True)
    cpu0 = time.process_time()
    start = time.monotonic()
    while (now := time.monotonic()) - start < duration_s:
        due = int((now - start) * rate)
        while sent < due:
            try:
                socks[k].sendto(data, (host, port))
            except BlockingIOError:
                pass
            sent += 1
            k = (k + 1) % sources
        time.sleep(0.002)
    cpu = time.process_time() - cpu0
    print(json.dumps({"sent": sent, "wall_s": time.monotonic() - start, "cpu_s": cpu}), flush=True)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _window(link: VehicleLink, period_s: float, window_s: float, agent_pid: int) -> dict:
    """Measure one window (see the protocol)."""
    trips: list[float] = []
    link.pump(0.05)
    t0, v0, c0 = time.monotonic(), link.telemetry.time_boot_s, _cpu_s(agent_pid)
    next_cmd = t0
    while (now := time.monotonic()) - t0 < window_s:
        if now >= next_cmd:
            next_cmd = now + 0.1
            sent = time.monotonic()
            ack = link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,))
            trips.append(time.monotonic() - sent if ack.attempts == 1 else float("inf"))
        link.pump(0.01)
    wall = time.monotonic() - t0
    trips.sort()
    return {"periods_per_s": (link.telemetry.time_boot_s - v0) / wall / period_s,
            "agent_cpu_per_s": (_cpu_s(agent_pid) - c0) / wall,
            "command_rtt_p50_ms": 1e3 * statistics.median(trips),
            "command_rtt_p99_ms": 1e3 * trips[min(len(trips) - 1, int(0.99 * len(trips)))],
            "command_rtt_max_ms": 1e3 * trips[-1], "commands": len(trips),
            "commands_resent": sum(1 for t in trips if t == float("inf"))}


def run(window_s: float, rate: float, workdir: Path) -> dict:
    """The whole protocol; the flat result."""
    path = mission_copy(ROOT / "missions" / "roulette.toml", workdir, BASE_PORT)
    mission = load_mission(path)
    ensure_keys(mission)
    layout = SitlLayout(workdir / "run")
    port = mission.team.member(1).gcs_port
    out: dict = {"benchmark": "flood", "window_s": window_s, "flood_rate_datagrams_per_s": rate,
                 "datagram_bytes": len(forged_datagram()), "frames_per_datagram": DATAGRAM_BYTES // 26,
                 "flood_mb_per_s": rate * len(forged_datagram()) / 1e6, "load_average_1min": os.getloadavg()[0]}
    with ProcessSupervisor(layout.process_logs_dir) as sup:
        start_team(sup, path, mission, layout, duration_s=100_000.0)
        agent_pid = next(c.process.pid for c in sup.children if c.name == "agent-1")
        with VehicleLink(1, "127.0.0.1", port, key=gcs_signing_key(mission, 1)) as link:
            link.wait_heartbeat(120.0)
            while link.telemetry.time_boot_s < 0.5 or link.telemetry.system_status == mavlink.MAV_STATE_BOOT:
                link.pump(0.05)
                sup.check()
            link.arm()
            link.takeoff(4.0)
            while link.telemetry.phase != Phase.HOVER:
                link.pump(0.05)
                sup.check()
            for name, sources in (("idle", 0), ("flood_1_source", 1), ("flood_256_sources", 256), ("idle_after", 0)):
                proc = None
                if sources:
                    proc = subprocess.Popen([sys.executable, "-m", "benchmarks.flood", "--flooder", str(port),
                                             "--rate", str(rate), "--sources", str(sources),
                                             "--duration", str(window_s + 0.8)],
                                            cwd=ROOT, stdout=subprocess.PIPE, text=True)
                    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
                    time.sleep(0.3)  # the flood is on before the window opens
                w = _window(link, mission.sim.control_period_s, window_s, agent_pid)
                if proc is not None:
                    flood = json.loads(proc.communicate(timeout=60)[0].strip().splitlines()[-1])
                    w["flood_sent_per_s"] = flood["sent"] / flood["wall_s"]
                    w["flooder_cpu_per_s"] = flood["cpu_s"] / flood["wall_s"]
                sup.check()
                out.update({f"{name}_{k}": v for k, v in w.items()})
            t = link.telemetry
            out["agent_rejected_bad_signature"] = t.rejected_bad_signature
            link.land()
    idle = out["idle_periods_per_s"]
    for name in ("flood_1_source", "flood_256_sources", "idle_after"):
        out[f"{name}_ratio_to_idle"] = out[f"{name}_periods_per_s"] / idle
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=6.0, help="wall seconds per window")
    ap.add_argument("--rate", type=float, default=2000.0, help="flood datagrams per second")
    ap.add_argument("--json", type=Path, help="where to write the result")
    ap.add_argument("--flooder", type=int, metavar="PORT", help=argparse.SUPPRESS)
    ap.add_argument("--sources", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--duration", type=float, default=5.0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.flooder:
        flooder("127.0.0.1", args.flooder, args.rate, args.sources, args.duration)
        return 0
    with tempfile.TemporaryDirectory(prefix="ff-flood-") as tmp:
        r = run(args.window, args.rate, Path(tmp))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r, indent=1) + "\n", encoding="utf-8")
    print(f"flood: {r['flood_mb_per_s']:.1f} MB/s of forged frames on the GCS port: lockstep periods/s "
          f"{r['idle_periods_per_s']:.0f} idle, {r['flood_1_source_periods_per_s']:.0f} "
          f"({100 * r['flood_1_source_ratio_to_idle']:.0f} %) from one source, "
          f"{r['flood_256_sources_periods_per_s']:.0f} ({100 * r['flood_256_sources_ratio_to_idle']:.0f} %) from 256; "
          f"GCS command round trip p99 {r['flood_1_source_command_rtt_p99_ms']:.1f} / "
          f"{r['flood_256_sources_command_rtt_p99_ms']:.1f} ms (idle {r['idle_command_rtt_p99_ms']:.1f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
