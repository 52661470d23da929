"""On-board agent: flight-hardware link, MAVLink server, phases, flatness, INDI, observer, zenoh."""

import ffcommon  # noqa: F401,E402 — keys numba's kernel cache before a kernel module loads (ffcommon.kernelcache)
