"""The agent's MAVLink 2 server toward the GCS (wire 2), non-blocking.

One UDP socket on ``team.member(i).gcs_port``; system id = vehicle id,
component MAV_COMP_ID_AUTOPILOT1. The agent's loop calls :meth:`GcsServer.poll`
once per control period (or when :meth:`GcsServer.fileno` is readable): it
drains the socket without blocking, answers what arrived and sends the
telemetry that is due. With nothing to do a call costs one failed
``recvfrom`` and a clock read.

What it speaks (details in ``docs/gcs-link.md``): HEARTBEAT (custom_mode =
phase), SYS_STATUS, LOCAL_POSITION_NED, ATTITUDE_QUATERNION, SYSTEM_TIME,
TIMESYNC answers, AUTOPILOT_VERSION on request, COMMAND_LONG/COMMAND_INT →
COMMAND_ACK, STATUSTEXT, the parameter protocol and MAVLink FTP into a
staging folder. A trajectory file whose write session ends is decoded and
checked; a valid one is staged with the agent, a bad one is reported and
never replaces the staged plan. Only the start command flies a staged plan,
and only if its CRC is the one the GCS names.

Telemetry goes to every peer that sent an admitted frame in the last
``peer_timeout_s`` (the GCS, MAVProxy, ...). On a signed link only validly
signed frames are admitted, so a forger can neither command nor redirect
telemetry.

Run standalone (kinematic stand-in vehicle, real UDP) for tests and manual
checks::

    python -m onboard.gcs_server --mission missions/case_study.toml --id 1
"""

from __future__ import annotations

import math
import select
import signal
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import click
import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ffcommon import gcslink, mavftp, trajfile
from ffcommon.errors import FormflightError, TrajectoryFileError
from ffcommon.mavsign import LinkSigning, Verdict, next_frame
from ffcommon.mission import Mission, load_mission
from onboard.errors import GcsLinkError, ParamError
from onboard.ftp_server import FtpServer
from onboard.params import ParamTable, decode_value, encode_value, standard_parameters
from onboard.phases import CommandResult, Phase
from onboard.signing import agent_link_signing

FORCE_MAGIC = 21196.0
"""param2 of ARM_DISARM that forces a disarm in flight (the MAVLink convention)."""
PX4_MODE_AUTO = 4
PX4_AUTO_LOITER = 3
PX4_AUTO_LAND = 6
FLIGHT_COMMANDS = frozenset((
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, mavlink.MAV_CMD_DO_SET_MODE,
    gcslink.MAV_CMD_FF_START_TRAJECTORY, gcslink.MAV_CMD_FF_FOLLOW_OBSERVER, gcslink.MAV_CMD_FF_SCHEDULE_TAKEOFF))
"""Commands that act on the vehicle: refused (MAV_RESULT_TEMPORARILY_REJECTED) while it boots."""
MAX_DATAGRAMS_PER_POLL = 64
MAX_PEERS = 4
STATUSTEXT_CHARS = 50
REJECT_RATE_PER_S = 20.0
"""Rejected frames a source may send per second, on average, before its datagrams are dropped unread."""
REJECT_BURST = 40.0
"""Rejected frames a source may send at once (a fresh source starts with this allowance)."""
MAX_BUDGET_SOURCES = 64
"""Sources whose rejection allowance is remembered (the longest quiet one makes room)."""
SIGNING_SAVE_PERIOD_S = 1.0
"""How often (wall clock) the signing timestamps are saved when frames were admitted; after a command at once."""


class SourceBudget:
    """How many rejected frames each source address may still send (a token bucket per address).

    A legitimate ground station sends no rejected frames (one now and then
    after a lost or duplicated datagram); a flood of forged, replayed or
    unsigned frames exhausts its source's allowance within a burst, and from
    then on that source's datagrams are dropped right after ``recvfrom``,
    before any parsing or hashing, until it has been quiet long enough.

    Parameters
    ----------
    rate_per_s
        Allowance regained per second.
    burst
        Largest allowance (and a new source's).
    max_sources
        Sources remembered at most.
    """

    def __init__(self, rate_per_s: float = REJECT_RATE_PER_S, burst: float = REJECT_BURST,
                 max_sources: int = MAX_BUDGET_SOURCES) -> None:
        self._rate = rate_per_s
        self._burst = burst
        self._max = max_sources
        self._left: dict[tuple[str, int], tuple[float, float]] = {}
        """Allowance and the time it was computed, per source address."""

    def _allowance(self, addr: tuple[str, int], now: float) -> float:
        entry = self._left.get(addr)
        if entry is None:
            return self._burst
        return min(self._burst, entry[0] + (now - entry[1]) * self._rate)

    def exhausted(self, addr: tuple[str, int], now: float) -> bool:
        """Whether ``addr`` has no allowance left (its datagram is to be dropped unread)."""
        return addr in self._left and self._allowance(addr, now) < 1.0

    def charge(self, addr: tuple[str, int], now: float) -> None:
        """Count one rejected frame against ``addr``."""
        left = self._allowance(addr, now) - 1.0
        table = self._left
        if table.pop(addr, None) is None and len(table) >= self._max:
            del table[next(iter(table))]  # re-inserted on every charge: the first is the longest quiet
        table[addr] = (left, now)


def _remember(table: dict[tuple[str, int], float], addr: tuple[str, int], now: float) -> bool:
    """Note ``addr`` as seen at ``now`` in a table of at most :data:`MAX_PEERS` addresses (the longest silent
    one makes room); whether it is new."""
    new = addr not in table
    if new and len(table) >= MAX_PEERS:
        table.pop(min(table, key=table.__getitem__))
    table[addr] = now
    return new


def _expire(table: dict[tuple[str, int], float], seen_before: float) -> None:
    """Drop the addresses last seen before ``seen_before``."""
    for addr, seen in list(table.items()):
        if seen < seen_before:
            del table[addr]


def _whole(value: float) -> int:
    """A float command parameter as an int; -1 when it is not a finite whole number in int32 range."""
    if not math.isfinite(value) or value != int(value) or abs(value) >= 2**31:
        return -1
    return int(value)


@dataclass(frozen=True)
class VehicleState:
    """What the server reports about the vehicle (the agent's view of itself)."""

    time_s: float
    """Vehicle time (s): the simulator clock in SITL."""
    position_m: np.ndarray
    """Position, NED (m)."""
    velocity_m_s: np.ndarray
    """Velocity, NED (m/s)."""
    quaternion: np.ndarray
    """Attitude [w, x, y, z], body (FRD) to world (NED)."""
    angular_velocity_rad_s: np.ndarray
    """Body rates, FRD (rad/s)."""
    phase: Phase
    """Current phase (HEARTBEAT custom_mode)."""
    failsafe: bool = False
    """Whether a failsafe is acting (HEARTBEAT system_status CRITICAL)."""
    booting: bool = False
    """Whether the vehicle is still preparing its flight code (HEARTBEAT system_status BOOT; flight
    commands and trajectory uploads are refused as temporarily rejected)."""


class AgentPort(Protocol):
    """What the server needs from the agent. Each command returns the agent's verdict."""

    def vehicle_state(self) -> VehicleState:
        """The latest state."""

    def arm(self) -> CommandResult:
        """Arm on the ground."""

    def disarm(self, force: bool) -> CommandResult:
        """Disarm (in flight only with ``force``)."""

    def takeoff(self, altitude_m: float) -> CommandResult:
        """Climb to ``altitude_m`` above ground and hover."""

    def land(self) -> CommandResult:
        """Land where the vehicle is."""

    def hold(self) -> CommandResult:
        """Hold position."""

    def stage(self, traj: trajfile.TrajectoryFile) -> CommandResult:
        """Keep a checked trajectory file until a start command flies it."""

    def start(self, phase: str, start_time_s: float, follower_duration_s: float) -> CommandResult:
        """Fly ``phase`` from vehicle time ``start_time_s`` (staged file, or the observer for a follower)."""

    def schedule_takeoff(self, start_time_s: float, altitude_m: float) -> CommandResult:
        """Arm and take off at vehicle time ``start_time_s`` to ``altitude_m`` (NaN: the parameter)."""


@dataclass(frozen=True)
class ServerConfig:
    """Settings of one agent's GCS server."""

    vehicle_id: int
    """MAVLink system id of this vehicle."""
    port: int
    """UDP port to listen on."""
    host: str = "127.0.0.1"
    """Address to bind."""
    staging_dir: Path = Path(tempfile.gettempdir()) / "formflight-staging"
    """Root of the FTP file system; trajectory files land in ``<root>/traj``."""
    rates_hz: dict[int, float] = field(default_factory=lambda: {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0, mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20.0, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0})
    """Stream rates by message id (Hz, wall clock); SET_MESSAGE_INTERVAL changes them."""
    peer_timeout_s: float = 10.0
    """A peer silent this long (wall clock) gets no more telemetry."""
    command_repeat_window_s: float = 2.0
    """A repeat of the last command within this time is answered with the same ACK, not re-executed."""


@dataclass
class LinkStats:
    """Counters of the server (mutable, owned by one server)."""

    datagrams: int = 0
    """UDP datagrams received."""
    frames: int = 0
    """Admitted, decoded frames."""
    malformed: int = 0
    """Junk bytes outside frames, plus frames that failed CRC or decoding."""
    dropped: int = 0
    """Datagrams dropped unread: their source had used up its allowance of rejected frames
    (:class:`SourceBudget`)."""
    unread_frames: int = 0
    """Datagrams' remainders left unread after a rejected frame (counted as one each)."""
    sent: int = 0
    """Frames sent (counting each peer)."""
    commands: dict[str, int] = field(default_factory=dict)
    """COMMAND_ACK results sent, by result name."""


class GcsServer:
    """The MAVLink server of one agent.

    Parameters
    ----------
    config
        Port, ids, staging folder, rates.
    agent
        The vehicle behind the server.
    params
        The parameter table to serve.
    signing
        Link signing (key and verifier); ``LinkSigning(None)`` for an unsigned link.
    clock
        Monotonic wall clock (s) for rates and timeouts.
    wall_clock
        Unix time (s), for SYSTEM_TIME and signing timestamps.
    """

    def __init__(self, config: ServerConfig, agent: AgentPort, params: ParamTable, signing: LinkSigning, *,
                 clock: Callable[[], float] = time.monotonic, wall_clock: Callable[[], float] = time.time) -> None:
        self.config = config
        self.agent = agent
        self.params = params
        self.signing = signing
        self._clock = clock
        self._wall = wall_clock
        self.stats = LinkStats()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((config.host, config.port))
        except OSError as exc:
            self._sock.close()
            raise GcsLinkError(f"udp {config.host}:{config.port}", f"cannot bind: {exc.strerror}") from None
        self._sock.setblocking(False)
        self._budget = SourceBudget()
        self._signing_dirty = False
        self._next_signing_save = -math.inf
        self._signing_save_failed = False
        self._enc = mavlink.MAVLink(None, srcSystem=config.vehicle_id, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        signing.configure(self._enc)
        self._dec = mavlink.MAVLink(None)
        self._dec.robust_parsing = True
        self._peers: dict[tuple[str, int], float] = {}
        self._mismatched: dict[tuple[str, int], float] = {}
        """Senders of frames signed with another key (last seen): they get the HEARTBEAT only."""
        self._next_mismatched = -math.inf
        self._intervals = {mid: 1.0 / hz for mid, hz in config.rates_hz.items() if hz > 0}
        self._due: dict[int, float] = {}
        self._next_due = -math.inf
        self._last_command: tuple[tuple, float, object] | None = None
        self._text_id = 0
        self._last_phase: tuple[Phase, bool] | None = None
        """(phase, booting) last reported: a change is reported at once."""
        self.last_gcs_heartbeat_s = -math.inf
        """Wall-clock (``clock``) time of the last admitted GCS heartbeat."""
        self.staged_crc: dict[str, int] = {}
        """:func:`ffcommon.gcslink.plan_crc` of the file staged per phase."""
        self.last_rejection: dict[str, tuple[gcslink.UploadReason, str]] = {}
        """Last refused upload per file path: reason and message."""
        try:
            (Path(config.staging_dir) / gcslink.TRAJECTORY_DIR.lstrip("/")).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            self._sock.close()
            raise GcsLinkError(str(config.staging_dir), f"cannot create the staging folder: {exc.strerror}") from None
        self.ftp = FtpServer(Path(config.staging_dir), self._file_written)

    # -- public API ------------------------------------------------------------------
    def fileno(self) -> int:
        """The UDP socket's descriptor, for ``select``."""
        return self._sock.fileno()

    @property
    def address(self) -> tuple[str, int]:
        """Bound (host, port)."""
        return self._sock.getsockname()

    @property
    def peers(self) -> list[tuple[str, int]]:
        """Addresses that receive telemetry."""
        return list(self._peers)

    def gcs_heartbeat_age_s(self) -> float:
        """Wall time since the last admitted GCS heartbeat (s); inf if none yet."""
        return self._clock() - self.last_gcs_heartbeat_s

    def poll(self) -> int:
        """Drain the socket, answer, and send due telemetry; never blocks.

        Returns
        -------
        int
            Frames admitted and handled in this call.
        """
        handled = 0
        now = self._clock()
        exhausted = self._budget.exhausted
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self._sock.recvfrom(4096)
            except BlockingIOError:
                break
            except OSError:  # e.g. ICMP port unreachable reported on a later recv
                continue
            if exhausted(addr, now):
                self.stats.dropped += 1
                continue
            handled += self._datagram(data, addr, now)
        self.send_due()
        return handled

    def send_due(self) -> None:
        """Send the telemetry that is due (without reading the socket); never blocks."""
        now = self._clock()
        if now >= self._next_due and self._peers:
            self._send_due(now)
        if self._mismatched and now >= self._next_mismatched:
            self._next_mismatched = now + 1.0
            self._answer_mismatched(now)
        if self._signing_dirty and now >= self._next_signing_save:
            self._save_signing(now)

    def _save_signing(self, now: float) -> None:
        """Keep the signing timestamps across a restart (see :class:`ffcommon.mavsign.SigningStateFile`)."""
        self._signing_dirty = False
        self._next_signing_save = now + SIGNING_SAVE_PERIOD_S
        problem = self.signing.save_state()
        if problem is not None and not self._signing_save_failed:
            self._signing_save_failed = True  # said once; the clock alone still guards against old captures
            print(f"gcs link of vehicle {self.config.vehicle_id}: {problem}", file=sys.stderr, flush=True)
            self.statustext(problem, mavlink.MAV_SEVERITY_WARNING)

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """Send a STATUSTEXT to every peer (chunked past 50 characters, MAVLink 2 style)."""
        raw = text.encode("utf-8", errors="replace")
        if len(raw) <= STATUSTEXT_CHARS:
            self._send(self._enc.statustext_encode(severity, raw, 0, 0))
            return
        self._text_id = self._text_id % 65535 + 1
        chunks = [raw[i:i + STATUSTEXT_CHARS] for i in range(0, len(raw), STATUSTEXT_CHARS)]
        if len(chunks[-1]) == STATUSTEXT_CHARS:
            chunks.append(b"")  # a full last chunk needs an empty terminator
        for k, chunk in enumerate(chunks):
            self._send(self._enc.statustext_encode(severity, chunk, self._text_id, k))

    def close(self) -> None:
        """Save the signing timestamps, close the socket and any open FTP sessions."""
        if self._signing_dirty:
            self._save_signing(self._clock())
        self.ftp.close()
        self._sock.close()

    def __enter__(self) -> "GcsServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- receive -----------------------------------------------------------------------
    def _datagram(self, data: bytes, addr: tuple[str, int], now: float) -> int:
        """Handle the frames of one datagram, from its first byte; the first frame that is not admitted ends it
        (a legitimate sender's datagrams hold admitted frames only), so a datagram costs at most one SHA-256."""
        self.stats.datagrams += 1
        handled, i, n = 0, 0, len(data)
        while i < n:
            frame = next_frame(data, i)
            if frame is None:
                self.stats.malformed += n - i
                break
            i += len(frame)
            verdict = self.signing.admit(frame)
            if verdict is not Verdict.ACCEPTED:
                self._budget.charge(addr, now)
                # a HEARTBEAT of a GCS or companion (never of another autopilot: two agents would answer each
                # other for ever) signed with another key or stamped before our clock's window
                if (verdict in (Verdict.BAD_SIGNATURE, Verdict.REPLAYED) and frame[7:10] == b"\0\0\0"
                        and frame[6] != mavlink.MAV_COMP_ID_AUTOPILOT1):
                    self._note_mismatched(addr)
                if i < n:
                    self.stats.unread_frames += 1
                break
            self._signing_dirty = True
            try:
                msg = self._dec.decode(bytearray(frame))
            except Exception:  # noqa: BLE001 — any undecodable frame is counted and dropped
                self.stats.malformed += 1
                continue
            if msg is None or msg.get_type() == "BAD_DATA" or msg.get_type().startswith("UNKNOWN"):
                self.stats.malformed += 1
                continue
            self.stats.frames += 1
            self._note_peer(addr)
            try:
                self._handle(msg)
            except Exception as exc:  # noqa: BLE001 — a bad request must never stop the loop
                self.stats.malformed += 1
                self.statustext(f"internal error handling {msg.get_type()}: {exc}", mavlink.MAV_SEVERITY_ERROR)
            handled += 1
        return handled

    def _note_peer(self, addr: tuple[str, int]) -> None:
        if _remember(self._peers, addr, self._clock()):  # greet a new peer right away: a heartbeat now, not at the next 1 Hz slot
            self._due[mavlink.MAVLINK_MSG_ID_HEARTBEAT] = -math.inf
            self._next_due = -math.inf

    def _note_mismatched(self, addr: tuple[str, int]) -> None:
        """A GCS whose heartbeats carry a signature made with another key, or a timestamp more than a minute
        behind our signing clock, gets our (signed) HEARTBEAT at 1 Hz and nothing else: its operator can tell
        a wrong key from a vehicle that is not there, and a GCS with the key but a clock that lags takes up our
        timestamp from it (the signing spec's rule) and is admitted from its next frame on."""
        if addr not in self._peers:
            _remember(self._mismatched, addr, self._clock())

    def _for_us(self, target_system: int, target_component: int = 0) -> bool:
        return target_system in (0, self.config.vehicle_id) and target_component in (0, mavlink.MAV_COMP_ID_AUTOPILOT1)

    def _handle(self, msg: object) -> None:
        kind = msg.get_type()  # type: ignore[attr-defined]
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:  # type: ignore[attr-defined]
                self.last_gcs_heartbeat_s = self._clock()
        elif kind == "COMMAND_LONG":
            if self._for_us(msg.target_system, msg.target_component):  # type: ignore[attr-defined]
                self._command(msg, is_int=False)
        elif kind == "COMMAND_INT":
            if self._for_us(msg.target_system, msg.target_component):  # type: ignore[attr-defined]
                self._command(msg, is_int=True)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:  # type: ignore[attr-defined]
                now_ns = int(self.agent.vehicle_state().time_s * 1e9)
                self._send(self._enc.timesync_encode(now_ns, msg.ts1))  # type: ignore[attr-defined]
        elif kind == "PARAM_REQUEST_LIST":
            if self._for_us(msg.target_system, msg.target_component):  # type: ignore[attr-defined]
                for i in range(len(self.params)):
                    self._send_param(i)
        elif kind == "PARAM_REQUEST_READ":
            if self._for_us(msg.target_system, msg.target_component):  # type: ignore[attr-defined]
                self._param_read(msg)
        elif kind == "PARAM_SET":
            if self._for_us(msg.target_system, msg.target_component):  # type: ignore[attr-defined]
                self._param_set(msg)
        elif kind == "FILE_TRANSFER_PROTOCOL":
            if self._for_us(msg.target_system, msg.target_component):  # type: ignore[attr-defined]
                self._ftp(msg)

    # -- parameters ------------------------------------------------------------------------
    def _send_param(self, index: int) -> None:
        spec = self.params.spec(index)
        value = encode_value(spec.type, self.params.get(spec.name))
        self._send(self._enc.param_value_encode(spec.name.encode("ascii"), value, int(spec.type), len(self.params),
                                                index))

    def _param_read(self, msg: object) -> None:
        try:
            if msg.param_index >= 0:  # type: ignore[attr-defined]
                index = self.params.index_of(self.params.spec(int(msg.param_index)).name)  # type: ignore[attr-defined]
            else:
                index = self.params.index_of(msg.param_id)  # type: ignore[attr-defined]
        except ParamError:
            return  # the protocol answers unknown parameters with silence
        self._send_param(index)

    def _param_set(self, msg: object) -> None:
        name = msg.param_id  # type: ignore[attr-defined]
        if name not in self.params:
            self.statustext(f"PARAM_SET {name}: no such parameter", mavlink.MAV_SEVERITY_WARNING)
            return
        spec = self.params.spec(name)
        try:
            self.params.set(name, decode_value(spec.type, msg.param_value))  # type: ignore[attr-defined]
        except ParamError as exc:
            self.statustext(str(exc), mavlink.MAV_SEVERITY_WARNING)
        self._save_signing(self._clock())  # as after a command: a restart must not make this frame fresh again
        self._send_param(self.params.index_of(name))  # the current value either way, as the protocol says

    # -- commands ----------------------------------------------------------------------------
    def _command(self, msg: object, *, is_int: bool) -> None:
        m = msg
        params = (m.param1, m.param2, m.param3, m.param4)  # type: ignore[attr-defined]
        extra = (m.x, m.y, m.z) if is_int else (m.param5, m.param6, m.param7)  # type: ignore[attr-defined]
        sender = (m.get_srcSystem(), m.get_srcComponent())  # type: ignore[attr-defined]
        values = tuple(float(v) if not math.isnan(v) else "nan" for v in params + extra)
        key = (sender, m.command, is_int, values)  # type: ignore[attr-defined]
        now = self._clock()
        last = self._last_command
        if last is not None and last[0] == key and now - last[1] <= self.config.command_repeat_window_s:
            self._send(last[2])  # the ACK was lost: same answer, no second execution
            return
        try:
            result, reason, text = self._execute(m.command, params, extra, is_int)  # type: ignore[attr-defined]
        except Exception as exc:  # noqa: BLE001 — the agent failed while acting: say so, keep serving
            result, reason, text = mavlink.MAV_RESULT_FAILED, 0, f"internal error: {type(exc).__name__}: {exc}"
        name = mavlink.enums["MAV_RESULT"][result].name if result in mavlink.enums["MAV_RESULT"] else str(result)
        self.stats.commands[name] = self.stats.commands.get(name, 0) + 1
        if text and result != mavlink.MAV_RESULT_ACCEPTED:
            verdict = name.replace("MAV_RESULT_", "").lower()
            self.statustext(f"cmd {m.command} {verdict}: {text}", mavlink.MAV_SEVERITY_WARNING)  # type: ignore[attr-defined]
        ack = self._enc.command_ack_encode(m.command, result, 0, int(reason),  # type: ignore[attr-defined]
                                           sender[0], sender[1])
        # a repeat gets the same ACK only if this one was final: after a temporary refusal the retry is tried anew
        self._last_command = (key, now, ack) if result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED else None
        self._save_signing(now)  # a restart right after must not make this command's frame fresh again
        self._send(ack)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self._due[mavlink.MAVLINK_MSG_ID_HEARTBEAT] = -math.inf  # report the new phase right after the ACK
            self._next_due = -math.inf

    @staticmethod
    def _verdict(res: CommandResult) -> tuple[int, int, str]:
        return (mavlink.MAV_RESULT_ACCEPTED if res.accepted else mavlink.MAV_RESULT_DENIED), 0, res.reason

    def _execute(self, command: int, p: tuple, extra: tuple, is_int: bool) -> tuple[int, int, str]:
        agent = self.agent
        if command in FLIGHT_COMMANDS and agent.vehicle_state().booting:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, 0, "booting: the flight code is being prepared"
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return self._verdict(agent.arm())
            if p[0] == 0.0:
                return self._verdict(agent.disarm(force=p[1] == FORCE_MAGIC))
            return mavlink.MAV_RESULT_DENIED, 0, f"param1 must be 0 or 1, got {p[0]}"
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            alt, refused = self._takeoff_altitude(float(extra[2]))
            if refused:
                return mavlink.MAV_RESULT_DENIED, 0, refused
            return self._verdict(agent.takeoff(alt))
        if command == mavlink.MAV_CMD_NAV_LAND:
            return self._verdict(agent.land())
        if command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            return self._verdict(agent.hold())
        if command == mavlink.MAV_CMD_DO_PAUSE_CONTINUE:
            if p[0] == 0.0:
                return self._verdict(agent.hold())
            return mavlink.MAV_RESULT_DENIED, 0, "continue is not supported: send a start command with a new time"
        if command == gcslink.MAV_CMD_FF_START_TRAJECTORY:
            if not is_int:
                return mavlink.MAV_RESULT_DENIED, 0, "send this command as COMMAND_INT (x = start ms, y = CRC-32)"
            return self._start_trajectory(p, extra)
        if command == gcslink.MAV_CMD_FF_FOLLOW_OBSERVER:
            if not is_int:
                return mavlink.MAV_RESULT_DENIED, 0, "send this command as COMMAND_INT (x = start ms)"
            if self.params.get("FF_IS_LEADER") if "FF_IS_LEADER" in self.params else False:
                return mavlink.MAV_RESULT_DENIED, 0, "the leader flies its uploaded mission trajectory"
            duration = float(p[0])
            if not math.isfinite(duration) or duration <= 0.0:
                return mavlink.MAV_RESULT_DENIED, 0, f"mission duration {duration} s must be positive"
            return self._verdict(agent.start("mission", int(extra[0]) / 1000.0, duration))
        if command == gcslink.MAV_CMD_FF_SCHEDULE_TAKEOFF:
            if not is_int:
                return mavlink.MAV_RESULT_DENIED, 0, "send this command as COMMAND_INT (x = take-off ms)"
            alt, refused = self._takeoff_altitude(float(p[0]))
            if refused:
                return mavlink.MAV_RESULT_DENIED, 0, refused
            return self._verdict(agent.schedule_takeoff(int(extra[0]) / 1000.0, alt))
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not math.isfinite(p[1]):
                return mavlink.MAV_RESULT_DENIED, 0, f"interval {p[1]} is not a number of microseconds"
            return self._set_interval(_whole(p[0]), float(p[1]))
        if command in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = (_whole(p[0]) if command == mavlink.MAV_CMD_REQUEST_MESSAGE
                   else mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return self._request_message(mid)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return self._set_mode(p)
        return mavlink.MAV_RESULT_UNSUPPORTED, 0, ""

    def _takeoff_altitude(self, requested_m: float) -> tuple[float, str]:
        """The altitude (m) a take-off command asks for (NaN or ≤ 0: ``MIS_TAKEOFF_ALT``) and, if it is outside
        that parameter's limits, why it is refused; the one check of NAV_TAKEOFF and the scheduled take-off."""
        alt = requested_m
        if not math.isfinite(alt) or alt <= 0.0:
            alt = self.params.get("MIS_TAKEOFF_ALT") if "MIS_TAKEOFF_ALT" in self.params else float("nan")
        if "MIS_TAKEOFF_ALT" in self.params:
            spec = self.params.spec("MIS_TAKEOFF_ALT")
            if not spec.minimum <= alt <= spec.maximum:
                return alt, (f"take-off altitude {alt:g} m outside [{spec.minimum:g}, {spec.maximum:g}] m "
                             "(MIS_TAKEOFF_ALT)")
        return alt, ""

    def _set_mode(self, p: tuple) -> tuple[int, int, str]:
        # MAVSDK's hold() on a non-ArduPilot vehicle sends PX4's AUTO.LOITER; the PX4 modes that
        # match one of our commands are accepted as that command, the rest are refused.
        main, sub = _whole(p[1]), _whole(p[2])
        if main == PX4_MODE_AUTO and sub == PX4_AUTO_LOITER:
            return self._verdict(self.agent.hold())
        if main == PX4_MODE_AUTO and sub == PX4_AUTO_LAND:
            return self._verdict(self.agent.land())
        return mavlink.MAV_RESULT_UNSUPPORTED, 0, f"mode {main}.{sub} is not supported (hold, land or commands)"

    def _start_trajectory(self, p: tuple, extra: tuple) -> tuple[int, int, str]:
        codes = {v: k for k, v in gcslink.PHASE_CODES.items()}
        phase = codes.get(_whole(p[0]))
        if phase is None:
            return mavlink.MAV_RESULT_DENIED, 0, f"unknown phase code {p[0]}"
        if self.ftp.is_writing(gcslink.trajectory_path(phase)):
            return (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, 0,
                    f"the {phase} file is being uploaded; start it once the upload has ended")
        want = gcslink.int32_to_crc(int(extra[1]))
        have = self.staged_crc.get(phase)
        rejected = self.last_rejection.get(gcslink.trajectory_path(phase))
        if have != want:
            why = f"staged {phase} file crc {have:08x}" if have is not None else f"no {phase} file staged"
            if rejected is not None:
                return mavlink.MAV_RESULT_DENIED, int(rejected[0]), f"{why}; last upload refused: {rejected[1]}"
            reason = gcslink.UploadReason.CRC_MISMATCH if have is not None else gcslink.UploadReason.NONE_STAGED
            return mavlink.MAV_RESULT_DENIED, int(reason), f"{why}, not the requested {want:08x}"
        res = self.agent.start(phase, int(extra[0]) / 1000.0, 0.0)
        return self._verdict(res)

    def _set_interval(self, mid: int, interval_us: float) -> tuple[int, int, str]:
        if mid not in self.config.rates_hz:
            return mavlink.MAV_RESULT_DENIED, 0, f"message {mid} is not streamed"
        if interval_us < 0:
            self._intervals.pop(mid, None)
        elif interval_us == 0:
            self._intervals[mid] = 1.0 / self.config.rates_hz[mid]
        else:
            self._intervals[mid] = max(interval_us * 1e-6, 0.004)
        self._due.pop(mid, None)
        self._next_due = -math.inf
        return mavlink.MAV_RESULT_ACCEPTED, 0, ""

    def _request_message(self, mid: int) -> tuple[int, int, str]:
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_FTP
                    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
            uid = self.config.vehicle_id
            self._send(self._enc.autopilot_version_encode(caps, 0x00010000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                          0, 0, uid, [0] * 18))
            return mavlink.MAV_RESULT_ACCEPTED, 0, ""
        if mid in self.config.rates_hz:
            self._send(self._telemetry(mid, self.agent.vehicle_state()))
            return mavlink.MAV_RESULT_ACCEPTED, 0, ""
        return mavlink.MAV_RESULT_DENIED, 0, f"message {mid} is not available"

    # -- FTP and staging ---------------------------------------------------------------------
    def _ftp(self, msg: object) -> None:
        req = mavftp.decode(msg.payload)  # type: ignore[attr-defined]
        client = (msg.get_srcSystem(), msg.get_srcComponent())  # type: ignore[attr-defined]
        for reply in self.ftp.handle(client, req):
            self._send(self._enc.file_transfer_protocol_encode(0, client[0], client[1], list(reply.encode())))

    def _file_written(self, path: Path) -> None:
        if not path.name.endswith(gcslink.TRAJECTORY_SUFFIX):
            return
        ftp_path = "/" + str(path.relative_to(self.ftp.root))
        if self.agent.vehicle_state().booting:
            self.last_rejection[ftp_path] = (gcslink.UploadReason.PHASE, "the vehicle was booting; upload it again")
            self.statustext(f"{ftp_path} rejected: the vehicle is booting; upload it again once it reports STANDBY",
                            mavlink.MAV_SEVERITY_ERROR)
            return
        phase = {gcslink.trajectory_path(p): p for p in gcslink.PHASE_CODES}.get(ftp_path)
        if phase is None:  # only the phases' own paths stage: what a start or the upload guard names is what flies
            paths = " or ".join(gcslink.trajectory_path(p) for p in gcslink.PHASE_CODES)
            self.last_rejection[ftp_path] = (gcslink.UploadReason.PHASE, f"not a trajectory path (use {paths})")
            self.statustext(f"{ftp_path} rejected: trajectory files are staged from {paths} only; previous plan kept",
                            mavlink.MAV_SEVERITY_ERROR)
            return
        data = path.read_bytes()
        try:
            traj = trajfile.decode(data, expected_vehicle_id=self.config.vehicle_id, expected_phase=phase)
        except TrajectoryFileError as exc:
            reason = gcslink.REASON_BY_DECODER_CODE.get(exc.reason, gcslink.UploadReason.CORRUPT)
            self.last_rejection[ftp_path] = (reason, f"{exc.reason}: {exc.detail}")
            self.statustext(f"{ftp_path} rejected ({exc.reason}): {exc.detail}; previous plan kept",
                            mavlink.MAV_SEVERITY_ERROR)
            return
        res = self.agent.stage(traj)
        if not res.accepted:
            # beyond the vehicle's limits is a content check (CORRUPT); the rest: wrong phase, mission or role
            why = gcslink.UploadReason.CORRUPT if res.code == "limits" else gcslink.UploadReason.PHASE
            self.last_rejection[ftp_path] = (why, res.reason)
            self.statustext(f"{ftp_path} rejected: {res.reason}; previous plan kept", mavlink.MAV_SEVERITY_ERROR)
            return
        crc = gcslink.plan_crc(data)
        self.staged_crc[traj.phase] = crc
        self.last_rejection.pop(ftp_path, None)
        self.statustext(f"{traj.phase} trajectory staged: {traj.polynomial.n_segments} segments, "
                        f"{traj.polynomial.end_time_s - traj.polynomial.start_time_s:.2f} s, crc {crc:08x}")

    # -- send ------------------------------------------------------------------------------------
    def _send(self, msg: object, to: Iterable[tuple[str, int]] | None = None) -> None:
        """Sign (on a signed link) and send ``msg`` to ``to``, by default to every peer.

        A send to other addresses than the peers takes no sequence number: the peers see no gap.
        """
        self.signing.stamp(self._enc, self._wall())
        buf = msg.pack(self._enc)  # type: ignore[attr-defined]
        if to is None:
            self._enc.seq = (self._enc.seq + 1) % 256
        for peer in self._peers if to is None else to:
            try:
                self._sock.sendto(buf, peer)
                self.stats.sent += 1
            except OSError:
                pass

    def _answer_mismatched(self, now: float) -> None:
        _expire(self._mismatched, now - self.config.peer_timeout_s)
        for addr in self._peers:
            self._mismatched.pop(addr, None)
        if not self._mismatched:
            return
        self._send(self._telemetry(mavlink.MAVLINK_MSG_ID_HEARTBEAT, self.agent.vehicle_state()), self._mismatched)

    def _send_due(self, now: float) -> None:
        _expire(self._peers, now - self.config.peer_timeout_s)
        if not self._peers:
            return
        state = self.agent.vehicle_state()
        if (state.phase, state.booting) != self._last_phase:
            self._last_phase = (state.phase, state.booting)
            self._due[mavlink.MAVLINK_MSG_ID_HEARTBEAT] = -math.inf  # report a phase change at once
        nxt = math.inf
        for mid, interval in self._intervals.items():
            due = self._due.get(mid, -math.inf)
            if now >= due:
                self._send(self._telemetry(mid, state))
                due = max(due + interval, now) if math.isfinite(due) else now + interval
                self._due[mid] = due
            nxt = min(nxt, due)
        self._next_due = nxt

    def _telemetry(self, mid: int, s: VehicleState) -> object:
        boot_ms = int(max(s.time_s, 0.0) * 1000.0) & 0xFFFFFFFF
        enc = self._enc
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            airborne = s.phase not in (Phase.IDLE, Phase.ARMED)
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if s.phase != Phase.IDLE:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            status = (mavlink.MAV_STATE_BOOT if s.booting else mavlink.MAV_STATE_CRITICAL if s.failsafe else
                      mavlink.MAV_STATE_ACTIVE if airborne else mavlink.MAV_STATE_STANDBY)
            return enc.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, base,
                                        int(s.phase), status, 3)
        if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
            counters = self.signing.verifier.counters if self.signing.verifier is not None else None
            rejected = counters.rejected if counters is not None else 0
            return enc.sys_status_encode(sensors, sensors, sensors, 0, 65535, -1, -1, 0,
                                         min(self.stats.malformed, 65535), min(rejected, 65535),
                                         min(counters.bad_signature if counters else 0, 65535),
                                         min(counters.replayed if counters else 0, 65535),
                                         min(counters.unsigned if counters else 0, 65535))
        if mid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = {Phase.IDLE: mavlink.MAV_LANDED_STATE_ON_GROUND, Phase.ARMED: mavlink.MAV_LANDED_STATE_ON_GROUND,
                      Phase.TAKEOFF: mavlink.MAV_LANDED_STATE_TAKEOFF,
                      Phase.LANDING: mavlink.MAV_LANDED_STATE_LANDING}.get(s.phase, mavlink.MAV_LANDED_STATE_IN_AIR)
            return enc.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
        if mid == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
            return enc.system_time_encode(int(self._wall() * 1e6), boot_ms)
        if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v = s.position_m, s.velocity_m_s
            return enc.local_position_ned_encode(boot_ms, float(p[0]), float(p[1]), float(p[2]),
                                                 float(v[0]), float(v[1]), float(v[2]))
        q, w = s.quaternion, s.angular_velocity_rad_s
        return enc.attitude_quaternion_encode(boot_ms, float(q[0]), float(q[1]), float(q[2]), float(q[3]),
                                              float(w[0]), float(w[1]), float(w[2]), [0.0, 0.0, 0.0, 0.0])


def create_gcs_server(mission: Mission, vehicle_id: int, agent: AgentPort, *, params: ParamTable | None = None,
                      staging_dir: Path | None = None, port: int | None = None, host: str | None = None,
                      signed: bool | None = None) -> GcsServer:
    """The server of vehicle ``vehicle_id`` with the mission's defaults (what the agent process calls).

    Parameters
    ----------
    mission
        The mission (ports, keystore, signing on/off).
    vehicle_id
        This vehicle's system id.
    agent
        The vehicle behind the server.
    params
        Parameter table (default :func:`onboard.params.standard_parameters`).
    staging_dir
        FTP root (default ``$TMP/formflight-<mission>-v<id>``).
    port, host
        Override the mission's ``gcs_port`` / ``team.host``.
    signed
        Override ``mission.security.signing``.

    Raises
    ------
    ffcommon.errors.KeyFileError
        Signing is on and the key is missing or unusable.
    onboard.errors.GcsLinkError
        The port cannot be bound or the staging folder created.
    """
    member = mission.team.member(vehicle_id)
    staging = staging_dir if staging_dir is not None else (
        Path(tempfile.gettempdir()) / f"formflight-{mission.name}-v{vehicle_id}")
    config = ServerConfig(vehicle_id=vehicle_id, port=port or member.gcs_port, host=host or mission.team.host,
                          staging_dir=staging)
    table = params if params is not None else standard_parameters(mission, vehicle_id)
    return GcsServer(config, agent, table, agent_link_signing(mission, vehicle_id, enabled=signed))


# ----------------------------------------------------------------------------------------------
# Standalone runner
# ----------------------------------------------------------------------------------------------
def serve(server: GcsServer, step: Callable[[], None], period_s: float, stop: Callable[[], bool]) -> None:
    """Run ``poll`` + ``step`` every ``period_s`` (wall clock) until ``stop()``; wakes early on traffic."""
    fd = server.fileno()
    next_step = time.monotonic()
    while not stop():
        timeout = max(0.0, next_step - time.monotonic())
        select.select([fd], [], [], timeout)
        server.poll()
        if time.monotonic() >= next_step:
            step()
            next_step += period_s
            if next_step < time.monotonic():
                next_step = time.monotonic() + period_s


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--mission", "mission_path", required=True, type=click.Path(dir_okay=False), help="Mission file (TOML).")
@click.option("--id", "vehicle_id", required=True, type=int, help="Vehicle system id.")
@click.option("--port", type=int, default=None, help="UDP port (default: the mission's gcs_port of this vehicle).")
@click.option("--host", default=None, help="Address to bind (default: the mission's team host).")
@click.option("--staging", type=click.Path(file_okay=False), default=None, help="FTP staging folder.")
@click.option("--no-signing", is_flag=True, help="Serve an unsigned link whatever the mission says.")
@click.option("--time-scale", type=click.FloatRange(min=0.01, max=100.0), default=1.0, show_default=True,
              help="Vehicle seconds per wall second (stands in for a lockstep simulator's clock).")
def main(mission_path: str, vehicle_id: int, port: int | None, host: str | None, staging: str | None,
         no_signing: bool, time_scale: float) -> None:
    """Serve one agent's GCS link with a kinematic stand-in vehicle (perfect tracking)."""
    from onboard.kinematic_agent import KinematicAgent  # the runner's vehicle, not the flight code

    try:
        mission = load_mission(mission_path)
        mission.team.member(vehicle_id)
    except KeyError:
        click.echo(f"error: {mission_path}: no vehicle {vehicle_id} in team.vehicle", err=True)
        sys.exit(2)
    except FormflightError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    agent = KinematicAgent(mission, vehicle_id, clock=lambda: time.monotonic() * time_scale)
    params = standard_parameters(mission, vehicle_id)
    try:
        server = create_gcs_server(mission, vehicle_id, agent, params=params,
                                   staging_dir=Path(staging) if staging else None, port=port, host=host,
                                   signed=False if no_signing else None)
    except FormflightError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    signing = server.signing
    staging_dir = server.ftp.root
    stopping = [False]

    def stop_handler(signum: int, frame: object) -> None:
        stopping[0] = True

    signal.signal(signal.SIGTERM, stop_handler)
    signal.signal(signal.SIGINT, stop_handler)

    def step() -> None:
        agent.tick(gcs_alive=server.gcs_heartbeat_age_s() < params.get("FS_GCS_TIMEOUT"))
        for text in agent.drain_events():
            server.statustext(text)

    host_, port_ = server.address
    print(f"gcs_server: vehicle {vehicle_id} on udp {host_}:{port_} "
          f"({'signed' if signing.enabled else 'UNSIGNED'}), staging {staging_dir}", flush=True)
    try:
        serve(server, step, mission.sim.control_period_s, lambda: stopping[0])
    finally:
        server.close()


if __name__ == "__main__":
    main()
