"""Harness for wire 2 (GCS ⇄ agent): test missions, agent server processes, trajectory files, a lossy relay.

Used by the wire-2 tests and by ``benchmarks/gcs_link.py``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ffcommon import trajfile
from ffcommon.mission import load_mission
from ffcommon.polynomial import PiecewisePolynomial
from groundstation.keys import mission_signing_keys

ROOT = Path(__file__).resolve().parents[1]


def make_mission(tmp: Path, base_port: int, *, signing: bool = True, source: str = "case_study",
                 keys: bool = True) -> Path:
    """Copy a shipped mission into ``tmp`` with GCS ports ``base_port + id``, its own keystore and signing on/off."""
    text = (ROOT / "missions" / f"{source}.toml").read_text(encoding="utf-8")
    text = re.sub(r"(?ms)^\[security\].*?(?=^\[|\Z)", "", text)
    if re.search(r"(?m)^gcs_base_port\s*=", text):
        text = re.sub(r"(?m)^gcs_base_port\s*=.*$", f"gcs_base_port = {base_port}", text)
    else:
        text = re.sub(r"(?m)^\[team\]\s*$", f"[team]\ngcs_base_port = {base_port}", text, count=1)
    text += f'\n[security]\nkeystore = "keys"\nsigning = {"true" if signing else "false"}\n'
    path = tmp / f"{source}_{base_port}.toml"
    path.write_text(text, encoding="utf-8")
    if keys and signing:
        mission_signing_keys(load_mission(path))
    return path


class ServerProcess:
    """``python -m onboard.gcs_server`` as a child process (a real agent-side server on real UDP)."""

    def __init__(self, mission: Path, vehicle_id: int, staging: Path, *extra: str) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._err = tempfile.TemporaryFile(mode="w+")  # a file, not a pipe: a chatty child can never block on it
        self.stderr = ""
        self.proc = subprocess.Popen([sys.executable, "-m", "onboard.gcs_server", "--mission", str(mission),
                                      "--id", str(vehicle_id), "--staging", str(staging), *extra],
                                     cwd=ROOT, stdout=subprocess.PIPE, stderr=self._err, text=True, env=env)
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        if not line.startswith("gcs_server:"):
            self.stop()
            raise RuntimeError(f"server did not start: {line!r} {self.stderr}")
        self.banner = line.strip()

    def alive(self) -> bool:
        """Whether the process still runs."""
        return self.proc.poll() is None

    def stop(self) -> int:
        """Terminate (SIGTERM) and wait; returns the exit code. :attr:`stderr` then holds what it wrote there."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        if not self._err.closed:
            self._err.seek(0)
            self.stderr = self._err.read()
            self._err.close()
        return self.proc.returncode

    def __enter__(self) -> "ServerProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def trajectory_bytes(vehicle_id: int, phase: str = "formation", *, segments: int = 2, order: int = 7,
                     seed: int = 0, mission_name: str = "case_study") -> bytes:
    """A valid trajectory file: smooth random Bernstein coefficients around a hover point."""
    rng = np.random.default_rng(seed)
    coeffs = rng.normal(0.0, 0.5, size=(segments, 4, order + 1))
    coeffs[:, 2, :] -= 4.0
    poly = PiecewisePolynomial(0.0, np.full(segments, 2.5), coeffs, "bernstein")
    return trajfile.encode(trajfile.TrajectoryFile(vehicle_id=vehicle_id, phase=phase, mission_name=mission_name,
                                                   polynomial=poly, formation_offset=np.zeros(4)))


class UdpRelay:
    """A lossy, optionally meddling UDP relay between a GCS and an agent, in a thread (real sockets).

    The GCS talks to :attr:`port`; the relay forwards to ``agent_port`` and back,
    dropping each datagram with probability ``loss`` (seeded, both ways).
    ``to_agent(datagram) -> datagram | None`` may rewrite or swallow what goes
    to the agent, after the loss draw; ``inject`` sends extra datagrams to it.
    """

    def __init__(self, agent_port: int, *, loss: float = 0.0, seed: int = 0,
                 to_agent: "object | None" = None) -> None:
        import random
        import socket
        import threading

        self._rng = random.Random(seed)
        self.loss = loss
        self.to_agent = to_agent
        self.agent = ("127.0.0.1", agent_port)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self.gcs: tuple[str, int] | None = None
        self.dropped = [0, 0]
        self.passed = [0, 0]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def inject(self, datagram: bytes) -> None:
        """Send ``datagram`` to the agent as if it came from the GCS side."""
        self.back.sendto(datagram, self.agent)

    def _run(self) -> None:
        import select

        while not self._stop.is_set():
            ready, _, _ = select.select([self.front, self.back], [], [], 0.05)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65536)
                except OSError:
                    continue
                way = 0 if sock is self.front else 1
                if way == 0:
                    self.gcs = addr
                if self._rng.random() < self.loss:
                    self.dropped[way] += 1
                    continue
                self.passed[way] += 1
                if way == 0:
                    if self.to_agent is not None:
                        data = self.to_agent(data)  # type: ignore[operator]
                        if data is None:
                            continue
                    self.back.sendto(data, self.agent)
                elif self.gcs is not None:
                    self.front.sendto(data, self.gcs)

    def close(self) -> None:
        """Stop the thread and close the sockets."""
        self._stop.set()
        self._thread.join(2.0)
        self.front.close()
        self.back.close()

    def __enter__(self) -> "UdpRelay":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
