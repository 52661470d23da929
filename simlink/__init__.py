"""Software-in-the-loop stand-in for the flight hardware: dynamics, sensors, HIL MAVLink endpoint, lockstep."""

import ffcommon  # noqa: F401,E402 — keys numba's kernel cache before a kernel module loads (ffcommon.kernelcache)
