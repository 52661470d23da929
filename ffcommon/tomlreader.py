"""A small typed reader over parsed TOML that names the field in every error.

Every accessor records the keys it consumed, so :meth:`TableReader.finish`
can reject unknown keys (typos) with a suggestion.
"""

from __future__ import annotations

import difflib
import math
from typing import Any, Iterator

import numpy as np

from ffcommon.errors import MissionError

_MISSING = object()
MAX_MAGNITUDE = 1.0e9
"""Largest magnitude of any number in a mission (a sanity bound below every field's own): products and squares
of mission numbers then stay far from float overflow (a rotor speed of 1e308 overflowed on load)."""
MIN_POSITIVE = 1.0e-12
"""Smallest value of a field that must be positive: a quotient by it stays finite (the smallest torque
coefficient in use is about 1e-7)."""
SHOWN_CHARS = 60
"""Longest value or key written into an error message: a mission's 100 kB string stays a short line."""


def shown(value: Any) -> str:
    """``repr(value)`` cut to :data:`SHOWN_CHARS` characters for an error message (non-printables escaped)."""
    text = repr(value)
    return text if len(text) <= SHOWN_CHARS else f"{text[:SHOWN_CHARS]}… ({len(text)} characters)"


def _key_shown(key: str) -> str:
    return key if len(key) <= SHOWN_CHARS and key.isprintable() else shown(key)


class TableReader:
    """Typed access to one TOML table.

    Parameters
    ----------
    path
        The file the table came from (for messages).
    where
        Dotted field path of this table (``""`` for the root).
    table
        The parsed table.
    """

    def __init__(self, path: str, where: str, table: dict[str, Any]) -> None:
        self.path = path
        self.where = where
        self.table = table
        self._used: set[str] = set()

    # -- helpers -----------------------------------------------------------
    def field(self, key: str) -> str:
        """Dotted path of ``key`` in this table (an overlong or unprintable key quoted and cut)."""
        key = _key_shown(key)
        return f"{self.where}.{key}" if self.where else key

    def error(self, key: str, problem: str) -> MissionError:
        """A :class:`MissionError` about ``key`` of this table."""
        return MissionError(self.path, self.field(key) if key else self.where, problem)

    def has(self, key: str) -> bool:
        """Whether ``key`` is present."""
        return key in self.table

    def _get(self, key: str, default: Any) -> Any:
        self._used.add(key)
        if key not in self.table:
            if default is _MISSING:
                raise self.error(key, "missing required field")
            return default
        return self.table[key]

    # -- scalars -----------------------------------------------------------
    def float(self, key: str, default: Any = _MISSING, *, minimum: float | None = None,
              maximum: float | None = None, positive: bool = False) -> float:
        """A finite number, optionally bounded."""
        v = self._get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(key, f"expected a number, got {type(v).__name__} {shown(v)}")
        if isinstance(v, int) and abs(v) > MAX_MAGNITUDE:
            raise self.error(key, f"magnitude must be ≤ {MAX_MAGNITUDE:g} (the bound on any mission number), "
                                  f"got {shown(v)}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error(key, f"must be finite, got {v}")
        self._check_bounds(key, v, minimum, maximum, positive)
        self._check_sane(key, np.array([v]), positive)
        return v

    def int(self, key: str, default: Any = _MISSING, *, minimum: int | None = None,
            maximum: int | None = None) -> int:
        """An integer, optionally bounded."""
        v = self._get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {type(v).__name__} {shown(v)}")
        self._check_bounds(key, v, minimum, maximum, False)
        return int(v)

    def bool(self, key: str, default: Any = _MISSING) -> bool:
        """A boolean."""
        v = self._get(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"expected true or false, got {shown(v)}")
        return v

    def str(self, key: str, default: Any = _MISSING, *, choices: tuple[str, ...] | None = None) -> str:
        """A string, optionally one of ``choices``."""
        v = self._get(key, default)
        if not isinstance(v, str):
            raise self.error(key, f"expected a string, got {type(v).__name__} {shown(v)}")
        if choices is not None and v not in choices:
            raise self.error(key, f"must be one of {', '.join(repr(c) for c in choices)}, got {shown(v)}")
        return v

    def _check_sane(self, key: str, values: np.ndarray, positive: bool) -> None:
        """Every number within :data:`MAX_MAGNITUDE`, and positive ones at least :data:`MIN_POSITIVE`."""
        if np.any(np.abs(values) > MAX_MAGNITUDE):
            raise self.error(key, f"magnitude must be ≤ {MAX_MAGNITUDE:g} (the bound on any mission number), "
                                  f"got {shown(values.tolist() if values.size > 1 else float(values[0]))}")
        if positive and np.any(values < MIN_POSITIVE):
            raise self.error(key, f"must be ≥ {MIN_POSITIVE:g} (the bound on a positive mission number), "
                                  f"got {shown(values.tolist() if values.size > 1 else float(values[0]))}")

    def _check_bounds(self, key: str, v: float, minimum: float | None, maximum: float | None,
                      positive: bool) -> None:
        if positive and not v > 0:
            raise self.error(key, f"must be > 0, got {v}")
        if minimum is not None and v < minimum:
            raise self.error(key, f"must be ≥ {minimum}, got {v}")
        if maximum is not None and v > maximum:
            raise self.error(key, f"must be ≤ {maximum}, got {v}")

    # -- vectors -----------------------------------------------------------
    def vector(self, key: str, length: int | None = None, default: Any = _MISSING, *,
               minimum: float | None = None, positive: bool = False) -> np.ndarray:
        """A list of finite numbers (read-only array)."""
        v = self._get(key, default)
        return self.as_vector(key, v, length, minimum=minimum, positive=positive)

    def as_vector(self, key: str, v: Any, length: int | None = None, *, minimum: float | None = None,
                  positive: bool = False) -> np.ndarray:
        """Validate an already-fetched value as a numeric vector."""
        if not isinstance(v, (list, tuple)) or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
            raise self.error(key, f"expected a list of numbers, got {shown(v)}")
        if length is not None and len(v) != length:
            raise self.error(key, f"expected {length} numbers, got {len(v)}")
        if any(isinstance(x, int) and abs(x) > MAX_MAGNITUDE for x in v):
            raise self.error(key, f"magnitude must be ≤ {MAX_MAGNITUDE:g} (the bound on any mission number), "
                                  f"got {shown(list(v))}")
        arr = np.array(v, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise self.error(key, "all numbers must be finite")
        if positive and np.any(arr <= 0):
            raise self.error(key, f"all numbers must be > 0, got {shown(list(v))}")
        if minimum is not None and np.any(arr < minimum):
            raise self.error(key, f"all numbers must be ≥ {minimum}, got {shown(list(v))}")
        self._check_sane(key, arr, positive)
        arr.setflags(write=False)
        return arr

    def matrix(self, key: str, columns: int, default: Any = _MISSING) -> np.ndarray:
        """A list of equal-length numeric lists (rows)."""
        v = self._get(key, default)
        if not isinstance(v, list) or not v:
            raise self.error(key, f"expected a non-empty list of {columns}-number lists")
        rows = [self.as_vector(f"{key}[{i}]", row, columns) for i, row in enumerate(v)]
        arr = np.array(rows)
        arr.setflags(write=False)
        return arr

    # -- tables ------------------------------------------------------------
    def table_reader(self, key: str, required: bool = True) -> "TableReader":
        """The sub-table ``key`` (an empty one if optional and absent)."""
        if required and key not in self.table:
            self._used.add(key)
            raise self.error(key, "missing required table")
        v = self._get(key, {})
        if not isinstance(v, dict):
            raise self.error(key, f"expected a table, got {type(v).__name__}")
        return TableReader(self.path, self.field(key), v)

    def array_of_tables(self, key: str, required: bool = True) -> Iterator["TableReader"]:
        """Each table of the array ``[[key]]``."""
        if required and key not in self.table:
            self._used.add(key)
            raise self.error(key, "missing required array of tables")
        v = self._get(key, [])
        if not isinstance(v, list) or any(not isinstance(t, dict) for t in v):
            raise self.error(key, "expected an array of tables ([[...]])")
        if required and not v:
            raise self.error(key, "must not be empty")
        for i, t in enumerate(v):
            yield TableReader(self.path, f"{self.field(key)}[{i}]", t)

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        """The value as parsed, unchecked."""
        return self._get(key, default)

    def finish(self) -> None:
        """Reject keys that no accessor consumed."""
        for key in self.table:
            if key not in self._used:
                close = difflib.get_close_matches(key, sorted(self._used), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise self.error(key, f"unknown field{hint}")
