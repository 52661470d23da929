"""Network namespaces for multi-host tests: one namespace per agent, one for simlink, one for the GCS.

Topology (``docs/multihost.md``): every host has one address in the private
test subnet 10.213.0.0/16 (agent i: ``10.213.0.i``, simulator
``10.213.0.100``, GCS ``10.213.0.200``), put as a /32 on each of its veth
ends, with one /32 route per peer through the veth that leads to it. Links:
agent–agent for each edge of the communication graph (either direction),
agent–simulator and agent–GCS for every agent. Forwarding is off everywhere,
so an agent reaches exactly its graph neighbours, the simulator and the GCS:
a non-neighbour has no route. Nothing is routed outside the namespaces.

Faults: :meth:`Hosts.cut` takes a link down (both ends), :meth:`Hosts.impair`
moves agent–agent links onto a delay/loss emulator (``tests.e2e.netem_tun``:
this kernel has no ``sch_netem``) and :meth:`Hosts.restore` moves them back.
Everything is removed by :meth:`Hosts.destroy`, which the context manager and
the pytest fixture always call.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

SUBNET = "10.213.0"
"""The test subnet's first three octets (addresses exist only inside the namespaces made here)."""
SIM_OCTET = 100
GCS_OCTET = 200


class NetnsUnavailable(RuntimeError):
    """Namespaces cannot be made here (not root, no ``ip``)."""


def check_available() -> str | None:
    """Why namespaces cannot be used here, or None when they can."""
    if os.geteuid() != 0:
        return "network-namespace tests need root (ip netns add); run as root or set FF_SKIP_NETNS=1"
    if shutil.which("ip") is None:
        return "network-namespace tests need iproute2's 'ip' on PATH; install iproute2 or set FF_SKIP_NETNS=1"
    return None


def require_namespaces() -> None:
    """In a test: skip when namespaces cannot be made and ``FF_SKIP_NETNS=1`` says so; otherwise fail, saying why."""
    import pytest

    problem = check_available()
    if problem is not None:
        if os.environ.get("FF_SKIP_NETNS") == "1":
            pytest.skip(f"FF_SKIP_NETNS=1: {problem}")
        pytest.fail(problem)


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if check and proc.returncode != 0:
        raise NetnsUnavailable(f"ip {' '.join(args)}: {proc.stderr.strip()}")
    return proc


def agent_address(vehicle_id: int) -> str:
    """Address of agent ``vehicle_id`` (1..99)."""
    return f"{SUBNET}.{vehicle_id}"


SIM_ADDRESS = f"{SUBNET}.{SIM_OCTET}"
GCS_ADDRESS = f"{SUBNET}.{GCS_OCTET}"



def place_on_hosts(path: Path) -> None:
    """Rewrite the mission file ``path`` for these namespaces: simlink at :data:`SIM_ADDRESS` (``team.host``),
    each vehicle's agent at :func:`agent_address` (its ``host``)."""
    text = path.read_text(encoding="utf-8")
    text = re.sub(r'(?m)^host\s*=.*$', f'host = "{SIM_ADDRESS}"', text, count=1)
    text = re.sub(r"(?m)^\[\[team\.vehicle\]\]\s*\nid\s*=\s*(\d+)",
                  lambda m: m.group(0) + f'\nhost = "{agent_address(int(m.group(1)))}"', text)
    path.write_text(text, encoding="utf-8")

@dataclass
class Hosts:
    """The namespaces and links of one test run.

    Parameters
    ----------
    prefix
        Namespace name prefix, unique per run (``<prefix>sim``, ``<prefix>gcs``, ``<prefix>a<i>``).
    agents
        Vehicle ids.
    edges
        Agent–agent links (unordered pairs).
    """

    prefix: str
    agents: tuple[int, ...]
    edges: tuple[tuple[int, int], ...]
    made: list[str] = field(default_factory=list)
    """Namespaces created so far (what :meth:`destroy` removes)."""
    _emulator: subprocess.Popen | None = None
    _impaired: tuple[tuple[int, int], ...] = ()
    """Links currently routed through the emulator."""

    # -- names ---------------------------------------------------------------------------
    @property
    def sim(self) -> str:
        """The simulator's namespace."""
        return f"{self.prefix}sim"

    @property
    def gcs(self) -> str:
        """The GCS's namespace."""
        return f"{self.prefix}gcs"

    def agent(self, vehicle_id: int) -> str:
        """Agent ``vehicle_id``'s namespace."""
        return f"{self.prefix}a{vehicle_id}"

    def exec_argv(self, namespace: str, argv: list[str]) -> list[str]:
        """``argv`` run inside ``namespace``."""
        return ["ip", "netns", "exec", namespace, *argv]

    # -- set-up --------------------------------------------------------------------------
    def create(self) -> None:
        """Make every namespace and link (on error, what was made is left for :meth:`destroy`)."""
        for ns in (self.sim, self.gcs, *(self.agent(v) for v in self.agents)):
            _ip("netns", "add", ns)
            self.made.append(ns)
            _ip("-n", ns, "link", "set", "dev", "lo", "up")
            for key in ("net.ipv4.ip_forward=0", "net.ipv4.conf.all.rp_filter=0", "net.ipv4.conf.default.rp_filter=0"):
                subprocess.run(["ip", "netns", "exec", ns, "sysctl", "-qw", key], check=True, timeout=10)
        for v in self.agents:
            self._link(self.agent(v), "sim", agent_address(v), self.sim, f"a{v}", SIM_ADDRESS)
            self._link(self.agent(v), "gcs", agent_address(v), self.gcs, f"a{v}", GCS_ADDRESS)
        for a, b in self.edges:
            self._link(self.agent(a), f"z{b}", agent_address(a), self.agent(b), f"z{a}", agent_address(b))

    def _link(self, ns_a: str, dev_a: str, addr_a: str, ns_b: str, dev_b: str, addr_b: str) -> None:
        _ip("link", "add", dev_a, "netns", ns_a, "type", "veth", "peer", "name", dev_b, "netns", ns_b)
        for ns, dev, mine, theirs in ((ns_a, dev_a, addr_a, addr_b), (ns_b, dev_b, addr_b, addr_a)):
            _ip("-n", ns, "addr", "add", f"{mine}/32", "dev", dev)
            _ip("-n", ns, "link", "set", "dev", dev, "up")
            _ip("-n", ns, "route", "add", f"{theirs}/32", "dev", dev)

    def destroy(self) -> None:
        """Stop the emulator and delete every namespace made (their veths go with them)."""
        self._stop_emulator()
        while self.made:
            _ip("netns", "del", self.made.pop(), check=False)

    # -- faults --------------------------------------------------------------------------
    def cut(self, a: int, b: int) -> None:
        """Take the agent–agent link a–b down at both ends."""
        _ip("-n", self.agent(a), "link", "set", "dev", f"z{b}", "down")
        _ip("-n", self.agent(b), "link", "set", "dev", f"z{a}", "down")

    def heal(self, a: int, b: int) -> None:
        """Bring the agent–agent link a–b back up at both ends, with its routes (they went with the link)."""
        for x, y in ((a, b), (b, a)):
            _ip("-n", self.agent(x), "link", "set", "dev", f"z{y}", "up")
            _ip("-n", self.agent(x), "route", "replace", f"{agent_address(y)}/32", "dev", f"z{y}")

    def cut_gcs(self) -> None:
        """Take every agent–GCS link down (GCS side)."""
        for v in self.agents:
            _ip("-n", self.gcs, "link", "set", "dev", f"a{v}", "down")

    def heal_gcs(self) -> None:
        """Bring the agent–GCS links back (routes included)."""
        for v in self.agents:
            _ip("-n", self.gcs, "link", "set", "dev", f"a{v}", "up")
            _ip("-n", self.gcs, "route", "replace", f"{agent_address(v)}/32", "dev", f"a{v}")

    def impair(self, delay_s: float, loss: float, seed: int = 1, edges: Iterable[tuple[int, int]] | None = None,
               max_seconds: float = 300.0) -> None:
        """Route the agent–agent links through the delay/loss emulator."""
        links = tuple(edges if edges is not None else self.edges)
        specs = [f"{self.agent(a)}:t{b}:{self.agent(b)}:t{a}" for a, b in links]
        self._emulator = subprocess.Popen(
            [sys.executable, "-m", "tests.e2e.netem_tun", "--delay", f"{delay_s:g}", "--loss", f"{loss:g}",
             "--seed", str(seed), "--max-seconds", f"{max_seconds:g}", *specs],
            stdout=subprocess.PIPE, text=True)
        line = self._emulator.stdout.readline() if self._emulator.stdout else ""
        if line.strip() != "READY":
            self._stop_emulator()
            raise NetnsUnavailable(f"link emulator did not start: {line.strip()!r}")
        for a, b in links:
            for x, y in ((a, b), (b, a)):
                ns = self.agent(x)
                _ip("-n", ns, "addr", "add", f"{agent_address(x)}/32", "dev", f"t{y}")
                _ip("-n", ns, "route", "replace", f"{agent_address(y)}/32", "dev", f"t{y}")
        self._impaired = links

    def restore(self) -> str:
        """Route the impaired links back over their veths and stop the emulator; returns its counts line."""
        for a, b in self._impaired:
            for x, y in ((a, b), (b, a)):
                _ip("-n", self.agent(x), "route", "replace", f"{agent_address(y)}/32", "dev", f"z{y}")
        self._impaired = ()
        return self._stop_emulator()

    def _stop_emulator(self) -> str:
        em, self._emulator = self._emulator, None
        if em is None:
            return ""
        em.terminate()
        try:
            out, _ = em.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            em.kill()
            out, _ = em.communicate()
        return (out or "").strip()


def graph_links(edges: Iterable[tuple[int, int]]) -> tuple[tuple[int, int], ...]:
    """Unordered agent–agent links of a communication graph (whichever side hears)."""
    return tuple(sorted({(min(a, b), max(a, b)) for a, b in edges}))


@contextmanager
def namespaces(agents: tuple[int, ...], edges: Iterable[tuple[int, int]], prefix: str | None = None) -> Iterator[Hosts]:
    """Make the hosts of one run; always removes them."""
    problem = check_available()
    if problem is not None:
        raise NetnsUnavailable(problem)
    hosts = Hosts(prefix or f"ff{os.getpid() % 100000}-", agents, graph_links(edges))
    try:
        hosts.create()
        yield hosts
    finally:
        hosts.destroy()
