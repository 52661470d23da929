"""Code that two roles of formflight need: frames, quaternions, polynomials,
the mission schema and the trajectory wire format.

This package imports none of ``groundstation``, ``onboard`` or ``simlink``.
"""

from ffcommon.kernelcache import configure as _configure_kernel_cache

_configure_kernel_cache()  # before any kernel module imports numba: see ffcommon.kernelcache
