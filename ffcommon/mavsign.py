"""MAVLink 2 message signing: keys, frames, and a verifier that a forger cannot disturb.

Shared by both ends of wire 2 (the agent's server and the GCS client). Pure
logic except :func:`read_signing_key` / :func:`write_signing_key`.

The MAVLink 2 signing specification (mavlink.io, "Message signing"):
a signed frame carries, after its CRC, a 13-byte block
``link_id (u8) | timestamp (u48, 10 µs units since 2015-01-01 UTC) |
signature (6 bytes)`` with ``signature = SHA-256(key ‖ frame up to and
including the timestamp)[:6]``. A receiver keeps the last timestamp of every
stream ``(link_id, system id, component id)`` and rejects a packet whose
timestamp is not newer; a new stream is accepted only if its timestamp is
less than one minute behind the receiver's own clock.

Why not pymavlink's own check: ``MAVLink.check_signature`` records a
stream's timestamp *before* it checks the signature, so one forged packet
with a far-future timestamp would make every later legitimate packet look
replayed. :class:`SignatureVerifier` only ever updates its state from
packets whose signature is valid.

The verifier's clock starts at the wall clock, never at 0 (the spec's rule:
initialise from the clock, never go backwards), and :class:`SigningStateFile`
keeps it, with every stream's last timestamp, across restarts: a frame
captured before a restart is as stale after it as it was before.

Cheap checks come before SHA-256, so a flood of forged frames costs little:
a frame that claims the receiver's own system id (a reflection of what it
sent) and a frame whose timestamp is already too old are refused without
hashing (a HEARTBEAT is hashed anyway, so that a ground station can be told
whether its key or its clock is wrong).

Key files (layout of the mission keystore, ``mission.security.keystore``)::

    <keystore>/mavlink/vehicle_<id>.key    64 hex digits (the 32-byte key) and a newline, mode 0600
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
import struct
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from ffcommon.errors import KeyFileError

KEY_BYTES = 32
SIGNATURE_BLOCK_BYTES = 13
"""link id (1) + timestamp (6) + signature (6)."""
IFLAG_SIGNED = 0x01
STX_V1 = 0xFE
STX_V2 = 0xFD
EPOCH_2015_UNIX_S = 1420070400
NEW_STREAM_WINDOW = 60 * 100_000
"""A new stream may lag the local clock by at most one minute (10 µs units)."""
MAX_STREAMS = 256
"""Streams remembered; only validly signed packets create one, so only key holders fill it."""


def signing_timestamp(unix_time_s: float) -> int:
    """The signing clock: 10 µs units since 2015-01-01 00:00 UTC, for a Unix time in seconds."""
    return max(0, int((unix_time_s - EPOCH_2015_UNIX_S) * 100_000))


def signing_key_path(keystore: Path, vehicle_id: int) -> Path:
    """Where vehicle ``vehicle_id``'s MAVLink signing key lives in ``keystore``."""
    return Path(keystore) / "mavlink" / f"vehicle_{vehicle_id}.key"


def signing_state_path(keystore: Path, vehicle_id: int) -> Path:
    """Where vehicle ``vehicle_id``'s agent keeps its signing timestamps across restarts."""
    return Path(keystore) / "mavlink" / f"vehicle_{vehicle_id}.timestamps"


def read_signing_key(path: Path) -> bytes:
    """Load a 32-byte key written by :func:`write_signing_key`.

    Raises
    ------
    KeyFileError
        The file is missing, readable by group/others, or not 64 hex digits.
    """
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise KeyFileError(path, "no such key file (generate keys with `gcs keys MISSION --out DIR`)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(path, f"cannot read key file: {exc}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(path, f"key file is accessible by group/others (mode {stat.S_IMODE(mode):o}); chmod 600 it")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise KeyFileError(path, "key file must hold 64 hexadecimal digits") from None
    if len(key) != KEY_BYTES:
        raise KeyFileError(path, f"key is {len(key)} bytes, expected {KEY_BYTES}")
    return key


def write_signing_key(path: Path, key: bytes, *, force: bool = False) -> None:
    """Write ``key`` as hex with mode 0600 (its folder 0700).

    Raises
    ------
    KeyFileError
        The file exists and ``force`` is false, or the key is not 32 bytes.
    """
    path = Path(path)
    if len(key) != KEY_BYTES:
        raise KeyFileError(path, f"key is {len(key)} bytes, expected {KEY_BYTES}")
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(path.parent, 0o700)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise KeyFileError(path, "key file exists; pass --force to overwrite it") from None
    with os.fdopen(fd, "w", encoding="ascii") as fh:
        fh.write(key.hex() + "\n")
    os.chmod(path, 0o600)


def frame_length(buf: bytes | bytearray | memoryview, start: int) -> int:
    """Length of the MAVLink frame beginning at ``buf[start]`` (0 if ``buf[start]`` is no start marker)."""
    stx = buf[start]
    if stx == STX_V2:
        if start + 3 > len(buf):
            return 0
        return buf[start + 1] + 12 + (SIGNATURE_BLOCK_BYTES if buf[start + 2] & IFLAG_SIGNED else 0)
    if stx == STX_V1:
        if start + 2 > len(buf):
            return 0
        return buf[start + 1] + 8
    return 0


def next_frame(datagram: bytes, start: int) -> bytes | None:
    """The complete MAVLink frame that begins at ``datagram[start]`` (not yet CRC-checked), or None.

    MAVLink over UDP carries whole frames, back to back from the first byte
    of a datagram (PX4, MAVProxy, QGroundControl and MAVSDK all send so), so
    a receiver reads frames from byte 0 and gives up on the datagram at the
    first byte that does not begin a complete frame: no byte-by-byte search
    for a start marker, which would let one datagram of junk cost thousands
    of steps.
    """
    length = frame_length(datagram, start) if start < len(datagram) else 0
    if not length or start + length > len(datagram):
        return None
    return bytes(datagram[start:start + length])


def split_frames(datagram: bytes) -> tuple[list[bytes], int]:
    """Cut one UDP datagram into MAVLink frames (:func:`next_frame` rules).

    Returns
    -------
    frames, junk
        Complete frames in order (not yet CRC-checked) and the number of bytes
        from the first one that begins no complete frame to the end.
    """
    frames: list[bytes] = []
    i, n = 0, len(datagram)
    while i < n:
        frame = next_frame(datagram, i)
        if frame is None:
            return frames, n - i
        frames.append(frame)
        i += len(frame)
    return frames, 0


def frame_ids(frame: bytes) -> tuple[int, int, int]:
    """``(system id, component id, message id)`` of a frame (v1 or v2)."""
    if frame[0] == STX_V2:
        return frame[5], frame[6], frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[3], frame[4], frame[5]


def compute_signature(key: bytes, signed_part: bytes) -> bytes:
    """The 6-byte signature of ``signed_part`` (frame up to and including the timestamp)."""
    return hashlib.sha256(key + signed_part).digest()[:6]


def sign_frame(key: bytes, unsigned_frame: bytes, link_id: int, timestamp: int) -> bytes:
    """Sign a MAVLink 2 frame built without the signed flag (used by tests and tools).

    The signed flag is part of the CRC, so the CRC is not touched here: the
    frame must already have been packed with ``incompat_flags`` bit 0 set.
    """
    head = unsigned_frame + struct.pack("<BQ", link_id, timestamp)[:7]
    return head + compute_signature(key, head)


class Verdict(Enum):
    """What the verifier made of one frame."""

    ACCEPTED = "accepted"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAYED = "replayed"
    REFLECTED = "reflected"


@dataclass
class SigningCounters:
    """Counts of frames by verdict since start (mutable, owned by one verifier)."""

    accepted: int = 0
    """Validly signed and fresh."""
    unsigned: int = 0
    """No signature block (MAVLink 1 or unsigned MAVLink 2)."""
    bad_signature: int = 0
    """Signature does not match the key (wrong key or forged)."""
    replayed: int = 0
    """A timestamp that is not newer than the stream's last one, or a new stream more than a minute behind the
    local clock (refused before the signature is computed, except for HEARTBEATs)."""
    reflected: int = 0
    """Frames that claim the receiver's own system id: what it sent, sent back (refused before any hashing)."""
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    """Last accepted timestamp per (link id, system id, component id)."""

    @property
    def rejected(self) -> int:
        """All rejected frames."""
        return self.unsigned + self.bad_signature + self.replayed + self.reflected


class SignatureVerifier:
    """Checks incoming frames against one key, per the MAVLink 2 signing rules.

    Parameters
    ----------
    key
        The 32-byte secret.
    own_system_id
        The receiver's own MAVLink system id: frames that claim it are refused as reflected (None: no such check).
    unix_time_s
        The wall clock at start (s since 1970; default now): the local signing clock starts there.
    """

    def __init__(self, key: bytes, *, own_system_id: int | None = None, unix_time_s: float | None = None) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"signing key must be {KEY_BYTES} bytes, got {len(key)}")
        self._key = bytes(key)
        self.own_system_id = own_system_id
        """Frames from this system id are reflections (None: not checked)."""
        self.counters = SigningCounters()
        self.local_timestamp = signing_timestamp(time.time() if unix_time_s is None else unix_time_s)
        """Highest timestamp seen or set (10 µs units), from the wall clock at start; new streams may lag it by
        one minute."""

    def observe_local_time(self, timestamp: int) -> None:
        """Advance the local signing clock (from the wall clock or our own sent packets)."""
        self.local_timestamp = max(self.local_timestamp, timestamp)

    def restore(self, local_timestamp: int, streams: dict[tuple[int, int, int], int]) -> None:
        """Take up a saved state (:class:`SigningStateFile`): the clock and stream timestamps only move forward."""
        self.observe_local_time(local_timestamp)
        known = self.counters.streams
        for stream, timestamp in streams.items():
            known[stream] = max(known.get(stream, 0), timestamp)
        while len(known) > MAX_STREAMS:
            known.pop(min(known, key=known.__getitem__))

    def check(self, frame: bytes) -> Verdict:
        """Verify one complete frame; only a valid, fresh signature changes any state.

        The order keeps a flood cheap: unsigned and reflected frames, then
        stale timestamps (of any message but HEARTBEAT), are refused before
        the SHA-256 is computed; a refusal before hashing changes no state either.
        """
        c = self.counters
        if frame[0] != STX_V2 or not frame[2] & IFLAG_SIGNED or len(frame) < 12 + SIGNATURE_BLOCK_BYTES:
            c.unsigned += 1
            return Verdict.UNSIGNED
        if frame[5] == self.own_system_id:
            c.reflected += 1
            return Verdict.REFLECTED
        timestamp = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-13], frame[5], frame[6])
        last = c.streams.get(stream)
        stale = (timestamp <= last) if last is not None else (timestamp + NEW_STREAM_WINDOW < self.local_timestamp)
        heartbeat = frame[7:10] == b"\0\0\0"
        if stale and not heartbeat:
            c.replayed += 1
            return Verdict.REPLAYED
        if not hmac.compare_digest(compute_signature(self._key, frame[:-6]), frame[-6:]):
            c.bad_signature += 1
            return Verdict.BAD_SIGNATURE
        if stale:
            c.replayed += 1
            return Verdict.REPLAYED
        if last is None and len(c.streams) >= MAX_STREAMS:
            c.streams.pop(min(c.streams, key=c.streams.__getitem__))
        c.streams[stream] = timestamp
        self.local_timestamp = max(self.local_timestamp, timestamp)
        c.accepted += 1
        return Verdict.ACCEPTED


class SigningStateFile:
    """The signing clock and stream timestamps of one receiver, kept in a small file across restarts.

    The MAVLink signing spec asks a system to keep its timestamp across
    restarts so that it never goes backwards; keeping every stream's last
    timestamp as well makes a frame captured before a restart stale after it
    (the one-minute window for new streams would otherwise take it). The file
    is JSON, written to a temporary name and renamed (a crash leaves the old
    or the new state, never half of one), mode 0600.

    Parameters
    ----------
    path
        The file (its folder must exist; typically the keystore's ``mavlink`` folder).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def load(self) -> tuple[int, dict[tuple[int, int, int], int]]:
        """The saved clock and streams; ``(0, {})`` when there is no file.

        Raises
        ------
        KeyFileError
            The file exists but cannot be read or is not a state written by :meth:`save`.
        """
        try:
            data = json.loads(self.path.read_text(encoding="ascii"))
            local = int(data["local_timestamp"])
            streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in data["streams"]}
        except FileNotFoundError:
            return 0, {}
        except (OSError, UnicodeDecodeError) as exc:
            raise KeyFileError(self.path, f"cannot read the signing timestamps: {exc}") from None
        except (ValueError, KeyError, TypeError):
            raise KeyFileError(self.path, "not a signing-timestamp file (delete it to start from the clock)") from None
        return local, streams

    def save(self, verifier: SignatureVerifier) -> None:
        """Write the verifier's clock and streams.

        Raises
        ------
        OSError
            The folder is not writable.
        """
        body = json.dumps({"local_timestamp": verifier.local_timestamp,
                           "streams": [[*k, t] for k, t in verifier.counters.streams.items()]})
        tmp = self.path.with_name(self.path.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(body)
        os.replace(tmp, self.path)


class LinkSigning:
    """Signing at one end of a link: verify what arrives, sign what leaves.

    Parameters
    ----------
    key
        The 32-byte key, or None for an unsigned link (everything admitted, nothing signed).
    link_id
        Our link id in outgoing signatures.
    own_system_id
        Our own system id: incoming frames that claim it are reflections and refused.
    state_file
        Where the verifier's clock and streams are kept across restarts (None: the clock alone).
    unix_time_s
        The wall clock at start (default now), where the verifier's clock starts.

    Raises
    ------
    KeyFileError
        ``state_file`` exists but is not readable or not a state file.
    """

    def __init__(self, key: bytes | None, link_id: int = 0, *, own_system_id: int | None = None,
                 state_file: SigningStateFile | None = None, unix_time_s: float | None = None) -> None:
        self.key = key
        self.link_id = link_id
        self.verifier = (SignatureVerifier(key, own_system_id=own_system_id, unix_time_s=unix_time_s)
                         if key is not None else None)
        self.state_file = state_file if self.verifier is not None else None
        if self.verifier is not None and self.state_file is not None:
            self.verifier.restore(*self.state_file.load())

    def save_state(self) -> str | None:
        """Write the verifier's state to :attr:`state_file` (if any); the reason when that failed, else None."""
        if self.verifier is None or self.state_file is None:
            return None
        try:
            self.state_file.save(self.verifier)
        except OSError as exc:
            return f"cannot save the signing timestamps to {self.state_file.path}: {exc.strerror or exc}"
        return None

    @property
    def enabled(self) -> bool:
        """Whether the link is signed."""
        return self.verifier is not None

    def admit(self, frame: bytes) -> Verdict:
        """Verdict on an incoming frame (always ACCEPTED on an unsigned link)."""
        if self.verifier is None:
            return Verdict.ACCEPTED
        return self.verifier.check(frame)

    def configure(self, mav: object) -> None:
        """Make a pymavlink ``MAVLink`` encoder sign what it packs (used only to send, never to decode)."""
        if self.key is None:
            return
        signing = mav.signing  # type: ignore[attr-defined]
        signing.secret_key = self.key
        signing.link_id = self.link_id
        signing.sign_outgoing = True

    def stamp(self, mav: object, unix_time_s: float) -> None:
        """Move the encoder's signing timestamp to at least the wall clock (the spec's monotonic clock)."""
        if self.verifier is None:
            return
        now = signing_timestamp(unix_time_s)
        signing = mav.signing  # type: ignore[attr-defined]
        signing.timestamp = max(signing.timestamp, now, self.verifier.local_timestamp)
        self.verifier.observe_local_time(now)
