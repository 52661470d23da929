"""The simulator's HIL endpoint: one UDP port per vehicle.

simlink binds ``team.member(i).hil_port`` on ``team.host`` for every
vehicle. The first address a valid frame comes from on a vehicle's port
(the agent's hello) becomes that vehicle's peer for the whole run: the
simulator answers only there, and datagrams from any other address are
refused unread and counted (:attr:`PortStats.refused`), so a second process
cannot fly the vehicle. Optionally a copy of every
vehicle's HEARTBEAT and low-rate HIL_STATE_QUATERNION goes to extra
"monitor" endpoints (a ground-station tool such as MAVSDK or MAVProxy
listening with ``udpin``). The wire format is :mod:`ffcommon.hilwire`.

This module only moves bytes: the stepping logic is :mod:`simlink.lockstep`.
"""

from __future__ import annotations

import errno
import select
import socket
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import NamedTuple

import numpy as np

from ffcommon.hilwire import ActuatorCommand, WireStats
from simlink.errors import SimError
from simlink.hilpack import ActuatorDatagramDecoder

_RCVBUF_BYTES = 1 << 20
_MAX_DATAGRAM = 65535


class EndpointError(SimError, OSError):
    """A HIL port cannot be opened (in use, bad host).

    Attributes
    ----------
    address
        ``(host, port)`` that failed.
    """

    def __init__(self, address: tuple[str, int], problem: str) -> None:
        self.address = address
        super().__init__(f"cannot open HIL port {address[0]}:{address[1]}: {problem}")


class PortStats:
    """Counters of one vehicle port (mutable)."""

    def __init__(self, decoder: ActuatorDatagramDecoder) -> None:
        self._decoder = decoder
        self.sent = 0
        """Datagrams sent to the agent."""
        self.unsent = 0
        """Datagrams not sent because no agent address was known yet, or the send failed."""
        self.peer: tuple[str, int] | None = None
        """The first address a valid frame came from: the vehicle's agent, for the whole run (where the
        simulator answers, the only address it reads)."""
        self.refused = 0
        """Datagrams refused because they came from another address than :attr:`peer`."""

    @property
    def wire(self) -> WireStats:
        """Receive counters of the MAVLink parser (garbage, bad CRC, ...), a snapshot."""
        return self._decoder.stats()


class Arrival(NamedTuple):
    """What one receive pass found on one vehicle port (a named tuple: several per period)."""

    vehicle_id: int
    """The port's vehicle."""
    commands: tuple[ActuatorCommand, ...]
    """HIL_ACTUATOR_CONTROLS frames, in arrival order."""
    valid_frames: int
    """Valid frames of any known message (a HEARTBEAT counts as a hello)."""


class HilEndpoint:
    """UDP sockets of all vehicle ports.

    Parameters
    ----------
    host
        Address to bind (``team.host``).
    ports
        Vehicle id → UDP port.
    monitors
        Extra ``(host, port)`` destinations for heartbeats and low-rate state.

    Raises
    ------
    EndpointError
        If a port cannot be bound.
    """

    def __init__(self, host: str, ports: Mapping[int, int], monitors: Iterable[tuple[str, int]] = ()) -> None:
        self._socks: dict[int, socket.socket] = {}
        self._by_fd: dict[int, tuple[int, socket.socket, ActuatorDatagramDecoder]] = {}
        # receive_rows() per fd: vehicle id, bound recvfrom_into, bound decoder, command rows, stats
        self._lean: dict[int, tuple[int, Callable, Callable, np.ndarray, PortStats]] = {}
        self._buf = np.zeros(_MAX_DATAGRAM, dtype=np.uint8)
        self._sender_ids: tuple[int, ...] | None = None
        self._senders: list[tuple[Callable, PortStats]] = []
        self.stats: dict[int, PortStats] = {}
        """Per-vehicle counters."""
        self._poll = select.poll()
        self.monitors: tuple[tuple[str, int], ...] = tuple(monitors)
        """Monitor destinations."""
        try:
            for vid, port in ports.items():
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._socks[vid] = s
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
                try:
                    s.bind((host, port))
                except OSError as exc:
                    raise EndpointError((host, port), exc.strerror or str(exc)) from None
                s.setblocking(False)
                dec = ActuatorDatagramDecoder()
                self._by_fd[s.fileno()] = (vid, s, dec)
                self.stats[vid] = PortStats(dec)
                self._lean[s.fileno()] = (vid, s.recvfrom_into, dec.decode_array, dec.commands, self.stats[vid])
                self._poll.register(s.fileno(), select.POLLIN)
            self._monitor_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._monitor_sock.setblocking(False)
        except BaseException:
            self.close()
            raise

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        """Vehicles with a port."""
        return tuple(self._socks)

    def address(self, vehicle_id: int) -> tuple[str, int]:
        """The bound ``(host, port)`` of a vehicle."""
        return self._socks[vehicle_id].getsockname()

    def send(self, vehicle_id: int, datagram: bytes) -> bool:
        """Send ``datagram`` to the vehicle's agent; False if no agent is known yet or the send failed."""
        st = self.stats[vehicle_id]
        if st.peer is None:
            st.unsent += 1
            return False
        try:
            self._socks[vehicle_id].sendto(datagram, st.peer)
        except OSError:
            # a full buffer or an agent whose port vanished (ICMP refused): lockstep sees it as silence
            st.unsent += 1
            return False
        st.sent += 1
        return True

    def send_batch(self, vehicle_ids: Sequence[int], datagrams: Iterable[bytes | memoryview]) -> None:
        """:meth:`send` of ``datagrams[i]`` to ``vehicle_ids[i]`` for every i (the lockstep loop's path).

        Same counters and failure handling as :meth:`send`; the per-vehicle lookups are
        done once per ``vehicle_ids`` object, not per datagram.
        """
        if vehicle_ids is not self._sender_ids:
            self._senders = [(self._socks[v].sendto, self.stats[v]) for v in vehicle_ids]
            self._sender_ids = vehicle_ids
        for (sendto, st), datagram in zip(self._senders, datagrams):
            peer = st.peer
            if peer is None:
                st.unsent += 1
                continue
            try:
                sendto(datagram, peer)
            except OSError:
                # a full buffer or an agent whose port vanished (ICMP refused): lockstep sees it as silence
                st.unsent += 1
                continue
            st.sent += 1

    def send_monitors(self, datagram: bytes) -> None:
        """Send ``datagram`` to every monitor endpoint (errors are ignored: monitors are optional)."""
        for dest in self.monitors:
            try:
                self._monitor_sock.sendto(datagram, dest)
            except OSError:
                pass

    def receive(self, timeout_s: float) -> list[Arrival]:
        """Wait up to ``timeout_s`` for datagrams, then read one datagram from every readable port.

        One datagram per port and call: the next call's ``poll`` returns at
        once if more are queued, and no call ends in a costly would-block
        exception. Returns an empty list on timeout. Malformed datagrams, and
        datagrams from another address than the port's bound peer, are counted
        in :attr:`stats` and never raise.
        """
        return [Arrival(vid, tuple(ActuatorCommand(int(r[0]), (r[1], r[2], r[3], r[4]), r[5] > 0.0, r[6] > 0.0,
                                                   int(r[7])) for r in rows), n)
                for vid, rows, n in self._read_ready(timeout_s)]

    def receive_rows(self, timeout_s: float) -> list[tuple[int, list[list[float]]]]:
        """:meth:`receive` without the per-command objects (the lockstep loop's path).

        Same waiting, reading, peer and counter rules as :meth:`receive`; returns
        ``(vehicle_id, rows)`` per port that got a valid frame, ``rows`` being the
        HIL_ACTUATOR_CONTROLS of the datagram in arrival order as lists
        ``[time_us, u1, u2, u3, u4, armed, lockstep, system id]`` (floats, the
        rows of :attr:`simlink.hilpack.ActuatorDatagramDecoder.commands`).
        """
        return [(vid, rows) for vid, rows, _ in self._read_ready(timeout_s)]

    def _read_ready(self, timeout_s: float) -> list[tuple[int, list[list[float]], int]]:
        """Wait up to ``timeout_s``, read one datagram per readable port: ``(vehicle_id, command rows, valid
        frames)`` for each that held a valid frame."""
        ready = self._poll.poll(max(0.0, timeout_s) * 1000.0)
        out: list[tuple[int, list[list[float]], int]] = []
        buf = self._buf
        lean = self._lean
        for fd, _ in ready:
            vid, recvfrom_into, decode, rows, st = lean[fd]
            try:
                size, addr = recvfrom_into(buf)
            except BlockingIOError:
                continue
            except OSError as exc:
                # ICMP port-unreachable from an earlier send to a vanished agent
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                raise
            peer = st.peer
            if peer is None:
                k, n = decode(buf[:size])
                if n:
                    st.peer = addr  # the hello: bound for the run
            elif addr == peer:
                k, n = decode(buf[:size])
            else:
                st.refused += 1
                continue
            if n:
                out.append((vid, rows[:k].tolist(), n))
        return out

    def close(self) -> None:
        """Close every socket (idempotent)."""
        for s in self._socks.values():
            s.close()
        self._socks.clear()
        self._by_fd.clear()
        self._lean.clear()
        self._senders = []
        self._sender_ids = None
        ms = getattr(self, "_monitor_sock", None)
        if ms is not None:
            ms.close()

    def __enter__(self) -> HilEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def parse_endpoint(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` → ``(host, port)``.

    Raises
    ------
    ValueError
        Naming what is wrong.
    """
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"port must be a number in {text!r}") from None
    if not 1 <= p <= 65535:
        raise ValueError(f"port {p} out of range 1..65535 in {text!r}")
    return host, p
