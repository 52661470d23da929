"""The MAVLink FTP server over a staging folder (transport-free), and the FTP payload codec."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest

from ffcommon import mavftp
from ffcommon.mavftp import FtpErrorCode, Opcode
from onboard.ftp_server import BURST_CHUNKS, MAX_FILE_BYTES, MAX_SESSIONS, FtpServer

CLIENT = (255, 190)


class Client:
    """A minimal in-test FTP client: numbered requests, one reply list each."""

    def __init__(self, server: FtpServer) -> None:
        self.server = server
        self.seq = 100

    def send(self, opcode: Opcode, *, session: int = 0, offset: int = 0, data: bytes = b"",
             size: int | None = None) -> list[mavftp.FtpMessage]:
        self.seq += 1
        req = mavftp.request(self.seq, opcode, session=session, offset=offset, data=data, size=size)
        replies = self.server.handle(CLIENT, mavftp.decode(req.encode()))  # through the wire encoding
        for r in replies:
            assert r.req_opcode == opcode
        assert replies[0].seq == (self.seq + 1) & 0xFFFF
        return [mavftp.decode(r.encode()) for r in replies]

    def one(self, opcode: Opcode, **kw: object) -> mavftp.FtpMessage:
        (r,) = self.send(opcode, **kw)  # type: ignore[arg-type]
        return r

    def put(self, path: str, data: bytes) -> None:
        r = self.one(Opcode.CREATE_FILE, data=path.encode())
        assert r.opcode == Opcode.ACK
        for off in range(0, len(data), mavftp.MAX_DATA):
            assert self.one(Opcode.WRITE_FILE, session=r.session, offset=off,
                            data=data[off:off + mavftp.MAX_DATA]).opcode == Opcode.ACK
        assert self.one(Opcode.TERMINATE_SESSION, session=r.session).opcode == Opcode.ACK


@pytest.fixture()
def written(tmp_path: Path) -> list[Path]:
    return []


@pytest.fixture()
def client(tmp_path: Path, written: list[Path]) -> Client:
    (tmp_path / "root" / "traj").mkdir(parents=True)
    return Client(FtpServer(tmp_path / "root", written.append))


def _reference_crc(data: bytes) -> int:
    """Bit-by-bit CRC-32 (poly 0xEDB88320, reflected), initial 0, no final xor: PX4/MAVSDK's FTP CRC."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


def test_ftp_crc_is_the_px4_variant_not_zlib() -> None:
    data = bytes(np.random.default_rng(1).integers(0, 256, 1000, dtype=np.uint8))
    assert mavftp.ftp_crc32(data) == _reference_crc(data)
    assert mavftp.ftp_crc32(data) != zlib.crc32(data)
    assert mavftp.ftp_crc32(data[300:], mavftp.ftp_crc32(data[:300])) == mavftp.ftp_crc32(data)


def test_codec_roundtrip_and_short_payloads() -> None:
    msg = mavftp.FtpMessage(65535, 3, int(Opcode.WRITE_FILE), 5, 0, 1, 123456, b"hello")
    raw = msg.encode()
    assert len(raw) == mavftp.PAYLOAD_BYTES
    assert mavftp.decode(raw) == msg
    assert mavftp.decode(raw.rstrip(b"\0")) == msg  # MAVLink 2 trims trailing zeros
    assert mavftp.decode(b"").opcode == Opcode.NONE
    assert mavftp.ack(msg).seq == 0  # wraps
    with pytest.raises(ValueError):
        mavftp.FtpMessage(0, 0, 7, 0, 0, 0, 0, bytes(240)).encode()


def test_upload_crc_list_and_completion_callback(client: Client, written: list[Path], tmp_path: Path) -> None:
    data = bytes(range(256)) * 7
    client.put("/traj/a.fftj", data)
    assert written == [tmp_path / "root" / "traj" / "a.fftj"]
    assert written[0].read_bytes() == data
    crc = client.one(Opcode.CALC_FILE_CRC32, data=b"/traj/a.fftj")
    assert int.from_bytes(crc.data, "little") == _reference_crc(data)
    listing = client.one(Opcode.LIST_DIRECTORY, data=b"/traj")
    assert listing.data.split(b"\0")[0] == f"Fa.fftj\t{len(data)}".encode()
    assert client.one(Opcode.LIST_DIRECTORY, data=b"/traj", offset=1).error == FtpErrorCode.EOF
    root = client.one(Opcode.LIST_DIRECTORY, data=b"/")
    assert b"Dtraj\0" in root.data


def test_read_and_burst_read_return_the_file(client: Client) -> None:
    data = bytes(np.random.default_rng(2).integers(0, 256, 20_000, dtype=np.uint8))
    client.put("/traj/b.bin", data)
    o = client.one(Opcode.OPEN_FILE_RO, data=b"/traj/b.bin")
    assert int.from_bytes(o.data, "little") == len(data)
    part = client.one(Opcode.READ_FILE, session=o.session, offset=1000, size=100)
    assert part.data == data[1000:1100]
    got = bytearray()
    while True:
        replies = client.send(Opcode.BURST_READ_FILE, session=o.session, offset=len(got), size=239)
        if replies[0].opcode == Opcode.NAK:
            assert replies[0].error == FtpErrorCode.EOF
            break
        assert len(replies) <= BURST_CHUNKS and replies[-1].burst_complete == 1
        assert [r.seq for r in replies] == [(client.seq + 1 + k) & 0xFFFF for k in range(len(replies))]
        for r in replies:
            assert r.offset == len(got)
            got += r.data
    assert bytes(got) == data
    assert client.one(Opcode.READ_FILE, session=o.session, offset=len(data), size=10).error == FtpErrorCode.EOF
    assert client.one(Opcode.WRITE_FILE, session=o.session, data=b"x").error == FtpErrorCode.FILE_PROTECTED
    assert client.one(Opcode.TERMINATE_SESSION, session=o.session).opcode == Opcode.ACK


def test_a_repeated_request_is_answered_from_the_cache_not_executed_again(client: Client, written: list[Path]) -> None:
    r = client.one(Opcode.CREATE_FILE, data=b"/traj/c.fftj")
    req = mavftp.request(client.seq, Opcode.CREATE_FILE, data=b"/traj/c.fftj")
    again = client.server.handle(CLIENT, req)  # same seq: the reply was lost, the client retries
    assert again[0].session == r.session and again[0].opcode == Opcode.ACK
    assert len(client.server._sessions) == 1  # noqa: SLF001
    client.one(Opcode.WRITE_FILE, session=r.session, data=b"abc")
    term = client.one(Opcode.TERMINATE_SESSION, session=r.session)
    repeat = client.server.handle(CLIENT, mavftp.request(client.seq, Opcode.TERMINATE_SESSION, session=r.session))
    assert repeat[0] == term and len(written) == 1  # no second completion
    assert client.server.stats.repeats == 2


def test_write_resume_after_reopen_and_truncate(client: Client, tmp_path: Path) -> None:
    r = client.one(Opcode.CREATE_FILE, data=b"/traj/d.bin")
    client.one(Opcode.WRITE_FILE, session=r.session, offset=0, data=b"0123")
    assert client.one(Opcode.RESET_SESSIONS).opcode == Opcode.ACK
    assert client.one(Opcode.WRITE_FILE, session=r.session, offset=4, data=b"4567").error == FtpErrorCode.INVALID_SESSION
    w = client.one(Opcode.OPEN_FILE_WO, data=b"/traj/d.bin")
    assert int.from_bytes(w.data, "little") == 4
    client.one(Opcode.WRITE_FILE, session=w.session, offset=4, data=b"4567")
    client.one(Opcode.TERMINATE_SESSION, session=w.session)
    assert (tmp_path / "root/traj/d.bin").read_bytes() == b"01234567"
    assert client.one(Opcode.TRUNCATE_FILE, data=b"/traj/d.bin", offset=3).opcode == Opcode.ACK
    assert (tmp_path / "root/traj/d.bin").read_bytes() == b"012"


def test_paths_cannot_leave_the_staging_folder(client: Client, tmp_path: Path) -> None:
    (tmp_path / "secret").write_text("x")
    for path in (b"/../secret", b"traj/../../secret", b"/traj/../../../etc/passwd"):
        for op in (Opcode.OPEN_FILE_RO, Opcode.CREATE_FILE, Opcode.REMOVE_FILE, Opcode.CALC_FILE_CRC32):
            assert client.one(op, data=path).error == FtpErrorCode.FILE_PROTECTED
    assert client.one(Opcode.RENAME, data=b"/traj\0/../x").error == FtpErrorCode.FILE_PROTECTED
    assert client.one(Opcode.REMOVE_DIRECTORY, data=b"/").error == FtpErrorCode.FILE_PROTECTED
    assert (tmp_path / "secret").read_text() == "x"


def test_folders_remove_rename_and_errors(client: Client, tmp_path: Path) -> None:
    assert client.one(Opcode.CREATE_DIRECTORY, data=b"/new").opcode == Opcode.ACK
    assert client.one(Opcode.CREATE_DIRECTORY, data=b"/new").error == FtpErrorCode.FILE_EXISTS
    client.put("/new/f", b"data")
    assert client.one(Opcode.RENAME, data=b"/new/f\0/new/g").opcode == Opcode.ACK
    assert (tmp_path / "root/new/g").read_bytes() == b"data"
    assert client.one(Opcode.REMOVE_FILE, data=b"/new/f").error == FtpErrorCode.FILE_NOT_FOUND
    assert client.one(Opcode.REMOVE_FILE, data=b"/new/g").opcode == Opcode.ACK
    assert client.one(Opcode.REMOVE_DIRECTORY, data=b"/new").opcode == Opcode.ACK
    assert client.one(Opcode.OPEN_FILE_RO, data=b"/nope").error == FtpErrorCode.FILE_NOT_FOUND
    assert client.one(Opcode.CREATE_FILE, data=b"/no/such/dir/f").error == FtpErrorCode.FILE_NOT_FOUND
    assert client.one(Opcode.LIST_DIRECTORY, data=b"/nope").error == FtpErrorCode.FILE_NOT_FOUND
    assert client.one(Opcode.TERMINATE_SESSION, session=9).error == FtpErrorCode.INVALID_SESSION
    assert client.one(Opcode.NONE).error == FtpErrorCode.UNKNOWN_COMMAND
    unknown = mavftp.FtpMessage(client.seq + 1, 0, 99, 0, 0, 0, 0, b"")
    assert client.server.handle(CLIENT, unknown)[0].error == FtpErrorCode.UNKNOWN_COMMAND


def test_session_and_size_limits(client: Client) -> None:
    sessions = [client.one(Opcode.CREATE_FILE, data=f"/traj/s{i}".encode()) for i in range(MAX_SESSIONS)]
    assert {s.session for s in sessions} == set(range(MAX_SESSIONS))
    assert client.one(Opcode.CREATE_FILE, data=b"/traj/extra").error == FtpErrorCode.NO_SESSIONS_AVAILABLE
    big = client.one(Opcode.WRITE_FILE, session=0, offset=MAX_FILE_BYTES, data=b"x")
    assert big.error == FtpErrorCode.FAIL_ERRNO
    lying = client.one(Opcode.WRITE_FILE, session=0, data=b"abc", size=250)  # more than 239 data bytes exist
    assert lying.error == FtpErrorCode.INVALID_DATA_SIZE


def test_a_dead_clients_sessions_are_reclaimed_after_idling(tmp_path: Path, written: list[Path]) -> None:
    now = [0.0]
    server = FtpServer(tmp_path / "root", written.append, clock=lambda: now[0])
    (tmp_path / "root" / "traj").mkdir()
    client = Client(server)
    first = client.one(Opcode.CREATE_FILE, data=b"/traj/e.fftj")  # then the client dies mid-upload
    client.one(Opcode.WRITE_FILE, session=first.session, data=b"half")
    now[0] = 5.0
    assert client.one(Opcode.CREATE_FILE, data=b"/traj/e.fftj").error == FtpErrorCode.FILE_PROTECTED
    for i in range(MAX_SESSIONS - 1):
        client.one(Opcode.CREATE_FILE, data=f"/traj/f{i}".encode())
    assert client.one(Opcode.CREATE_FILE, data=b"/traj/g").error == FtpErrorCode.NO_SESSIONS_AVAILABLE
    now[0] = 5.0 + 10.5  # everything idle for more than SESSION_IDLE_S
    again = client.one(Opcode.CREATE_FILE, data=b"/traj/e.fftj")
    assert again.opcode == Opcode.ACK
    assert written == []  # reclaimed sessions never count as completed uploads
