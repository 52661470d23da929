"""MAVLink FTP server over one staging folder (the agent side of trajectory uploads).

Transport-free: :meth:`FtpServer.handle` takes a decoded request from one
client and returns the replies to send. Implements the opcodes PX4 answers
and MAVSDK, QGroundControl and pymavlink's ``mavftp`` use: sessions
(Open RO/WO, Create, Terminate, Reset), Read, BurstRead, Write, List,
Remove/Create/Remove directory, Truncate, Rename and CalcFileCRC32.

A repeated request (byte-identical to the previous one from that client,
sequence number included: its reply was lost) gets the previous replies again
without being executed twice, as the protocol requires. Paths are confined
to the staging folder; each file is capped in size and the folder has a quota
(bytes and entries), so a client cannot fill the disk: past it a write,
create, truncate or make-directory is answered with NAK ``FAIL_ERRNO`` +
``ENOSPC`` (MAVLink FTP has no "no space" code of its own). A session idle
for ``SESSION_IDLE_S`` is reclaimed (never completed) when a new one is
needed, so a GCS that died mid-upload cannot block the next one. When a write
session ends (TerminateSession), ``on_file_written`` is called with the file's
path; the agent decodes and stages trajectory files there.
"""

from __future__ import annotations

import errno as errno_codes
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from ffcommon import mavftp
from ffcommon.mavftp import FtpErrorCode, FtpMessage, Opcode

MAX_SESSIONS = 4
SESSION_IDLE_S = 10.0
"""A session unused this long may be reclaimed when a new one is needed (its client is gone)."""
MAX_CLIENTS = 8
"""Clients whose last reply is kept for retries."""
MAX_FILE_BYTES = 4 * 1024 * 1024
"""Largest file (bytes)."""
MAX_TOTAL_BYTES = 16 * 1024 * 1024
"""Quota: sum of the sizes of every file under the root (bytes)."""
MAX_ENTRIES = 256
"""Quota: files and folders under the root (the root itself not counted)."""
_GROWING = frozenset((Opcode.CREATE_FILE, Opcode.OPEN_FILE_WO, Opcode.CREATE_DIRECTORY, Opcode.TRUNCATE_FILE))
"""Path opcodes that may add an entry or bytes: checked against the quota before they run."""
_CHANGING = _GROWING | {Opcode.REMOVE_FILE, Opcode.REMOVE_DIRECTORY, Opcode.RENAME}
"""Path opcodes after which the usage is counted again."""
BURST_CHUNKS = 32
"""Replies in one BurstReadFile answer before the client must ask again."""


@dataclass
class _Session:
    path: Path
    handle: BinaryIO
    writable: bool
    last_used_s: float


@dataclass
class FtpStats:
    """Counters of the FTP server (mutable; owned by one server)."""

    requests: int = 0
    """Requests handled (repeats included)."""
    repeats: int = 0
    """Requests answered from the reply cache (the client's retry after a lost reply)."""
    naks: int = 0
    """NAK replies sent."""
    bytes_written: int = 0
    """File bytes written."""
    files_completed: list[str] = field(default_factory=list)
    """Paths (relative to the root) whose write session ended, in order."""


class FtpServer:
    """FTP over a root folder.

    Parameters
    ----------
    root
        Staging folder; created if missing. Client paths ``/a/b`` map to ``root/a/b``.
    on_file_written
        Called with the absolute path when a write session is terminated.
    clock
        Monotonic clock (s) for idle sessions.
    """

    def __init__(self, root: Path, on_file_written: Callable[[Path], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self._on_file_written = on_file_written
        self._sessions: dict[int, _Session] = {}
        self._last: dict[tuple[int, int], tuple[FtpMessage, list[FtpMessage]]] = {}
        self.stats = FtpStats()
        self._bytes, self._entries = self.usage()

    # -- entry point -------------------------------------------------------------
    def handle(self, client: tuple[int, int], req: FtpMessage) -> list[FtpMessage]:
        """Answer one request from ``client`` = (system id, component id)."""
        self.stats.requests += 1
        last = self._last.get(client)
        if last is not None and last[0] == req:
            self.stats.repeats += 1
            return last[1]
        try:
            replies = self._dispatch(req)
        except OSError as exc:
            replies = [mavftp.nak(req, FtpErrorCode.FAIL_ERRNO, exc.errno or errno_codes.EIO)]
        self.stats.naks += sum(1 for r in replies if r.opcode == Opcode.NAK)
        if client not in self._last and len(self._last) >= MAX_CLIENTS:
            self._last.pop(next(iter(self._last)))
        self._last[client] = (req, replies)
        return replies

    def is_writing(self, client_path: str) -> bool:
        """Whether a write session is open on ``client_path``."""
        path = self._resolve(client_path)
        return path is not None and any(s.writable and s.path == path for s in self._sessions.values())

    def usage(self) -> tuple[int, int]:
        """Bytes of every file and number of entries (files and folders) under the root, counted now."""
        size, entries = 0, 0
        for folder, dirs, files in os.walk(self.root):
            entries += len(dirs) + len(files)
            for name in files:
                try:
                    size += os.lstat(os.path.join(folder, name)).st_size
                except OSError:
                    pass
        return size, entries

    def close(self) -> None:
        """Close every open session (no completion callbacks)."""
        for s in self._sessions.values():
            s.handle.close()
        self._sessions.clear()

    # -- helpers ---------------------------------------------------------------
    def _resolve(self, client_path: str) -> Path | None:
        rel = client_path.strip().lstrip("/")
        target = (self.root / rel).resolve()
        if target != self.root and self.root not in target.parents:
            return None
        return target

    def _reclaim_idle(self) -> None:
        """Close sessions idle for SESSION_IDLE_S, without completing them."""
        now = self._clock()
        for sid, s in list(self._sessions.items()):
            if now - s.last_used_s > SESSION_IDLE_S:
                self._end_session(sid, complete=False)

    def _new_session(self, path: Path, handle: BinaryIO, writable: bool) -> int | None:
        if len(self._sessions) >= MAX_SESSIONS:
            self._reclaim_idle()
        for sid in range(MAX_SESSIONS):
            if sid not in self._sessions:
                self._sessions[sid] = _Session(path, handle, writable, self._clock())
                return sid
        handle.close()
        return None

    def _end_session(self, sid: int, complete: bool) -> None:
        s = self._sessions.pop(sid)
        s.handle.close()
        if complete and s.writable:
            self.stats.files_completed.append(str(s.path.relative_to(self.root)))
            if self._on_file_written is not None:
                self._on_file_written(s.path)

    def _dispatch(self, req: FtpMessage) -> list[FtpMessage]:
        op = req.opcode
        if op == Opcode.TERMINATE_SESSION:
            if req.session not in self._sessions:
                return [mavftp.nak(req, FtpErrorCode.INVALID_SESSION)]
            self._end_session(req.session, complete=True)
            return [mavftp.ack(req)]
        if op == Opcode.RESET_SESSIONS:
            for sid in list(self._sessions):
                self._end_session(sid, complete=False)
            return [mavftp.ack(req)]
        if op in (Opcode.READ_FILE, Opcode.BURST_READ_FILE, Opcode.WRITE_FILE):
            return self._session_io(req)
        handler = {
            Opcode.LIST_DIRECTORY: self._list,
            Opcode.OPEN_FILE_RO: self._open_ro,
            Opcode.OPEN_FILE_WO: self._open_wo,
            Opcode.CREATE_FILE: self._create,
            Opcode.REMOVE_FILE: self._remove_file,
            Opcode.CREATE_DIRECTORY: self._mkdir,
            Opcode.REMOVE_DIRECTORY: self._rmdir,
            Opcode.TRUNCATE_FILE: self._truncate,
            Opcode.RENAME: self._rename,
            Opcode.CALC_FILE_CRC32: self._crc,
        }.get(op)  # type: ignore[call-overload]
        if handler is None:
            return [mavftp.nak(req, FtpErrorCode.UNKNOWN_COMMAND)]
        path = self._resolve(req.path)
        if path is None:
            return [mavftp.nak(req, FtpErrorCode.FILE_PROTECTED)]
        if op in _GROWING and self._over_quota(op, req, path):
            return [mavftp.nak(req, FtpErrorCode.FAIL_ERRNO, errno_codes.ENOSPC)]
        try:
            return handler(req, path)
        finally:
            if op in _CHANGING:
                self._bytes, self._entries = self.usage()

    def _over_quota(self, op: Opcode, req: FtpMessage, path: Path) -> bool:
        """Whether ``op`` on ``path`` would take the folder past :data:`MAX_ENTRIES` or :data:`MAX_TOTAL_BYTES`."""
        if op == Opcode.TRUNCATE_FILE:
            return path.is_file() and self._bytes + max(0, req.offset - path.stat().st_size) > MAX_TOTAL_BYTES
        return not path.exists() and self._entries + 1 > MAX_ENTRIES

    # -- sessions ------------------------------------------------------------------
    def _session_io(self, req: FtpMessage) -> list[FtpMessage]:
        s = self._sessions.get(req.session)
        if s is None:
            return [mavftp.nak(req, FtpErrorCode.INVALID_SESSION)]
        s.last_used_s = self._clock()
        if req.opcode == Opcode.WRITE_FILE:
            if not s.writable:
                return [mavftp.nak(req, FtpErrorCode.FILE_PROTECTED)]
            if req.offset + len(req.data) > MAX_FILE_BYTES:
                return [mavftp.nak(req, FtpErrorCode.FAIL_ERRNO, errno_codes.EFBIG)]
            if req.size != len(req.data):
                return [mavftp.nak(req, FtpErrorCode.INVALID_DATA_SIZE)]
            growth = max(0, req.offset + len(req.data) - os.fstat(s.handle.fileno()).st_size)
            if self._bytes + growth > MAX_TOTAL_BYTES:
                return [mavftp.nak(req, FtpErrorCode.FAIL_ERRNO, errno_codes.ENOSPC)]
            s.handle.seek(req.offset)
            s.handle.write(req.data)
            s.handle.flush()
            self._bytes += growth
            self.stats.bytes_written += len(req.data)
            return [mavftp.ack(req, size=0)]
        if s.writable:
            return [mavftp.nak(req, FtpErrorCode.FILE_PROTECTED)]
        size = os.fstat(s.handle.fileno()).st_size
        if req.offset >= size:
            return [mavftp.nak(req, FtpErrorCode.EOF)]
        want = min(req.size or mavftp.MAX_DATA, mavftp.MAX_DATA)
        if req.opcode == Opcode.READ_FILE:
            s.handle.seek(req.offset)
            return [mavftp.ack(req, data=s.handle.read(want))]
        replies: list[FtpMessage] = []
        offset = req.offset
        for k in range(BURST_CHUNKS):
            s.handle.seek(offset)
            chunk = s.handle.read(want)
            last = offset + len(chunk) >= size or k == BURST_CHUNKS - 1
            replies.append(FtpMessage((req.seq + 1 + k) & 0xFFFF, req.session, int(Opcode.ACK), len(chunk),
                                      req.opcode, int(last), offset, chunk))
            offset += len(chunk)
            if last:
                break
        return replies

    def _open_ro(self, req: FtpMessage, path: Path) -> list[FtpMessage]:
        if not path.is_file():
            return [mavftp.nak(req, FtpErrorCode.FILE_NOT_FOUND)]
        sid = self._new_session(path, open(path, "rb"), writable=False)  # noqa: SIM115 (owned by the session)
        if sid is None:
            return [mavftp.nak(req, FtpErrorCode.NO_SESSIONS_AVAILABLE)]
        return [mavftp.ack(req, session=sid, data=path.stat().st_size.to_bytes(4, "little"), offset=0)]

    def _open_wo(self, req: FtpMessage, path: Path) -> list[FtpMessage]:
        if path.is_dir() or not path.parent.is_dir():
            return [mavftp.nak(req, FtpErrorCode.FILE_NOT_FOUND)]
        handle = open(path, "r+b" if path.exists() else "w+b")  # noqa: SIM115
        sid = self._new_session(path, handle, writable=True)
        if sid is None:
            return [mavftp.nak(req, FtpErrorCode.NO_SESSIONS_AVAILABLE)]
        return [mavftp.ack(req, session=sid, data=path.stat().st_size.to_bytes(4, "little"), offset=0)]

    def _create(self, req: FtpMessage, path: Path) -> list[FtpMessage]:
        if path.is_dir() or not path.parent.is_dir():
            return [mavftp.nak(req, FtpErrorCode.FILE_NOT_FOUND)]
        if any(s.path == path for s in self._sessions.values()):
            self._reclaim_idle()
        if any(s.path == path for s in self._sessions.values()):
            return [mavftp.nak(req, FtpErrorCode.FILE_PROTECTED)]
        sid = self._new_session(path, open(path, "w+b"), writable=True)  # noqa: SIM115
        if sid is None:
            return [mavftp.nak(req, FtpErrorCode.NO_SESSIONS_AVAILABLE)]
        return [mavftp.ack(req, session=sid, offset=0)]

    # -- files and folders -------------------------------------------------------------
    def _list(self, req: FtpMessage, path: Path) -> list[FtpMessage]:
        if not path.is_dir():
            return [mavftp.nak(req, FtpErrorCode.FILE_NOT_FOUND)]
        entries = []
        for p in sorted(path.iterdir()):
            if p.is_dir():
                entries.append(b"D" + p.name.encode() + b"\0")
            elif p.is_file():
                entries.append(b"F" + p.name.encode() + b"\t" + str(p.stat().st_size).encode() + b"\0")
            else:
                entries.append(b"S\0")
        if req.offset >= len(entries):
            return [mavftp.nak(req, FtpErrorCode.EOF)]
        data = b""
        for e in entries[req.offset:]:
            if len(data) + len(e) > mavftp.MAX_DATA:
                break
            data += e
        return [mavftp.ack(req, data=data)]

    def _remove_file(self, req: FtpMessage, path: Path) -> list[FtpMessage]:
        if not path.is_file():
            return [mavftp.nak(req, FtpErrorCode.FILE_NOT_FOUND)]
        path.unlink()
        return [mavftp.ack(req)]

    def _mkdir(self, req: FtpMessage, path: Path) -> list[FtpMessage]:
        if path.exists():
            return [mavftp.nak(req, FtpErrorCode.FILE_EXISTS)]
        path.mkdir()
        return [mavftp.ack(req)]

    def _rmdir(self, req: FtpMessage, path: Path) -> list[FtpMessage]:
        if path == self.root:
            return [mavftp.nak(req, FtpErrorCode.FILE_PROTECTED)]
        if not path.is_dir():
            return [mavftp.nak(req, FtpErrorCode.FILE_NOT_FOUND)]
        path.rmdir()
        return [mavftp.ack(req)]

    def _truncate(self, req: FtpMessage, path: Path) -> list[FtpMessage]:
        if not path.is_file():
            return [mavftp.nak(req, FtpErrorCode.FILE_NOT_FOUND)]
        if req.offset > MAX_FILE_BYTES:
            return [mavftp.nak(req, FtpErrorCode.FAIL_ERRNO, errno_codes.EFBIG)]
        os.truncate(path, req.offset)
        return [mavftp.ack(req)]

    def _rename(self, req: FtpMessage, path: Path) -> list[FtpMessage]:
        parts = req.data.split(b"\0")
        if len(parts) < 2 or not parts[1]:
            return [mavftp.nak(req, FtpErrorCode.FAIL)]
        target = self._resolve(parts[1].decode("utf-8", errors="replace"))
        if target is None:
            return [mavftp.nak(req, FtpErrorCode.FILE_PROTECTED)]
        if not path.exists():
            return [mavftp.nak(req, FtpErrorCode.FILE_NOT_FOUND)]
        shutil.move(str(path), str(target))
        return [mavftp.ack(req)]

    def _crc(self, req: FtpMessage, path: Path) -> list[FtpMessage]:
        if not path.is_file():
            return [mavftp.nak(req, FtpErrorCode.FILE_NOT_FOUND)]
        crc = 0
        with open(path, "rb") as fh:
            while chunk := fh.read(65536):
                crc = mavftp.ftp_crc32(chunk, crc)
        return [mavftp.ack(req, data=crc.to_bytes(4, "little"))]
