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
2. After 3 s of hover, windows of ``--window`` wall seconds each: **idle** (no flood),
   then ``--cycles`` times **flood, one source** (one socket sends ``--rate`` datagrams
   per second, each 4096 bytes holding 157 forged frames: HEARTBEATs of system 255 with a
   signature made with a wrong key and a far-future timestamp; 2000/s is 8.2 MB/s),
   **idle**, **flood, 256 sources** (the same datagrams round-robin from 256 sockets, so
   no source runs out of its allowance of rejected frames), **idle**.
3. Per window: lockstep control periods per second = vehicle time elapsed (from
   ``LOCAL_POSITION_NED.time_boot_ms``) / wall time / control period; the
   GCS command round trip = wall time from sending ``MAV_CMD_REQUEST_MESSAGE`` to its
   ``COMMAND_ACK``, one command every 100 ms (p50, p99, max); the flooder's achieved
   datagram rate; the agent's CPU time per wall second (``/proc``).
4. Each flood window's ratio is its periods per second over the mean of the two idle
   windows around it (the lockstep rate drifts by up to tens of percent over a run;
   neighbours cancel most of the drift); the median and the smallest ratio over the
   cycles are reported, and every window's rate in order.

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
    """Measure one window (see the protocol): periods per second, agent CPU per second, command round trips (s)."""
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
    return {"periods_per_s": (link.telemetry.time_boot_s - v0) / wall / period_s,
            "agent_cpu_per_s": (_cpu_s(agent_pid) - c0) / wall, "trips": trips}


def _flooded_window(link: VehicleLink, period_s: float, window_s: float, agent_pid: int, port: int, rate: float,
                    sources: int) -> dict:
    """:func:`_window` with a flooder process running (started before the window opens)."""
    proc = subprocess.Popen([sys.executable, "-m", "benchmarks.flood", "--flooder", str(port), "--rate", str(rate),
                             "--sources", str(sources), "--duration", str(window_s + 0.8)],
                            cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    time.sleep(0.3)  # the flood is on before the window opens
    w = _window(link, period_s, window_s, agent_pid)
    flood = json.loads(proc.communicate(timeout=60)[0].strip().splitlines()[-1])
    w["sent_per_s"] = flood["sent"] / flood["wall_s"]
    w["flooder_cpu_per_s"] = flood["cpu_s"] / flood["wall_s"]
    return w


def _percentile_ms(trips: list[float], q: float) -> float:
    ordered = sorted(trips)
    return 1e3 * ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def run(window_s: float, rate: float, cycles: int, workdir: Path) -> dict:
    """The whole protocol; the result (scalars, and per-window lists in window order)."""
    path = mission_copy(ROOT / "missions" / "roulette.toml", workdir, BASE_PORT)
    mission = load_mission(path)
    ensure_keys(mission)
    layout = SitlLayout(workdir / "run")
    port = mission.team.member(1).gcs_port
    period = mission.sim.control_period_s
    out: dict = {"benchmark": "flood", "window_s": window_s, "cycles": cycles, "flood_rate_datagrams_per_s": rate,
                 "datagram_bytes": len(forged_datagram()), "frames_per_datagram": DATAGRAM_BYTES // 26,
                 "flood_mb_per_s": rate * len(forged_datagram()) / 1e6, "load_average_1min": os.getloadavg()[0],
                 "commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                          text=True).stdout.strip()}
    kinds = {"idle": 0, "flood_1_source": 1, "flood_256_sources": 256}
    seen: dict[str, list[dict]] = {k: [] for k in kinds}
    order: list[str] = []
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
            link.pump(3.0)
            for kind in ["idle"] + ["flood_1_source", "idle", "flood_256_sources", "idle"] * cycles:
                if kinds[kind]:
                    w = _flooded_window(link, period, window_s, agent_pid, port, rate, kinds[kind])
                else:
                    w = _window(link, period, window_s, agent_pid)
                sup.check()
                seen[kind].append(w)
                order.append(kind)
            out["agent_rejected_bad_signature"] = link.telemetry.rejected_bad_signature
            link.land()
    rates = [seen[k][order[:i].count(k)]["periods_per_s"] for i, k in enumerate(order)]
    out["window_order"] = order
    out["window_periods_per_s"] = rates
    for kind, windows in seen.items():
        trips = [t for w in windows for t in w["trips"]]
        out[f"{kind}_periods_per_s_median"] = statistics.median(w["periods_per_s"] for w in windows)
        out[f"{kind}_agent_cpu_per_s_median"] = statistics.median(w["agent_cpu_per_s"] for w in windows)
        out[f"{kind}_command_rtt_p50_ms"] = _percentile_ms(trips, 0.5)
        out[f"{kind}_command_rtt_p99_ms"] = _percentile_ms(trips, 0.99)
        out[f"{kind}_command_rtt_max_ms"] = _percentile_ms(trips, 1.0)
        out[f"{kind}_commands"] = len(trips)
        out[f"{kind}_commands_resent"] = sum(1 for t in trips if t == float("inf"))
        if kinds[kind]:
            # each flood window against the mean of the idle windows on either side of it
            ratios = [rates[i] / (0.5 * (rates[i - 1] + rates[i + 1])) for i, k in enumerate(order) if k == kind]
            out[f"{kind}_ratio_to_idle"] = ratios
            out[f"{kind}_ratio_to_idle_median"] = statistics.median(ratios)
            out[f"{kind}_ratio_to_idle_min"] = min(ratios)
            out[f"{kind}_sent_per_s_median"] = statistics.median(w["sent_per_s"] for w in windows)
            out[f"{kind}_flooder_cpu_per_s_median"] = statistics.median(w["flooder_cpu_per_s"] for w in windows)
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=5.0, help="wall seconds per window")
    ap.add_argument("--rate", type=float, default=2000.0, help="flood datagrams per second")
    ap.add_argument("--cycles", type=int, default=3, help="idle / one source / idle / 256 sources cycles")
    ap.add_argument("--json", type=Path, help="where to write the result")
    ap.add_argument("--flooder", type=int, metavar="PORT", help=argparse.SUPPRESS)
    ap.add_argument("--sources", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--duration", type=float, default=5.0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.flooder:
        flooder("127.0.0.1", args.flooder, args.rate, args.sources, args.duration)
        return 0
    with tempfile.TemporaryDirectory(prefix="ff-flood-") as tmp:
        r = run(args.window, args.rate, args.cycles, Path(tmp))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r, indent=1) + "\n", encoding="utf-8")
    print(f"flood: {r['flood_mb_per_s']:.1f} MB/s of forged frames on the GCS port: lockstep periods/s "
          f"{r['idle_periods_per_s_median']:.0f} idle (median), "
          f"{100 * r['flood_1_source_ratio_to_idle_median']:.0f} % of idle from one source "
          f"(min {100 * r['flood_1_source_ratio_to_idle_min']:.0f} %), "
          f"{100 * r['flood_256_sources_ratio_to_idle_median']:.0f} % from 256 "
          f"(min {100 * r['flood_256_sources_ratio_to_idle_min']:.0f} %); GCS command round trip p99 "
          f"{r['flood_1_source_command_rtt_p99_ms']:.1f} / {r['flood_256_sources_command_rtt_p99_ms']:.1f} ms, "
          f"max {max(r['flood_1_source_command_rtt_max_ms'], r['flood_256_sources_command_rtt_max_ms']):.1f} ms "
          f"(idle p99 {r['idle_command_rtt_p99_ms']:.1f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
