"""MAVLink FTP payload codec (the encoding PX4, QGroundControl, MAVSDK and pymavlink use).

Pure logic, shared by the agent's FTP server and the GCS client. The
``FILE_TRANSFER_PROTOCOL.payload`` (251 bytes) carries::

    0  u16 seq_number   4  u8 size          6 u8 burst_complete   8  u32 offset
    2  u8  session      5  u8 req_opcode    7 u8 padding          12 data[239]
    3  u8  opcode

A reply carries ``seq_number = request seq + 1``, ``opcode`` ACK or NAK and
``req_opcode`` = the request's opcode. A NAK's data is the error code (and
an errno for ``FAIL_ERRNO``). ``CalcFileCRC32`` answers with the CRC-32
variant of PX4/MAVSDK: the IEEE polynomial, reflected, initial value 0 and no
final inversion (:func:`ftp_crc32`), not zlib's.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum

PAYLOAD_BYTES = 251
HEADER_BYTES = 12
MAX_DATA = PAYLOAD_BYTES - HEADER_BYTES
"""239 data bytes per message."""
_HEADER = struct.Struct("<HBBBBBxI")


class Opcode(IntEnum):
    """FTP opcodes."""

    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    ACK = 128
    NAK = 129


class FtpErrorCode(IntEnum):
    """NAK error codes (first data byte of a NAK)."""

    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


@dataclass(frozen=True)
class FtpMessage:
    """One decoded FTP payload."""

    seq: int
    """Sequence number (u16, wraps)."""
    session: int
    """Session id."""
    opcode: int
    """:class:`Opcode` value (kept as int: a peer may send unknown ones)."""
    size: int
    """Declared length of :attr:`data` in bytes (or, for some requests, of the path)."""
    req_opcode: int
    """In replies: the request's opcode."""
    burst_complete: int
    """In burst replies: 1 on the last packet of a burst."""
    offset: int
    """File offset (bytes) or directory entry index."""
    data: bytes
    """The data bytes actually used (``size`` of them, clipped to what arrived)."""

    def encode(self) -> bytes:
        """The 251-byte payload."""
        if len(self.data) > MAX_DATA:
            raise ValueError(f"FTP data is {len(self.data)} bytes, at most {MAX_DATA}")
        head = _HEADER.pack(self.seq & 0xFFFF, self.session & 0xFF, self.opcode & 0xFF, self.size & 0xFF,
                            self.req_opcode & 0xFF, self.burst_complete & 0xFF, self.offset & 0xFFFFFFFF)
        return (head + self.data).ljust(PAYLOAD_BYTES, b"\0")

    @property
    def path(self) -> str:
        """``data`` read as a path (up to the first NUL), for the path-carrying opcodes."""
        return self.data.split(b"\0", 1)[0].decode("utf-8", errors="replace")

    @property
    def error(self) -> FtpErrorCode | None:
        """For a NAK, its error code."""
        if self.opcode != Opcode.NAK or not self.data:
            return None
        try:
            return FtpErrorCode(self.data[0])
        except ValueError:
            return FtpErrorCode.FAIL


def decode(payload: bytes | bytearray | list[int]) -> FtpMessage:
    """Parse a ``FILE_TRANSFER_PROTOCOL.payload``; a short payload is zero-padded (MAVLink 2 trims zeros)."""
    raw = bytes(payload).ljust(PAYLOAD_BYTES, b"\0")[:PAYLOAD_BYTES]
    seq, session, opcode, size, req_opcode, burst, offset = _HEADER.unpack_from(raw, 0)
    data = raw[HEADER_BYTES:HEADER_BYTES + min(size, MAX_DATA)]
    return FtpMessage(seq, session, opcode, size, req_opcode, burst, offset, data)


def request(seq: int, opcode: Opcode, *, session: int = 0, offset: int = 0, data: bytes = b"",
            size: int | None = None) -> FtpMessage:
    """A request message; ``size`` defaults to ``len(data)``."""
    return FtpMessage(seq & 0xFFFF, session, int(opcode), len(data) if size is None else size, 0, 0, offset, data)


def ack(req: FtpMessage, *, data: bytes = b"", session: int | None = None, offset: int | None = None,
        burst_complete: int = 0, size: int | None = None) -> FtpMessage:
    """The ACK reply to ``req``."""
    return FtpMessage((req.seq + 1) & 0xFFFF, req.session if session is None else session, int(Opcode.ACK),
                      len(data) if size is None else size, req.opcode, burst_complete,
                      req.offset if offset is None else offset, data)


def nak(req: FtpMessage, error: FtpErrorCode, errno: int | None = None) -> FtpMessage:
    """The NAK reply to ``req``."""
    data = bytes([int(error)]) if errno is None else bytes([int(error), errno & 0xFF])
    return FtpMessage((req.seq + 1) & 0xFFFF, req.session, int(Opcode.NAK), len(data), req.opcode, 0,
                      req.offset, data)


def ftp_crc32(data: bytes, crc: int = 0) -> int:
    """CRC-32 as MAVLink FTP's ``CalcFileCRC32`` computes it (PX4 ``crc32part``; MAVSDK ``Crc32``).

    Chainable: ``ftp_crc32(b, ftp_crc32(a)) == ftp_crc32(a + b)``. zlib's CRC
    applies an inversion before and after; undoing both gives the raw register.
    """
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF
