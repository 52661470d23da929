#!/usr/bin/env python3
"""ff-healthcheck: is this container's formflight process doing its job? (the image's HEALTHCHECK)

::

    ff-healthcheck                          probe the role of this container's main process
    ff-healthcheck monitor-port MISSION     print the UDP port simlink-gate gives simlink as --monitor

The role is read from the container's main process (``/proc/1/cmdline``,
after ``docker-init --`` when the container runs with ``init: true``):

``onboard`` (an agent)
    Sends the agent's MAVLink server (its ``gcs_port``) one HEARTBEAT signed
    with a random key, i.e. not the vehicle's. The server answers exactly such
    a sender with its own signed HEARTBEAT and nothing else (``docs/gcs-link.md``,
    peers): the probe never becomes a peer, gets no telemetry, cannot command,
    and does not count as the GCS's heartbeat for the GCS-loss failsafe. Its
    only trace is one frame in the agent's bad-signature counter
    (SYS_STATUS ``errors_count2``). Healthy when the answer comes and its
    ``system_status`` is past BOOT (the flight code is compiled or loaded);
    BOOT or silence is a failure (during the start period Docker does not
    count failures, so a cold compile shows as "starting", not "unhealthy").
    On an unsigned link the frame is a valid unsigned HEARTBEAT from a
    non-GCS component (the server answers every admitted sender).
``simlink-gate`` / ``simlink``
    Before the release file ``RUN/simulator.go`` appears the gate only waits:
    healthy. Once simlink runs, the probe listens on the loopback port given
    to simlink as ``--monitor`` (simlink-gate passes one, see
    ``monitor-port``): simlink sends each vehicle's HEARTBEAT there every
    wall second, from its main loop, also while it waits for the agents.
    Healthy when a datagram arrives within the wait.
anything else (``gcs``, ``ffrun-init``)
    Foreground jobs that end by themselves: nothing to probe, exit 0 (the
    compose file disables the check for them).

Standard library only, so that a probe costs a bare interpreter start (run
with ``python3 -I -S``), not the project's imports. Exit codes: 0 healthy,
1 not (the line printed says why; ``docker inspect`` shows it).
"""

from __future__ import annotations

import hashlib
import os
import socket
import struct
import sys
import time
import tomllib
from pathlib import Path

WAIT_S = 4.0
"""Longest wait for an answer (s); the HEARTBEAT to a mismatched sender and simlink's monitor HEARTBEAT
both come once per wall second. Keep below the HEALTHCHECK timeout."""
RESEND_S = 1.0
"""The probe frame is sent again after this long without an answer (s)."""
STX_V2 = 0xFD
HEARTBEAT_ID = 0
HEARTBEAT_CRC_EXTRA = 50
PROBE_SYSTEM = 255
PROBE_COMPONENT = 191
"""MAV_COMP_ID_ONBOARD_COMPUTER: not the GCS's component (190)."""
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
EPOCH_2015_UNIX_S = 1420070400
STATES = {0: "UNINIT", 1: "BOOT", 2: "CALIBRATING", 3: "STANDBY", 4: "ACTIVE", 5: "CRITICAL", 6: "EMERGENCY",
          7: "POWEROFF", 8: "FLIGHT_TERMINATION"}
PHASES = ("idle", "armed", "take-off", "hover", "formation", "mission", "hover at target", "landing")
ROLES = ("onboard", "simlink-gate", "simlink", "gcs", "ffrun-init")


# -- MAVLink 2 framing (only what the probe needs) -------------------------------------------------
def x25(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX, MAVLink's checksum."""
    for b in data:
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def probe_frame(signed: bool, seq: int = 0) -> bytes:
    """A HEARTBEAT from an onboard-computer component; signed with a random key when ``signed``."""
    payload = struct.pack("<IBBBBB", 0, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 3)
    head = struct.pack("<BBBBBBB", STX_V2, len(payload), 0x01 if signed else 0x00, 0, seq & 0xFF, PROBE_SYSTEM,
                       PROBE_COMPONENT) + HEARTBEAT_ID.to_bytes(3, "little")
    crc = x25(bytes([HEARTBEAT_CRC_EXTRA]), x25(head[1:] + payload))
    frame = head + payload + struct.pack("<H", crc)
    if not signed:
        return frame
    stamp = max(0, int((time.time() - EPOCH_2015_UNIX_S) * 100_000))
    block = bytes([0]) + stamp.to_bytes(6, "little")
    return frame + block + hashlib.sha256(os.urandom(32) + frame + block).digest()[:6]


def heartbeats(datagram: bytes) -> list[tuple[int, int, int]]:
    """``(system id, custom_mode, system_status)`` of every CRC-valid MAVLink 2 HEARTBEAT in ``datagram``."""
    out = []
    i = 0
    while i + 12 <= len(datagram):
        if datagram[i] != STX_V2:
            i += 1
            continue
        n = datagram[i + 1]
        size = n + 12 + (13 if datagram[i + 2] & 0x01 else 0)
        frame = datagram[i:i + size]
        if len(frame) < size:
            break
        msgid = int.from_bytes(frame[7:10], "little")
        crc = x25(bytes([HEARTBEAT_CRC_EXTRA]), x25(frame[1:10 + n]))
        if msgid == HEARTBEAT_ID and struct.unpack_from("<H", frame, 10 + n)[0] == crc:
            payload = frame[10:10 + n].ljust(9, b"\0")  # MAVLink 2 drops trailing zeros
            out.append((frame[5], struct.unpack_from("<I", payload)[0], payload[7]))
        i += size
    return out


# -- the main process and its mission --------------------------------------------------------------
def cmdline(pid: int | str) -> list[str]:
    """argv of a process ([] when it is gone)."""
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return []
    return [a.decode("utf-8", "replace") for a in raw.split(b"\0")[:-1]]


def role_argv(argv: list[str]) -> tuple[str, list[str]]:
    """``(role, its arguments)`` from a process's argv: past docker-init and the interpreter of a script."""
    for k, arg in enumerate(argv):
        name = os.path.basename(arg)
        if name in ROLES:
            return name, argv[k + 1:]
        if arg == "-m" and k + 1 < len(argv):
            module = argv[k + 1].split(".")[0]
            return ("simlink" if module == "simlink" else module), argv[k + 2:]
    return (os.path.basename(argv[0]) if argv else "?"), argv[1:]


def option(args: list[str], name: str) -> str | None:
    """Value of ``--name V`` or ``--name=V`` (the last one given), else None."""
    value = None
    for k, arg in enumerate(args):
        if arg == name and k + 1 < len(args):
            value = args[k + 1]
        elif arg.startswith(name + "="):
            value = arg[len(name) + 1:]
    return value


def load_toml(path: str) -> dict:
    with open(path, "rb") as f:
        return tomllib.load(f)


def agent_endpoint(doc: dict, vehicle_id: int) -> tuple[str, int, bool]:
    """``(host, gcs_port, signed)`` of vehicle ``vehicle_id``'s MAVLink server, as ffcommon.mission derives them."""
    team = doc.get("team", {})
    host = team.get("host", "127.0.0.1")
    port = team.get("gcs_base_port", 14700) + vehicle_id
    for member in team.get("vehicle", []):
        if member.get("id") == vehicle_id:
            host = member.get("host", host)
            port = member.get("gcs_port", port)
            break
    else:
        raise KeyError(f"no vehicle {vehicle_id} in team.vehicle")
    return host, port, bool(doc.get("security", {}).get("signing", True))


def monitor_port(doc: dict) -> int:
    """The port simlink-gate sends simlink's monitor copy to: ``team.hil_base_port`` itself, which is vehicle
    0's HIL port and so never a vehicle's (ids start at 1). Raises ValueError if a vehicle's port takes it."""
    team = doc.get("team", {})
    port = team.get("hil_base_port", 14600)
    bases = {"hil_port": port, "gcs_port": team.get("gcs_base_port", 14700),
             "zenoh_port": team.get("zenoh_base_port", 17400)}
    for member in team.get("vehicle", []):
        for kind, base in bases.items():
            if member.get(kind, base + member.get("id", 0)) == port:
                raise ValueError(f"vehicle {member.get('id')}'s {kind} is {port}")
    return port


def _loopback(host: str) -> str:
    return "127.0.0.1" if host in ("0.0.0.0", "", "::") else host


# -- probes -----------------------------------------------------------------------------------------
def probe_agent(host: str, port: int, vehicle_id: int, signed: bool, wait_s: float = WAIT_S) -> tuple[bool, str]:
    """Ask vehicle ``vehicle_id``'s MAVLink server at ``host:port`` for its HEARTBEAT (see the module docstring)."""
    host = _loopback(host)
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM) as sock:
        deadline = time.monotonic() + wait_s
        next_send = 0.0
        seq = 0
        while True:
            now = time.monotonic()
            if now >= deadline:
                return False, f"vehicle {vehicle_id}: no HEARTBEAT from udp {host}:{port} within {wait_s:g} s"
            if now >= next_send:
                try:
                    sock.sendto(probe_frame(signed, seq), (host, port))
                except OSError as exc:
                    return False, f"vehicle {vehicle_id}: cannot send to udp {host}:{port}: {exc}"
                seq += 1
                next_send = now + RESEND_S
            sock.settimeout(max(0.01, min(deadline, next_send) - now))
            try:
                data, addr = sock.recvfrom(4096)
            except socket.timeout:
                continue
            except OSError:  # ICMP port unreachable: nothing listens (yet); try again until the deadline
                time.sleep(0.1)
                continue
            for system, mode, status in heartbeats(data):
                if system != vehicle_id or addr[1] != port:
                    continue
                state = STATES.get(status, str(status))
                phase = PHASES[mode] if mode < len(PHASES) else f"phase {mode}"
                if state == "BOOT":
                    return False, f"vehicle {vehicle_id}: answering, still preparing its flight code (BOOT)"
                return True, f"vehicle {vehicle_id}: {state}, {phase}"


def probe_monitor(port: int, wait_s: float = WAIT_S) -> tuple[bool, str]:
    """Wait on loopback ``port`` for a datagram of simlink's monitor copy."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError as exc:
            return False, f"simlink: cannot listen on its monitor port 127.0.0.1:{port}: {exc}"
        sock.settimeout(wait_s)
        try:
            data = sock.recv(4096)
        except socket.timeout:
            return False, f"simlink: nothing on its monitor port {port} within {wait_s:g} s (main loop stuck?)"
    seen = sorted({system for system, _, _ in heartbeats(data)})
    return True, f"simlink: running (monitor copy on port {port}{', vehicles ' + ','.join(map(str, seen)) if seen else ''})"


def _simlink_process() -> list[str] | None:
    """Arguments of the simlink process in this container (its pid namespace), if one runs."""
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            role, args = role_argv(cmdline(entry.name))
            if role == "simlink" and "--prepare-only" not in args:
                return args
    return None


def _loopback_monitor(args: list[str]) -> int | None:
    for k, arg in enumerate(args):
        value = args[k + 1] if arg == "--monitor" and k + 1 < len(args) else (
            arg[len("--monitor="):] if arg.startswith("--monitor=") else None)
        if value:
            host, _, port = value.rpartition(":")
            if host in ("127.0.0.1", "localhost") and port.isdigit():
                return int(port)
    return None


def check(argv: list[str]) -> tuple[bool, str]:
    """Probe the role that ``argv`` (the container's main process) runs."""
    role, args = role_argv(argv)
    if role == "onboard":
        if "--prepare-only" in args:
            return True, "onboard --prepare-only: a build step, nothing to probe"
        mission, vid = option(args, "--mission"), option(args, "--id")
        if not mission or not vid or not vid.isdigit():
            return False, f"onboard: cannot tell the mission and vehicle from {args}"
        try:
            host, port, signed = agent_endpoint(load_toml(mission), int(vid))
        except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError) as exc:
            return False, f"onboard: {mission}: {exc}"
        port = int(option(args, "--gcs-port") or port)
        host = option(args, "--gcs-host") or host
        return probe_agent(host, port, int(vid), signed and "--no-signing" not in args)
    if role in ("simlink-gate", "simlink"):
        sim = args if role == "simlink" else _simlink_process()
        if sim is None:
            run = Path(args[1]) if len(args) > 1 else None
            if run is not None and (run / "simulator.go").is_file():
                return True, "simlink-gate: released; simlink has ended (the gate exits)"
            return True, f"simlink-gate: waiting for {run}/simulator.go (the GCS releases the simulator)"
        port = _loopback_monitor(sim)
        if port is None:
            return True, "simlink: no --monitor 127.0.0.1:PORT to listen on: nothing to probe"
        return probe_monitor(port)
    return True, f"{role}: a job that ends by itself, nothing to probe"


def main(argv: list[str]) -> int:
    if argv[:1] == ["monitor-port"]:
        if len(argv) != 2:
            print("usage: ff-healthcheck monitor-port MISSION", file=sys.stderr)
            return 2
        try:
            print(monitor_port(load_toml(argv[1])))
        except (OSError, tomllib.TOMLDecodeError, ValueError, TypeError) as exc:
            print(f"ff-healthcheck: {argv[1]}: no monitor port: {exc}", file=sys.stderr)
            return 1
        return 0
    if argv:
        print("usage: ff-healthcheck [monitor-port MISSION]", file=sys.stderr)
        return 2
    ok, text = check(cmdline(1))
    print(text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
