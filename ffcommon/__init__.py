"""Code that two roles of formflight need: frames, quaternions, polynomials,
the mission schema and the trajectory wire format.

This package imports none of ``groundstation``, ``onboard`` or ``simlink``.
"""
