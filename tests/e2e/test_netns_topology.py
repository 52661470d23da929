"""The namespace topology of the multi-host test: who reaches whom, the link emulator, clean-up.

Marked ``netns`` (needs root); fast (a few seconds). Ports 29900-29999.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from tests.e2e.netns import (GCS_ADDRESS, SIM_ADDRESS, NetnsUnavailable, agent_address, graph_links, namespaces,
                             require_namespaces)

pytestmark = pytest.mark.netns

EDGES = ((1, 2), (1, 3), (2, 4), (3, 5), (4, 5))
PORT = 29950
SERVER = f"""
import socket, sys
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind(("0.0.0.0", {PORT})); s.listen(); s.settimeout(30)
print("up", flush=True)
while True:
    try:
        c, _ = s.accept()
    except OSError:
        break
    c.recv(1); c.sendall(b"y"); c.close()
"""
CLIENT = f"""
import socket, sys, time
s = socket.socket(); s.settimeout(1.5); t = time.monotonic()
try:
    s.connect((sys.argv[1], {PORT})); s.sendall(b"x"); s.recv(1)
    print(f"{{time.monotonic() - t:.4f}}")
except OSError as exc:
    print("unreachable", exc.errno)
"""


@pytest.fixture(scope="module", autouse=True)
def _root() -> None:
    require_namespaces()


def _probe(argv_prefix: list[str], address: str) -> float | None:
    """Seconds for a TCP connect + one-byte echo, or None when unreachable."""
    out = subprocess.run([*argv_prefix, sys.executable, "-c", CLIENT, address], capture_output=True, text=True,
                         timeout=20).stdout.strip()
    return None if out.startswith("unreachable") else float(out)


def test_agents_reach_only_neighbours_simulator_and_gcs() -> None:
    prefix = f"fft{os.getpid() % 10000}-"
    with namespaces((1, 2, 3, 4, 5), EDGES, prefix=prefix) as hosts:
        servers = [subprocess.Popen(hosts.exec_argv(ns, [sys.executable, "-c", SERVER]), stdout=subprocess.PIPE,
                                    text=True) for ns in (hosts.agent(4), hosts.agent(3), hosts.sim, hosts.gcs)]
        try:
            for s in servers:
                assert s.stdout is not None and s.stdout.readline().strip() == "up"
            a2 = hosts.exec_argv(hosts.agent(2), [])
            assert _probe(a2, agent_address(4)) is not None  # graph edge 2-4
            assert _probe(a2, agent_address(3)) is None  # no edge 2-3: no route
            assert _probe(a2, SIM_ADDRESS) is not None and _probe(a2, GCS_ADDRESS) is not None
            assert _probe(hosts.exec_argv(hosts.sim, []), GCS_ADDRESS) is None  # the simulator is no router
            assert _probe(hosts.exec_argv(hosts.agent(1), []), agent_address(4)) is None  # nor is agent 2

            hosts.impair(0.050, 0.0, edges=[(2, 4)])
            rtt = _probe(a2, agent_address(4))
            assert rtt is not None and rtt >= 0.2  # connect + echo = two round trips of 2 × 50 ms
            counts = hosts.restore()
            assert counts.startswith("forwarded") and " dropped 0" in counts
            fast = _probe(a2, agent_address(4))
            assert fast is not None and fast < rtt

            hosts.cut(2, 4)
            assert _probe(a2, agent_address(4)) is None
            hosts.cut_gcs()
            assert _probe(a2, GCS_ADDRESS) is None
            hosts.heal_gcs()
            assert _probe(a2, GCS_ADDRESS) is not None
        finally:
            for s in servers:
                s.terminate()
                s.wait(timeout=10)
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert prefix not in listed  # every namespace is gone


def test_namespaces_are_removed_when_the_body_fails() -> None:
    prefix = f"ffx{os.getpid() % 10000}-"
    with pytest.raises(RuntimeError, match="boom"):
        with namespaces((1, 2), ((1, 2),), prefix=prefix):
            raise RuntimeError("boom")
    assert prefix not in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


def test_a_failed_set_up_is_reported_and_cleaned() -> None:
    prefix = f"ffy{os.getpid() % 10000}-"
    with namespaces((1,), (), prefix=prefix):
        # a second team with the same names cannot be made: clear error, and the first team's names survive
        with pytest.raises(NetnsUnavailable, match="netns add"):
            with namespaces((1,), (), prefix=prefix):
                pass
        assert prefix in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert prefix not in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


def test_graph_links_are_unordered_and_unique() -> None:
    assert graph_links([(1, 2), (2, 1), (4, 2), (5, 4)]) == ((1, 2), (2, 4), (4, 5))


def test_emulator_drops_the_requested_share(tmp_path) -> None:
    with namespaces((1, 2), ((1, 2),), prefix=f"ffl{os.getpid() % 10000}-") as hosts:
        hosts.impair(0.0, 0.5, seed=3)
        a1 = hosts.exec_argv(hosts.agent(1), [])
        # UDP datagrams from 1 to 2 through the emulator: about half arrive
        sender = ("import socket,time\ns=socket.socket(socket.AF_INET,socket.SOCK_DGRAM)\n"
                  f"for k in range(200):\n    s.sendto(b'x',('{agent_address(2)}',29960)); time.sleep(0.001)\n")
        receiver = ("import socket\ns=socket.socket(socket.AF_INET,socket.SOCK_DGRAM)\n"
                    "s.bind(('0.0.0.0',29960)); s.settimeout(1.0); print('up', flush=True); n=0\n"
                    "try:\n    while True:\n        s.recv(10); n+=1\nexcept OSError:\n    print(n)\n")
        rx = subprocess.Popen(hosts.exec_argv(hosts.agent(2), [sys.executable, "-c", receiver]),
                              stdout=subprocess.PIPE, text=True)
        assert rx.stdout is not None and rx.stdout.readline().strip() == "up"
        time.sleep(0.1)
        subprocess.run([*a1, sys.executable, "-c", sender], check=True, timeout=30)
        got = int(rx.communicate(timeout=30)[0].strip())
        counts = hosts.restore()
    assert 60 <= got <= 140, got
    assert counts.startswith("forwarded")
