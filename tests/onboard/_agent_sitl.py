"""Helpers of the agent SITL tests: temp missions with own ports and keys, the simulator's side of the HIL wire."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np

from ffcommon import hilwire
from ffcommon.measurement import Measurement
from ffcommon.mission import Mission

ROOT = Path(__file__).resolve().parents[2]


def mission_copy(tmp_path: Path, source: str | Path, base: int, extra: dict[str, str] | None = None) -> Path:
    """``missions/<source>`` (or the mission file ``source`` given as a path) with ports BASE+{0,100,200}+id and a
    keystore inside ``tmp_path``."""
    source_path = source if isinstance(source, Path) else ROOT / "missions" / source
    text = source_path.read_text(encoding="utf-8")
    head = f"[team]\nhil_base_port = {base}\ngcs_base_port = {base + 100}\nzenoh_base_port = {base + 200}\n"
    for line in ("hil_base_port", "gcs_base_port", "zenoh_base_port"):
        text = "\n".join(x for x in text.splitlines() if not x.startswith(line)) + "\n"
    text = text.replace("[team]\n", head, 1)
    lines = [x for x in text.splitlines() if not x.startswith("keystore")]
    text = "\n".join(lines).replace("[security]\n", f"[security]\nkeystore = \"{tmp_path / 'keys'}\"\n", 1) + "\n"
    for a, b in (extra or {}).items():
        assert a in text, a
        text = text.replace(a, b)
    path = tmp_path / source_path.name
    path.write_text(text, encoding="utf-8")
    return path


class HilSimulator:
    """The simulator's side of one vehicle's HIL wire, played by a test against a real agent process.

    It binds the vehicle's HIL port on loopback (where the agent sends), so what it sends comes from the
    simulator's own address; :meth:`spoof` sends from any other socket.

    Parameters
    ----------
    mission
        The mission (its vehicle ``vehicle_id``'s HIL port is bound).
    vehicle_id
        The vehicle.
    hello_timeout_s
        Longest wait for the agent's hello (s): it compiles its kernels first on a cold cache.
    answer_timeout_s
        Longest wait for each answer (s).
    """

    def __init__(self, mission: Mission, vehicle_id: int, hello_timeout_s: float = 120.0,
                 answer_timeout_s: float = 5.0) -> None:
        self.mission = mission
        self.answer_timeout_s = answer_timeout_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", mission.team.member(vehicle_id).hil_port))
        self.sock.settimeout(hello_timeout_s)
        self.encoder = hilwire.SensorFrameEncoder(vehicle_id)
        self.decoder = hilwire.ActuatorDecoder()
        self.agent: tuple[str, int] | None = None
        """The agent's HIL address (from its hello)."""
        self.answers: list[hilwire.ActuatorCommand] = []
        """Every actuator command received, in order."""
        self._other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._other.bind(("127.0.0.1", 0))

    def wait_hello(self) -> tuple[str, int]:
        """Block until the agent says hello; its address."""
        _, self.agent = self.sock.recvfrom(65535)
        self.sock.settimeout(self.answer_timeout_s)
        return self.agent

    def on_ground(self, time_s: float) -> Measurement:
        """The measurement of a vehicle standing still at the origin at ``time_s``, rotors at idle speed."""
        return Measurement(time_s, np.array([0.0, 0.0, -9.80665]), np.zeros(3), np.zeros(3), np.zeros(3),
                           np.array([1.0, 0.0, 0.0, 0.0]), np.full(4, self.mission.vehicle.rotor_speed_min_rad_s))

    def frame(self, time_us: int, meas: Measurement | None = None) -> bytes:
        """The sensor datagram of ``time_us`` (default: :meth:`on_ground` at that time)."""
        return self.encoder.encode(time_us, meas if meas is not None else self.on_ground(time_us * 1e-6))

    def send(self, datagram: bytes) -> None:
        """Send ``datagram`` to the agent from the simulator's address."""
        assert self.agent is not None, "no hello yet"
        self.sock.sendto(datagram, self.agent)

    def spoof(self, datagram: bytes) -> None:
        """Send ``datagram`` to the agent's HIL port from another socket (not the simulator's address)."""
        assert self.agent is not None, "no hello yet"
        self._other.sendto(datagram, self.agent)

    def step(self, time_us: int, meas: Measurement | None = None) -> hilwire.ActuatorCommand:
        """Send the frame of ``time_us`` and wait for the agent's answer to it (earlier answers are kept too)."""
        self.send(self.frame(time_us, meas))
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                raise AssertionError(f"no answer to the frame of t = {time_us} us within {self.answer_timeout_s:g} s; "
                                     f"last answers {self.answers[-3:]}") from None
            cmds, _ = self.decoder.decode(data)
            self.answers.extend(cmds)
            for c in cmds:
                if c.time_us == time_us:
                    return c

    def close(self) -> None:
        """Close both sockets."""
        self.sock.close()
        self._other.close()

    def __enter__(self) -> HilSimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
