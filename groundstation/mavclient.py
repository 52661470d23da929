"""The GCS end of wire 2: one signed MAVLink 2 link to one vehicle.

:class:`VehicleLink` talks to an agent's :mod:`onboard.gcs_server` (or any
autopilot that speaks the same standard messages) over UDP: it sends a GCS
heartbeat at 1 Hz, keeps the latest telemetry, collects STATUSTEXT (with
MAVLink 2 chunk reassembly), sends commands and waits for their
COMMAND_ACK with retries, reads and writes parameters, syncs clocks with
TIMESYNC, and uploads files by MAVLink FTP:

* each FTP request is re-sent with the same sequence number until its reply
  arrives (the server answers a repeat from its reply cache, so a lost
  reply never writes twice);
* a lost session (the agent restarted, or reset its sessions) is resumed
  with OpenFileWO at the offset reached;
* after the write session ends, the agent's ``CalcFileCRC32`` must equal
  the local CRC, otherwise the whole file is sent again (up to ``attempts``).

Every frame sent, and every frame received and admitted, is appended to a
``.tlog`` (MAVProxy/QGroundControl format: 8-byte big-endian Unix time in µs,
then the raw frame), readable with pymavlink's ``mavlogdump.py``.

Single-threaded: every blocking call pumps the socket while it waits, so
telemetry and heartbeats keep flowing during an upload.
"""

from __future__ import annotations

import math
import secrets
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import BinaryIO

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ffcommon import gcslink, mavftp
from ffcommon.mavftp import FtpErrorCode, FtpMessage, Opcode
from ffcommon.mavsign import NEW_STREAM_WINDOW, LinkSigning, Verdict, signing_timestamp, split_frames
from groundstation.errors import CommandRejected, LinkError, LinkTimeout, UploadError

MAV_STATE_WORDS = {mavlink.MAV_STATE_UNINIT: "uninitialised", mavlink.MAV_STATE_BOOT: "booting",
                   mavlink.MAV_STATE_CALIBRATING: "calibrating", mavlink.MAV_STATE_STANDBY: "standby",
                   mavlink.MAV_STATE_ACTIVE: "active", mavlink.MAV_STATE_CRITICAL: "critical (failsafe)",
                   mavlink.MAV_STATE_EMERGENCY: "emergency", mavlink.MAV_STATE_POWEROFF: "powering off",
                   mavlink.MAV_STATE_FLIGHT_TERMINATION: "flight termination"}
"""HEARTBEAT system_status in words."""
PARAM_INT32 = 6
HEARTBEAT_PERIOD_S = 1.0
MAX_STATUSTEXTS = 200
VEHICLE_RATE_WINDOW_S = 5.0
"""Telemetry time stamps kept to estimate the vehicle clock's rate (local s)."""


@dataclass(frozen=True)
class Telemetry:
    """The latest telemetry of one vehicle."""

    heartbeat_at_s: float
    """Local monotonic time of the last HEARTBEAT (s); -inf before the first."""
    phase: int
    """HEARTBEAT custom_mode: the agent's phase number (``onboard.phases.Phase``)."""
    armed: bool
    """HEARTBEAT base_mode has SAFETY_ARMED."""
    system_status: int
    """HEARTBEAT system_status (MAV_STATE)."""
    time_boot_s: float
    """Vehicle time of the last LOCAL_POSITION_NED (s)."""
    position_m: np.ndarray
    """Position, NED (m)."""
    velocity_m_s: np.ndarray
    """Velocity, NED (m/s)."""
    quaternion: np.ndarray
    """Attitude [w, x, y, z], body (FRD) to NED."""
    rejected_bad_signature: int
    """SYS_STATUS errors_count2: frames the agent dropped for a wrong signature (wrong key, forged)."""
    rejected_replayed: int
    """SYS_STATUS errors_count3: frames the agent dropped as replayed (old timestamp)."""
    rejected_unsigned: int
    """SYS_STATUS errors_count4: unsigned frames the agent dropped."""
    rejected_all: int = 0
    """SYS_STATUS errors_count1: every frame the signature check dropped (the three above and reflections of
    the vehicle's own frames)."""


@dataclass(frozen=True)
class CommandAck:
    """A COMMAND_ACK."""

    command: int
    """MAV_CMD."""
    result: int
    """MAV_RESULT."""
    reason_code: int
    """result_param2 (``ffcommon.gcslink.UploadReason`` for start commands)."""
    attempts: int
    """How many times the command was sent."""


@dataclass(frozen=True)
class UploadReport:
    """How an upload went."""

    remote_path: str
    """Path on the vehicle."""
    size_bytes: int
    """File size (bytes)."""
    crc32: int
    """FTP CRC-32 (``ffcommon.mavftp.ftp_crc32``) both sides agree on."""
    attempts: int
    """Whole-file attempts (1 when the first one verified)."""
    retransmissions: int
    """FTP requests sent again after a timeout."""
    resumes: int
    """Sessions reopened at an offset after the vehicle lost them."""
    crc_mismatches: int
    """Attempts whose remote CRC did not match (then re-sent)."""
    duration_s: float
    """Wall time of the whole upload (s)."""


@dataclass
class _Inbox:
    acks: list[object] = field(default_factory=list)
    ftp: list[FtpMessage] = field(default_factory=list)
    params: list[object] = field(default_factory=list)
    timesync: list[tuple[int, int, float]] = field(default_factory=list)


class VehicleLink:
    """MAVLink 2 link from the GCS to one vehicle.

    Parameters
    ----------
    vehicle_id
        The vehicle's system id.
    host, port
        Where the agent's server listens (``team.host``, ``member.gcs_port``).
    key
        32-byte signing key, or None for an unsigned link.
    tlog
        Path of the ``.tlog`` to append to, or None.
    request_timeout_s
        Time to wait for one reply before re-sending (s).
    retries
        Re-sends of one request before giving up.
    clock
        Monotonic clock (s).
    wall_clock
        Unix time (s): the signing clock and tlog time stamps.
    background_heartbeat
        Also send the 1 Hz GCS heartbeat from a daemon thread, so the agent's
        GCS-loss failsafe does not fire while the caller is busy with other
        vehicles (receiving still happens only in the caller's thread).
    """

    def __init__(self, vehicle_id: int, host: str, port: int, *, key: bytes | None = None,
                 tlog: Path | None = None, request_timeout_s: float = 0.25, retries: int = 10,
                 clock: Callable[[], float] = time.monotonic, wall_clock: Callable[[], float] = time.time,
                 background_heartbeat: bool = False) -> None:
        self.vehicle_id = vehicle_id
        self.remote = (host, port)
        self.request_timeout_s = request_timeout_s
        self.retries = retries
        self._clock = clock
        self._wall = wall_clock
        self.signing = LinkSigning(key, link_id=0, own_system_id=gcslink.GCS_SYSTEM_ID, unix_time_s=wall_clock())
        self.vehicle_clock_ahead_s = 0.0
        """How far the vehicle's signing timestamps run ahead of this computer's clock (s, from its last
        heartbeat); over a minute means this clock lags: the link then stamps from the vehicle's timestamps."""
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host if host.startswith("127.") else "0.0.0.0", 0))
        self._sock.setblocking(False)
        self._enc = mavlink.MAVLink(None, srcSystem=gcslink.GCS_SYSTEM_ID, srcComponent=gcslink.GCS_COMPONENT_ID)
        self.signing.configure(self._enc)
        self._dec = mavlink.MAVLink(None)
        self._dec.robust_parsing = True
        self._tlog: BinaryIO | None = open(tlog, "ab") if tlog is not None else None  # noqa: SIM115
        self._inbox = _Inbox()
        self._next_heartbeat = -math.inf
        self._ftp_seq = secrets.randbelow(0x10000)  # a fresh link must not look like a retry of an old one
        self._chunks: dict[int, list[bytes]] = {}
        self.statustexts: list[tuple[float, int, str]] = []
        """(local time, severity, text) of every STATUSTEXT, oldest first (bounded)."""
        self.datagrams_received = 0
        """UDP datagrams that arrived from anywhere (MAVLink or not)."""
        self.frames_received = 0
        """Admitted frames of this vehicle."""
        self.frames_rejected = 0
        """Frames the signature check refused (any verdict but accepted)."""
        self.time_offset_s: float | None = None
        self._vehicle_times: deque[tuple[float, float]] = deque()
        """Vehicle time minus local monotonic time (s), from :meth:`sync_time`."""
        self._telemetry = Telemetry(-math.inf, -1, False, 0, 0.0, np.zeros(3), np.zeros(3),
                                    np.array([1.0, 0.0, 0.0, 0.0]), 0, 0, 0)
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._beat: threading.Thread | None = None
        if background_heartbeat:
            self._beat = threading.Thread(target=self._beat_loop, name=f"gcs-heartbeat-{vehicle_id}", daemon=True)
            self._beat.start()

    # -- lifecycle -------------------------------------------------------------------
    def close(self) -> None:
        """Stop the heartbeat thread, close the socket and the tlog."""
        self._stop.set()
        if self._beat is not None:
            self._beat.join(2.0)
        with self._send_lock:
            self._sock.close()
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    def _beat_loop(self) -> None:
        while not self._stop.wait(0.1):
            if self._clock() >= self._next_heartbeat:
                self.send_heartbeat()

    def send_heartbeat(self) -> None:
        """Send the GCS HEARTBEAT now (it is also sent every second while the link is pumped)."""
        self._next_heartbeat = self._clock() + HEARTBEAT_PERIOD_S
        self._send(self._enc.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                              mavlink.MAV_STATE_ACTIVE, 3))

    def __enter__(self) -> "VehicleLink":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def telemetry(self) -> Telemetry:
        """The latest telemetry."""
        return self._telemetry

    def fileno(self) -> int:
        """The socket's descriptor."""
        return self._sock.fileno()

    # -- pumping ---------------------------------------------------------------------
    def pump(self, timeout_s: float = 0.0) -> None:
        """Receive what arrives within ``timeout_s`` (at least one non-blocking pass); keep the heartbeat going."""
        self._wait(lambda: False, timeout_s)

    def _wait(self, done: Callable[[], object], timeout_s: float) -> object:
        """Pump until ``done()`` returns something truthy (returned) or ``timeout_s`` passes (None)."""
        deadline = self._clock() + timeout_s
        while True:
            now = self._clock()
            if now >= self._next_heartbeat:
                self.send_heartbeat()
            wait = max(0.0, min(deadline, self._next_heartbeat) - now)
            ready, _, _ = select.select([self._sock], [], [], wait)
            if ready:
                self._drain()
            result = done()
            if result:
                return result
            if self._clock() >= deadline:
                return None

    def wait_heartbeat(self, timeout_s: float = 5.0) -> Telemetry:
        """Wait until a heartbeat of this vehicle arrives.

        Raises
        ------
        LinkTimeout
            None came within ``timeout_s`` (the message says what did arrive: :meth:`last_report`).
        """
        start = self._clock()
        seen = self._telemetry.heartbeat_at_s
        if self._wait(lambda: self._telemetry.heartbeat_at_s > seen and self._telemetry.heartbeat_at_s >= start,
                      timeout_s):
            return self._telemetry
        raise LinkTimeout(self.vehicle_id, f"no heartbeat within {timeout_s:g} s: {self.last_report()}")

    def last_report(self) -> str:
        """What this vehicle last reported, in a few words (for a time-out message): its state with the age of
        its last heartbeat, or what arrived instead of one (frames with a bad signature, unsigned or
        replayed frames, datagrams that are not its MAVLink), or that no packet arrived at all."""
        t = self._telemetry
        if t.heartbeat_at_s > -math.inf:
            state = MAV_STATE_WORDS.get(t.system_status, f"state {t.system_status}")
            return f"{state} (last heartbeat {self._clock() - t.heartbeat_at_s:.1f} s ago)" + (
                f"; {self.clock_warning()}" if self.clock_warning() else "")
        where = f"udp {self.remote[0]}:{self.remote[1]}"
        counters = self.signing.verifier.counters if self.signing.verifier is not None else None
        if counters is not None and counters.rejected:
            parts = [f"{n} {what}" for n, what in ((counters.bad_signature, "frames with a bad signature"),
                                                     (counters.unsigned, "unsigned frames"),
                                                     (counters.replayed, "replayed frames")) if n]
            return ", ".join(parts) + f" from {where}, no valid heartbeat"
        if self.frames_received:
            return f"{self.frames_received} frames from {where} but no heartbeat"
        if self.datagrams_received:
            return f"{self.datagrams_received} datagrams from {where}, none of them MAVLink 2 of vehicle {self.vehicle_id}"
        return f"no packet at all from {where}"

    def clock_warning(self) -> str:
        """A sentence when this computer's clock lags the vehicle's signing clock by over a minute, else ''.

        The vehicle refuses frames stamped more than a minute before its own
        signing clock as replays; it answers such a GCS's heartbeat with its own,
        whose timestamp this link takes up, so the link works, but every other
        GCS on this computer (QGroundControl, MAVProxy) is refused until the clock is set.
        """
        if self.vehicle_clock_ahead_s * 100_000 <= NEW_STREAM_WINDOW:
            return ""
        return (f"this computer's clock is {self.vehicle_clock_ahead_s:.0f} s behind vehicle {self.vehicle_id}'s "
                f"signing clock: frames stamped from it are older than the vehicle's last timestamp and refused as "
                f"replays; this link stamps from the vehicle's timestamps (set the clock, e.g. with NTP)")

    def _drain(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # ICMP port unreachable while the agent is not up yet
            self.datagrams_received += 1
            frames, _ = split_frames(data)
            for frame in frames:
                if self.signing.admit(frame) is not Verdict.ACCEPTED:
                    self.frames_rejected += 1
                    continue
                try:
                    msg = self._dec.decode(bytearray(frame))
                except Exception:  # noqa: BLE001 — a bad frame is dropped, never fatal
                    continue
                if msg is None or msg.get_srcSystem() != self.vehicle_id:
                    continue
                if frame[7:10] == b"\0\0\0" and self.signing.enabled:
                    stamp = int.from_bytes(frame[-12:-6], "little")
                    self.vehicle_clock_ahead_s = (stamp - signing_timestamp(self._wall())) / 100_000
                self.frames_received += 1
                self._log(frame)
                self._dispatch(msg)

    def _dispatch(self, msg: object) -> None:
        kind = msg.get_type()  # type: ignore[attr-defined]
        t = self._telemetry
        m = msg
        if kind == "HEARTBEAT" and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:  # type: ignore[attr-defined]
            self._telemetry = replace(t, heartbeat_at_s=self._clock(), phase=int(m.custom_mode),  # type: ignore[attr-defined]
                                      armed=bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),  # type: ignore[attr-defined]
                                      system_status=int(m.system_status))  # type: ignore[attr-defined]
        elif kind == "LOCAL_POSITION_NED":
            self._vehicle_times.append((self._clock(), m.time_boot_ms / 1000.0))  # type: ignore[attr-defined]
            while self._vehicle_times[-1][0] - self._vehicle_times[0][0] > VEHICLE_RATE_WINDOW_S:
                self._vehicle_times.popleft()
            self._telemetry = replace(t, time_boot_s=m.time_boot_ms / 1000.0,  # type: ignore[attr-defined]
                                      position_m=np.array([m.x, m.y, m.z]),  # type: ignore[attr-defined]
                                      velocity_m_s=np.array([m.vx, m.vy, m.vz]))  # type: ignore[attr-defined]
        elif kind == "ATTITUDE_QUATERNION":
            self._telemetry = replace(t, quaternion=np.array([m.q1, m.q2, m.q3, m.q4]))  # type: ignore[attr-defined]
        elif kind == "SYS_STATUS":
            self._telemetry = replace(t, rejected_all=int(m.errors_count1),  # type: ignore[attr-defined]
                                      rejected_bad_signature=int(m.errors_count2),  # type: ignore[attr-defined]
                                      rejected_replayed=int(m.errors_count3),  # type: ignore[attr-defined]
                                      rejected_unsigned=int(m.errors_count4))  # type: ignore[attr-defined]
        elif kind == "STATUSTEXT":
            self._statustext(int(m.severity), m._text_raw if hasattr(m, "_text_raw") else m.text.encode(),  # type: ignore[attr-defined]
                             int(m.id), int(m.chunk_seq))  # type: ignore[attr-defined]
        elif kind == "COMMAND_ACK":
            self._inbox.acks.append(m)
        elif kind == "FILE_TRANSFER_PROTOCOL":
            if m.target_system == gcslink.GCS_SYSTEM_ID:  # type: ignore[attr-defined]
                self._inbox.ftp.append(mavftp.decode(m.payload))  # type: ignore[attr-defined]
        elif kind == "PARAM_VALUE":
            self._inbox.params.append(m)
        elif kind == "TIMESYNC" and m.tc1 != 0:  # type: ignore[attr-defined]
            self._inbox.timesync.append((int(m.tc1), int(m.ts1), self._clock()))  # type: ignore[attr-defined]

    def _statustext(self, severity: int, raw: bytes, text_id: int, chunk: int) -> None:
        raw = raw.split(b"\0", 1)[0]
        if text_id == 0:
            self._add_text(severity, raw)
            return
        parts = self._chunks.setdefault(text_id, [])
        if chunk == len(parts):
            parts.append(raw)
        if len(raw) < 50 or len(parts) > 8:
            self._add_text(severity, b"".join(self._chunks.pop(text_id)))

    def _add_text(self, severity: int, raw: bytes) -> None:
        self.statustexts.append((self._clock(), severity, raw.decode("utf-8", errors="replace")))
        del self.statustexts[:-MAX_STATUSTEXTS]

    # -- sending ---------------------------------------------------------------------
    def _send(self, msg: object) -> None:
        with self._send_lock:  # the encoder's sequence number and signing clock are shared with the heartbeat thread
            if self._sock.fileno() < 0:
                return
            self.signing.stamp(self._enc, self._wall())
            buf = msg.pack(self._enc)  # type: ignore[attr-defined]
            self._enc.seq = (self._enc.seq + 1) % 256
            self._log(buf)
            try:
                self._sock.sendto(buf, self.remote)
            except OSError:
                pass  # the agent is not there yet; the retry logic decides

    def _log(self, frame: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(self._wall() * 1e6)) + bytes(frame))

    def _texts_since(self, t0: float) -> str:
        return "; ".join(text for (t, _, text) in self.statustexts if t >= t0)

    # -- commands --------------------------------------------------------------------
    def command(self, command: int, params: tuple[float, ...] = (), *, as_int: bool = False,
                x: int = 0, y: int = 0, z: float = 0.0, check: bool = True) -> CommandAck:
        """Send a command and wait for its ACK, re-sending on timeout.

        Parameters
        ----------
        command
            MAV_CMD.
        params
            param1.. (up to 7 for COMMAND_LONG, 4 for COMMAND_INT); missing ones are 0.
        as_int
            Send COMMAND_INT with ``x``, ``y``, ``z`` instead of COMMAND_LONG.
        check
            Raise :class:`CommandRejected` unless the result is ACCEPTED.

        Raises
        ------
        LinkTimeout
            No ACK after the retries.
        CommandRejected
            ``check`` and the result is not ACCEPTED.
        """
        p = (list(params) + [0.0] * 7)[:7]
        t0 = self._clock()
        self._inbox.acks.clear()
        for attempt in range(self.retries + 1):
            if as_int:
                msg = self._enc.command_int_encode(self.vehicle_id, mavlink.MAV_COMP_ID_AUTOPILOT1,
                                                   mavlink.MAV_FRAME_LOCAL_NED, command, 0, 0, *p[:4], x, y, z)
            else:
                msg = self._enc.command_long_encode(self.vehicle_id, mavlink.MAV_COMP_ID_AUTOPILOT1, command,
                                                    min(attempt, 255), *p)
            self._send(msg)

            def final_ack() -> object:
                for a in self._inbox.acks:
                    if a.command == command and a.result != mavlink.MAV_RESULT_IN_PROGRESS:  # type: ignore[attr-defined]
                        return a
                return None

            ack = self._wait(final_ack, self.request_timeout_s)
            if ack is not None:
                self._inbox.acks.clear()
                out = CommandAck(command, int(ack.result), int(ack.result_param2), attempt + 1)  # type: ignore[attr-defined]
                if check and out.result != mavlink.MAV_RESULT_ACCEPTED:
                    raise CommandRejected(self.vehicle_id, command, out.result, out.reason_code,
                                          self._texts_since(t0))
                return out
        raise LinkTimeout(self.vehicle_id, f"no COMMAND_ACK for command {command} after {self.retries + 1} sends")

    def arm(self) -> CommandAck:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM, 1)."""
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))

    def disarm(self, force: bool = False) -> CommandAck:
        """Disarm; ``force`` sends the 21196 magic that disarms in flight."""
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0 if force else 0.0))

    def takeoff(self, altitude_m: float) -> CommandAck:
        """Take off to ``altitude_m`` above ground (MAV_CMD_NAV_TAKEOFF param7)."""
        return self.command(mavlink.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, altitude_m))

    def land(self) -> CommandAck:
        """Land where the vehicle is (MAV_CMD_NAV_LAND)."""
        return self.command(mavlink.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan))

    def hold(self) -> CommandAck:
        """Hold position (MAV_CMD_DO_PAUSE_CONTINUE, 0)."""
        return self.command(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, (0.0,))

    def start_trajectory(self, phase: str, start_time_s: float, file_crc32: int) -> CommandAck:
        """Fly the staged ``phase`` file from vehicle time ``start_time_s``.

        ``file_crc32`` is :func:`ffcommon.gcslink.plan_crc` of the file meant; the agent refuses any other.
        """
        return self.command(gcslink.MAV_CMD_FF_START_TRAJECTORY, (float(gcslink.PHASE_CODES[phase]),), as_int=True,
                            x=int(round(start_time_s * 1000.0)), y=gcslink.crc_to_int32(file_crc32))

    def schedule_takeoff(self, start_time_s: float, altitude_m: float) -> CommandAck:
        """Arm and take off at vehicle time ``start_time_s`` (synchronised team start)."""
        return self.command(gcslink.MAV_CMD_FF_SCHEDULE_TAKEOFF, (float(altitude_m),), as_int=True,
                            x=int(round(start_time_s * 1000.0)))

    def follow_observer(self, start_time_s: float, duration_s: float) -> CommandAck:
        """A follower flies its observer estimate + offset from ``start_time_s`` for ``duration_s``."""
        return self.command(gcslink.MAV_CMD_FF_FOLLOW_OBSERVER, (float(duration_s),), as_int=True,
                            x=int(round(start_time_s * 1000.0)))

    # -- time ----------------------------------------------------------------------------
    def sync_time(self, samples: int = 5) -> float:
        """Estimate vehicle time − local monotonic time with TIMESYNC; keeps the lowest-RTT sample.

        Returns
        -------
        float
            The offset (s), also stored in :attr:`time_offset_s`.
        """
        best: tuple[float, float] | None = None
        for _ in range(samples):
            self._inbox.timesync.clear()
            sent_ns = int(self._clock() * 1e9)
            self._send(self._enc.timesync_encode(0, sent_ns))
            self._wait(lambda: any(ts1 == sent_ns for _, ts1, _ in self._inbox.timesync), self.request_timeout_s)
            for tc1, ts1, got in self._inbox.timesync:
                if ts1 == sent_ns:
                    rtt = got - sent_ns * 1e-9
                    offset = tc1 * 1e-9 - (sent_ns * 1e-9 + got) / 2.0
                    if best is None or rtt < best[0]:
                        best = (rtt, offset)
        if best is None:
            raise LinkTimeout(self.vehicle_id, "no TIMESYNC answer")
        self.time_offset_s = best[1]
        return best[1]

    def vehicle_rate(self) -> float:
        """Vehicle seconds per local second, from the telemetry clock (1.0 until 1 s of samples exist).

        In lockstep SITL the simulator's clock may run faster or slower than the wall clock.
        """
        if len(self._vehicle_times) < 2:
            return 1.0
        (l0, v0), (l1, v1) = self._vehicle_times[0], self._vehicle_times[-1]
        if l1 - l0 < 1.0 or v1 <= v0:
            return 1.0
        return (v1 - v0) / (l1 - l0)

    def vehicle_time_s(self) -> float:
        """Current vehicle time estimate (s).

        From the latest telemetry time stamp extrapolated at :meth:`vehicle_rate` while
        telemetry is fresh (< 1 s old); otherwise from :meth:`sync_time` (run if needed).
        """
        now = self._clock()
        if self._vehicle_times and now - self._vehicle_times[-1][0] < 1.0:
            local, vehicle = self._vehicle_times[-1]
            return vehicle + self.vehicle_rate() * (now - local)
        if self.time_offset_s is None:
            self.sync_time()
        return self._clock() + float(self.time_offset_s)  # type: ignore[arg-type]

    # -- parameters --------------------------------------------------------------------------
    @staticmethod
    def _param_value(msg: object) -> float:
        if msg.param_type == PARAM_INT32:  # type: ignore[attr-defined]
            return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])  # type: ignore[attr-defined]
        return float(msg.param_value)  # type: ignore[attr-defined]

    def _await_param(self, name: str, send: Callable[[], None]) -> object:
        for _ in range(self.retries + 1):
            self._inbox.params.clear()
            send()
            found = self._wait(lambda: next((m for m in self._inbox.params if m.param_id == name), None),  # type: ignore[attr-defined]
                               self.request_timeout_s)
            if found is not None:
                return found
        raise LinkTimeout(self.vehicle_id, f"no PARAM_VALUE for {name}")

    def get_param(self, name: str) -> float:
        """Read one parameter (value decoded by its type)."""
        m = self._await_param(name, lambda: self._send(self._enc.param_request_read_encode(
            self.vehicle_id, mavlink.MAV_COMP_ID_AUTOPILOT1, name.encode("ascii"), -1)))
        return self._param_value(m)

    def set_param(self, name: str, value: float) -> float:
        """Write one parameter and return the value the vehicle reports.

        Raises
        ------
        LinkError
            The vehicle kept a different value (refused: out of range, read-only, ...).
        """
        t0 = self._clock()
        current = self._await_param(name, lambda: self._send(self._enc.param_request_read_encode(
            self.vehicle_id, mavlink.MAV_COMP_ID_AUTOPILOT1, name.encode("ascii"), -1)))
        ptype = int(current.param_type)  # type: ignore[attr-defined]
        raw = struct.unpack("<f", struct.pack("<i", int(value)))[0] if ptype == PARAM_INT32 else float(value)
        m = self._await_param(name, lambda: self._send(self._enc.param_set_encode(
            self.vehicle_id, mavlink.MAV_COMP_ID_AUTOPILOT1, name.encode("ascii"), raw, ptype)))
        got = self._param_value(m)
        if not math.isclose(got, float(value), rel_tol=1e-6, abs_tol=1e-9):
            self.pump(0.02)
            raise LinkError(self.vehicle_id, f"parameter {name} kept {got:g}, not {value:g}: {self._texts_since(t0)}")
        return got

    def list_params(self, timeout_s: float = 3.0) -> dict[str, float]:
        """All parameters (PARAM_REQUEST_LIST, then single reads for any that were lost)."""
        self._inbox.params.clear()
        self._send(self._enc.param_request_list_encode(self.vehicle_id, mavlink.MAV_COMP_ID_AUTOPILOT1))
        out: dict[str, float] = {}
        count: int | None = None
        deadline = self._clock() + timeout_s
        while self._clock() < deadline and (count is None or len(out) < count):
            self.pump(0.02)
            for m in self._inbox.params:
                out[m.param_id] = self._param_value(m)  # type: ignore[attr-defined]
                count = int(m.param_count)  # type: ignore[attr-defined]
            self._inbox.params.clear()
        if count is None:
            raise LinkTimeout(self.vehicle_id, "no PARAM_VALUE answer to PARAM_REQUEST_LIST")
        return out

    # -- FTP ---------------------------------------------------------------------------------
    def _ftp_request(self, opcode: Opcode, *, session: int = 0, offset: int = 0, data: bytes = b"",
                     size: int | None = None, stats: list[int] | None = None) -> FtpMessage:
        self._ftp_seq = (self._ftp_seq + 1) & 0xFFFF
        req = mavftp.request(self._ftp_seq, opcode, session=session, offset=offset, data=data, size=size)
        frame = self._enc.file_transfer_protocol_encode(0, self.vehicle_id, mavlink.MAV_COMP_ID_AUTOPILOT1,
                                                        list(req.encode()))
        for attempt in range(self.retries + 1):
            if attempt and stats is not None:
                stats[0] += 1
            self._inbox.ftp.clear()
            self._send(frame)
            reply = self._wait(lambda: next((r for r in self._inbox.ftp if r.seq == (req.seq + 1) & 0xFFFF
                                             and r.req_opcode == req.opcode), None), self.request_timeout_s)
            if reply is not None:
                self._inbox.ftp.clear()
                return reply  # type: ignore[return-value]
        raise LinkTimeout(self.vehicle_id, f"no FTP reply to {opcode.name} after {self.retries + 1} sends")

    def _ftp_path_op(self, opcode: Opcode, path: str, **kw: object) -> FtpMessage:
        return self._ftp_request(opcode, data=path.encode("utf-8"), **kw)  # type: ignore[arg-type]

    def remote_crc32(self, path: str) -> int:
        """The vehicle's CalcFileCRC32 of ``path`` (FTP CRC variant)."""
        reply = self._ftp_path_op(Opcode.CALC_FILE_CRC32, path)
        if reply.opcode != Opcode.ACK or len(reply.data) < 4:
            why = reply.error.name if reply.error else "bad reply"
            raise UploadError(self.vehicle_id, f"CalcFileCRC32 {path}: {why}")
        return int.from_bytes(reply.data[:4], "little")

    def list_directory(self, path: str) -> list[tuple[str, bool, int]]:
        """Entries of a remote folder as (name, is_dir, size)."""
        out: list[tuple[str, bool, int]] = []
        while True:
            reply = self._ftp_path_op(Opcode.LIST_DIRECTORY, path, offset=len(out))
            if reply.opcode == Opcode.NAK:
                if reply.error == FtpErrorCode.EOF:
                    return out
                raise LinkError(self.vehicle_id, f"ListDirectory {path}: {reply.error.name if reply.error else 'NAK'}")
            got = 0
            for entry in reply.data.split(b"\0"):
                if not entry:
                    continue
                got += 1
                kind, rest = entry[:1], entry[1:].decode("utf-8", errors="replace")
                if kind == b"F":
                    name, _, size = rest.partition("\t")
                    out.append((name, False, int(size or 0)))
                elif kind == b"D":
                    out.append((rest, True, 0))
                else:
                    out.append(("", False, 0))
            if got == 0:
                return out

    def download(self, path: str) -> bytes:
        """Read a remote file (OpenFileRO + ReadFile)."""
        reply = self._ftp_path_op(Opcode.OPEN_FILE_RO, path)
        if reply.opcode != Opcode.ACK:
            raise LinkError(self.vehicle_id, f"OpenFileRO {path}: {reply.error.name if reply.error else 'NAK'}")
        session, size = reply.session, int.from_bytes(reply.data[:4], "little")
        data = bytearray()
        try:
            while len(data) < size:
                r = self._ftp_request(Opcode.READ_FILE, session=session, offset=len(data), size=mavftp.MAX_DATA)
                if r.opcode != Opcode.ACK or not r.data:
                    break
                data += r.data
        finally:
            self._ftp_request(Opcode.TERMINATE_SESSION, session=session)
        return bytes(data)

    def upload(self, data: bytes, remote_path: str, *, attempts: int = 3) -> UploadReport:
        """Write ``data`` to ``remote_path`` and verify it with the vehicle's CRC-32.

        Raises
        ------
        UploadError
            The file could not be written and verified within ``attempts``.
        LinkTimeout
            The vehicle stopped answering.
        """
        t0 = self._clock()
        local_crc = mavftp.ftp_crc32(data)
        stats = [0, 0, 0]  # retransmissions, resumes, crc mismatches
        last_problem = ""
        for attempt in range(1, attempts + 1):
            try:
                self._write_file(data, remote_path, stats)
            except UploadError as exc:
                last_problem = exc.problem
                continue
            remote_crc = self.remote_crc32(remote_path)
            if remote_crc == local_crc:
                return UploadReport(remote_path, len(data), local_crc, attempt, stats[0], stats[1], stats[2],
                                    self._clock() - t0)
            stats[2] += 1
            last_problem = f"CRC mismatch (vehicle {remote_crc:08x}, local {local_crc:08x})"
            self._add_text(mavlink.MAV_SEVERITY_WARNING, f"gcs: {remote_path} {last_problem}; re-sending".encode())
        raise UploadError(self.vehicle_id, f"upload of {remote_path} failed after {attempts} attempts: {last_problem}")

    def _open_for_write(self, path: str, create: bool) -> tuple[int, int]:
        op = Opcode.CREATE_FILE if create else Opcode.OPEN_FILE_WO
        reply = self._ftp_path_op(op, path)
        if reply.opcode != Opcode.ACK:
            raise UploadError(self.vehicle_id, f"{op.name} {path}: {reply.error.name if reply.error else 'NAK'}")
        size = int.from_bytes(reply.data[:4], "little") if len(reply.data) >= 4 else 0
        return reply.session, size

    def _write_file(self, data: bytes, path: str, stats: list[int]) -> None:
        session, _ = self._open_for_write(path, create=True)
        retx = [0]
        offset = 0
        try:
            while offset < len(data):
                chunk = data[offset:offset + mavftp.MAX_DATA]
                reply = self._ftp_request(Opcode.WRITE_FILE, session=session, offset=offset, data=chunk, stats=retx)
                if reply.opcode == Opcode.NAK and reply.error == FtpErrorCode.INVALID_SESSION:
                    session, _ = self._open_for_write(path, create=False)  # resume where we were
                    stats[1] += 1
                    continue
                if reply.opcode != Opcode.ACK:
                    raise UploadError(self.vehicle_id, f"WriteFile {path} @ {offset}: "
                                                       f"{reply.error.name if reply.error else 'NAK'}")
                offset += len(chunk)
            reply = self._ftp_request(Opcode.TERMINATE_SESSION, session=session, stats=retx)
            if reply.opcode != Opcode.ACK:
                why = reply.error.name if reply.error else "NAK"
                raise UploadError(self.vehicle_id, f"TerminateSession {path}: {why}")
        finally:
            stats[0] += retx[0]

    def upload_trajectory(self, data: bytes, phase: str, *, attempts: int = 3) -> UploadReport:
        """Upload a trajectory file to ``/traj/<phase>.fftj``; the agent stages it if its checks pass."""
        return self.upload(data, gcslink.trajectory_path(phase), attempts=attempts)
