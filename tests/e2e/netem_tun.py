"""A user-space link emulator (delay and random loss) between network namespaces, over TUN devices.

Stands in for ``tc qdisc ... netem`` where the kernel has no ``sch_netem``
(this machine's kernel has neither netem nor the ``gact`` action). For each
link ``A:DEV_A:B:DEV_B`` it opens two TUN devices, moves them into the
namespaces A and B under the names DEV_A and DEV_B, and copies every IP
packet read from one to the other after ``--delay`` seconds, dropping each
with probability ``--loss`` (seeded, so the drop pattern repeats). Routing
traffic through the devices is the caller's job (``ip route replace``).
Prints ``READY`` once every device is in place; runs until SIGTERM/SIGINT or
``--max-seconds``.

Usage::

    python -m tests.e2e.netem_tun --delay 0.05 --loss 0.1 --seed 1 A:t2:B:t1 [...]
"""

from __future__ import annotations

import argparse
import fcntl
import heapq
import os
import random
import select
import signal
import struct
import subprocess
import sys
import time

TUNSETIFF = 0x400454CA
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000
MTU = 65536


def open_tun(name: str) -> int:
    """A new TUN device ``name`` (raw IP packets, no packet-info header); returns its fd."""
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    return fd


def main(argv: list[str] | None = None) -> int:
    """Run the emulator (see module docs); returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delay", type=float, default=0.0, help="one-way delay (s)")
    ap.add_argument("--loss", type=float, default=0.0, help="drop probability per packet")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-seconds", type=float, default=600.0, help="exit after this wall time")
    ap.add_argument("links", nargs="+", help="NS_A:DEV_A:NS_B:DEV_B")
    args = ap.parse_args(argv)
    stop = False

    def on_signal(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    peer: dict[int, int] = {}
    for k, spec in enumerate(args.links):
        ns_a, dev_a, ns_b, dev_b = spec.split(":")
        fds = []
        for ns, dev, side in ((ns_a, dev_a, "a"), (ns_b, dev_b, "b")):
            tmp = f"ffem{os.getpid() % 100000}{side}{k}"[:15]
            fd = open_tun(tmp)
            subprocess.run(["ip", "link", "set", "dev", tmp, "netns", ns], check=True)
            subprocess.run(["ip", "-n", ns, "link", "set", "dev", tmp, "name", dev], check=True)
            subprocess.run(["ip", "-n", ns, "link", "set", "dev", dev, "up"], check=True)
            fds.append(fd)
        peer[fds[0]], peer[fds[1]] = fds[1], fds[0]
    rng = random.Random(args.seed)
    due: list[tuple[float, int, int, bytes]] = []
    seq = 0
    counts = {"forwarded": 0, "dropped": 0}
    print("READY", flush=True)
    end = time.monotonic() + args.max_seconds
    while not stop and time.monotonic() < end:
        now = time.monotonic()
        while due and due[0][0] <= now:
            _, _, fd, packet = heapq.heappop(due)
            try:
                os.write(fd, packet)
                counts["forwarded"] += 1
            except OSError:
                counts["dropped"] += 1
        timeout = max(0.0, due[0][0] - now) if due else 0.2
        try:
            ready, _, _ = select.select(list(peer), [], [], timeout)
        except InterruptedError:
            continue
        for fd in ready:
            while True:
                try:
                    packet = os.read(fd, MTU)
                except BlockingIOError:
                    break
                if rng.random() < args.loss:
                    counts["dropped"] += 1
                    continue
                seq += 1
                heapq.heappush(due, (time.monotonic() + args.delay, seq, peer[fd], packet))
    print(f"forwarded {counts['forwarded']} dropped {counts['dropped']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
