"""Numbers, vectors and boxes written the way a person writes them (pure, no I/O).

Shared by the planner's messages and the mission loader's, so both say 0.6, not 0.6000000000000001.
"""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np

_AXIS_WORDS = ("x (north)", "y (east)", "z (down)")
_AXIS_WORDS_NEG = ("-x (south)", "-y (west)", "-z (up)")


def num(value: float, places: int = 2) -> str:
    """``value`` with at most ``places`` decimals and no trailing zeros: 0.6, 4.1, 42, -0.35.

    Values smaller than the last decimal keep two significant digits (0.0012, 3e-06) so a small
    shortfall never reads as 0; ``-0`` reads as ``0``.
    """
    x = float(value)
    if not math.isfinite(x):
        return str(x)
    if x != 0.0 and abs(x) < 0.5 * 10.0 ** -places:
        return f"{x:.2g}"
    text = f"{x:.{places}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def vec(values: Iterable[float], places: int = 2) -> str:
    """A vector as ``[6, 0, -4]``."""
    return "[" + ", ".join(num(v, places) for v in values) + "]"


def box_extent(lo: Iterable[float], hi: Iterable[float], unit: str = "m") -> str:
    """An axis-aligned box as ``x -4.1..4.1, y -4.1..4.1, z -0.6..0.6 m``."""
    parts = [f"{a} {num(l)}..{num(h)}" for a, l, h in zip("xyz", lo, hi)]
    return ", ".join(parts) + f" {unit}"


def checked_box(phase: str, lo: Iterable[float], hi: Iterable[float]) -> str:
    """What the obstacles are kept from: ``the formation's box around the leader (x -4.1..4.1, ... m)``."""
    what = "the formation's box around the leader" if phase == "mission" else "the vehicle box"
    return f"{what} ({box_extent(lo, hi)})"


def direction(normal: np.ndarray) -> str:
    """A unit direction in words when it is a world axis (``+y (east)``), else as a vector."""
    n = np.asarray(normal, dtype=float)
    k = int(np.argmax(np.abs(n)))
    if abs(abs(n[k]) - 1.0) < 1e-9:
        return ("+" + _AXIS_WORDS[k]) if n[k] > 0 else _AXIS_WORDS_NEG[k]
    return "along " + vec(n)


def interval(t0: float, t1: float) -> str:
    """A time interval as ``t = 9.6–10.7 s``."""
    return f"t = {num(t0)}–{num(t1)} s"
