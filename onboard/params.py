"""The agent's parameter table, served over the MAVLink parameter protocol.

A small typed table: each parameter has a name (at most 16 characters, as
``PARAM_VALUE.param_id``), a type (INT32 or REAL32), limits and a unit. The
agent registers what it exposes (identity, gains, failsafe settings) and may
attach a callback that applies a new value. Values travel in the float
``param_value`` field with the *bytewise* encoding of the MAVLink spec (an
INT32 is the same four bytes reinterpreted), which is what PX4, MAVSDK and
QGroundControl default to.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from enum import IntEnum

import numpy as np

from ffcommon.control_config import IndiGains
from ffcommon.mission import CLIMB_TIME_RANGE_S, TAKEOFF_ALTITUDE_RANGE_M, Mission
from onboard.errors import ParamError
from onboard.phases import FailsafeAction, FailsafeSettings

MAX_NAME = 16

INDI_GAINS: tuple[tuple[str, str, str], ...] = (
    ("k_x", "KX", "1/s^2"), ("k_v", "KV", "1/s"), ("k_a", "KA", ""), ("k_xi", "KXI", "1/s^2"),
    ("k_omega", "KOM", "1/s"))
"""The INDI gain vectors offered as ``IND_<label>_<X|Y|Z>``: field of :class:`IndiGains`, label, unit."""
GAIN_FACTOR: float = 1.5
"""A PARAM_SET may move an INDI gain to at most this factor above or below the mission's value.

The loops are ``(1 + K_a) s² + K_v s + K_x`` (position) and ``s² + K_Ω s + K_ξ`` (attitude, once the angular
INDI cancels the moment model): stable for positive gains, so gains stay positive, and within a factor 1.5
of the tuned set their natural frequencies move by at most 22 % and their damping by at most 1.5: the
attitude loop stays several times faster than the position loop and far below the filters and the control
rate, as in the tuned set. The old limits (0..10⁴) let one PARAM_SET switch a loop off or put a 100 rad/s
attitude loop on a 250 Hz controller. Within the factor a set is sane, not proven stable: in closed-loop
simulation of the case-study vehicle with its noise and disturbances, some combinations ±15 % from the
defaults already end in rotor-saturation limit cycles, so re-tuning belongs on a test stand."""
K_A_MAX: float = 1.0
"""Largest acceleration-feedback gain K_a settable (a mission's larger value stays settable up to itself):
K_a only adds the virtual mass ``1 + K_a``; beyond 1 it mostly feeds accelerometer noise through."""
FILTER_CUTOFF_MIN_HZ: float = 10.0
"""Lowest INDI filter cut-off settable (Hz): below it the filter's lag (≈ 1/(2π f_c)) nears the attitude loop's
time constant, and INDI's increments act on stale signals."""
FILTER_CUTOFF_MAX_FRACTION: float = 0.4
"""Highest INDI filter cut-off settable, as a fraction of the control rate (and at most
:data:`FILTER_CUTOFF_MAX_HZ`): below Nyquist with room for the bilinear design."""
FILTER_CUTOFF_MAX_HZ: float = 100.0
"""Highest INDI filter cut-off settable at any control rate (Hz)."""


class ParamType(IntEnum):
    """The MAV_PARAM_TYPE values used here."""

    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter's definition."""

    name: str
    """Name, at most 16 ASCII characters (upper case by convention)."""
    type: ParamType
    """Wire type."""
    default: float
    """Initial value (an integer for INT32)."""
    minimum: float
    """Smallest accepted value, in the parameter's unit."""
    maximum: float
    """Largest accepted value, in the parameter's unit."""
    unit: str
    """Unit (``"m"``, ``"s"``, ``"1/s^2"``, ``""`` for enums and ids)."""
    description: str
    """What it does."""
    read_only: bool = False
    """Whether PARAM_SET is refused."""


def encode_value(ptype: ParamType, value: float) -> float:
    """The float that goes into ``param_value`` (bytewise for INT32)."""
    if ptype == ParamType.INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(ptype: int, raw: float) -> float:
    """Inverse of :func:`encode_value` for a received ``param_value``."""
    if ptype == ParamType.INT32:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


class ParamTable:
    """Ordered, typed parameters with validation and change callbacks."""

    def __init__(self) -> None:
        self._specs: list[ParamSpec] = []
        self._index: dict[str, int] = {}
        self._values: list[float] = []
        self._on_change: list[Callable[[str, float], None] | None] = []
        self.version = 0
        """Incremented by every :meth:`set`: a reader caches what it derives from the values until it changes."""

    def register(self, spec: ParamSpec, on_change: Callable[[str, float], None] | None = None) -> None:
        """Add a parameter; ``on_change(name, value)`` runs after each accepted set."""
        if not spec.name or len(spec.name) > MAX_NAME or not spec.name.isascii():
            raise ParamError(spec.name, f"names are 1..{MAX_NAME} ASCII characters")
        if spec.name in self._index:
            raise ParamError(spec.name, "registered twice")
        self._check(spec, spec.default)
        self._index[spec.name] = len(self._specs)
        self._specs.append(spec)
        self._values.append(float(spec.default))
        self._on_change.append(on_change)

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __iter__(self) -> Iterator[ParamSpec]:
        return iter(self._specs)

    def index_of(self, name: str) -> int:
        """Position of ``name`` (the ``param_index`` on the wire)."""
        try:
            return self._index[name]
        except KeyError:
            raise ParamError(name, "no such parameter") from None

    def spec(self, name_or_index: str | int) -> ParamSpec:
        """The definition of a parameter by name or index."""
        if isinstance(name_or_index, int):
            if not 0 <= name_or_index < len(self._specs):
                raise ParamError(f"#{name_or_index}", f"index out of range 0..{len(self._specs) - 1}")
            return self._specs[name_or_index]
        return self._specs[self.index_of(name_or_index)]

    def get(self, name: str) -> float:
        """Current value."""
        return self._values[self.index_of(name)]

    def make_read_only(self, name: str) -> None:
        """Refuse every further PARAM_SET of ``name`` (it keeps its value and stays listed)."""
        i = self.index_of(name)
        self._specs[i] = replace(self._specs[i], read_only=True)

    def set(self, name: str, value: float) -> float:
        """Validate and store ``value``; returns the stored value.

        Raises
        ------
        ParamError
            Unknown, read-only, not finite, not an integer for INT32, or out of limits.
        """
        i = self.index_of(name)
        spec = self._specs[i]
        if spec.read_only:
            raise ParamError(name, "is read-only")
        self._check(spec, value)
        self._values[i] = float(value)
        self.version += 1
        callback = self._on_change[i]
        if callback is not None:
            callback(name, float(value))
        return self._values[i]

    @staticmethod
    def _check(spec: ParamSpec, value: float) -> None:
        if not math.isfinite(value):
            raise ParamError(spec.name, f"value {value} is not finite")
        if spec.type == ParamType.INT32 and value != int(value):
            raise ParamError(spec.name, f"value {value} is not an integer")
        if not spec.minimum <= value <= spec.maximum:
            limits = f"[{spec.minimum:g}, {spec.maximum:g}] {spec.unit}".rstrip()
            raise ParamError(spec.name, f"value {value:g} outside {limits}")


def _gain_limits(value: float, key: str) -> tuple[float, float]:
    """The settable range of one INDI gain entry whose mission value is ``value`` (see :data:`GAIN_FACTOR`)."""
    if key == "k_a":
        return 0.0, max(K_A_MAX, value)
    return value / GAIN_FACTOR, value * GAIN_FACTOR


def indi_parameter_names() -> tuple[str, ...]:
    """Names of the INDI parameters (:func:`standard_parameters` offers them when the agent flies INDI)."""
    return tuple(f"IND_{label}_{axis}" for _, label, _ in INDI_GAINS for axis in "XYZ") + ("IND_FILT_HZ",)


def indi_gains(table: ParamTable, gains: IndiGains) -> IndiGains:
    """``gains`` with the gain vectors and filter cut-off the ``IND_*`` parameters of ``table`` hold now."""
    vectors = {key: np.array([table.get(f"IND_{label}_{axis}") for axis in "XYZ"]) for key, label, _ in INDI_GAINS}
    return replace(gains, filter_cutoff_hz=table.get("IND_FILT_HZ"), **vectors)


def standard_parameters(mission: Mission, vehicle_id: int, failsafe: FailsafeSettings | None = None,
                        controller: str | None = None) -> ParamTable:
    """The parameters every agent exposes: identity, take-off, failsafes and, when it flies INDI, INDI's gains.

    Names follow PX4 where MAVSDK looks for one (``MIS_TAKEOFF_ALT`` is what
    MAVSDK's ``set_takeoff_altitude`` writes); the rest are prefixed ``FF_``,
    ``FS_`` and ``IND_``. The agent may attach callbacks with its own table.
    The ``IND_*`` gains (limits: :data:`GAIN_FACTOR`, :data:`K_A_MAX`,
    :data:`FILTER_CUTOFF_MIN_HZ`) are offered only with the INDI controller
    (``controller``, default the mission's ``controller.kind``): the SMC
    baseline uses none of them. The agent applies them between two control
    periods (:meth:`onboard.indi.IndiController.retune`).
    """
    fs = failsafe if failsafe is not None else FailsafeSettings()
    t = ParamTable()
    leader = mission.team.leader
    actions = max(a.value for a in FailsafeAction)
    i32, f32 = ParamType.INT32, ParamType.REAL32
    t.register(ParamSpec("SYSID_THISMAV", i32, vehicle_id, 1, 250, "", "MAVLink system id of this vehicle", True))
    t.register(ParamSpec("FF_IS_LEADER", i32, int(vehicle_id == leader), 0, 1, "", "1 if this vehicle leads", True))
    t.register(ParamSpec("FF_LEADER_ID", i32, leader, 1, 250, "", "System id of the team leader", True))
    t.register(ParamSpec("MIS_TAKEOFF_ALT", f32, mission.takeoff.altitude_m, *TAKEOFF_ALTITUDE_RANGE_M, "m",
                         "Take-off altitude above ground used when NAV_TAKEOFF gives none"))
    t.register(ParamSpec("FF_CLIMB_TIME", f32, mission.takeoff.climb_time_s, *CLIMB_TIME_RANGE_S, "s",
                         "Take-off climb duration"))
    t.register(ParamSpec("FS_GCS_TIMEOUT", f32, fs.gcs_loss_timeout_s, 0.5, 60.0, "s",
                         "No GCS heartbeat for this long means the GCS link is lost"))
    t.register(ParamSpec("FS_GCS_ACTION", i32, int(fs.gcs_loss_action), 0, actions, "",
                         "GCS link loss: 0 continue, 1 hold, 2 land, 3 hold then land"))
    t.register(ParamSpec("FS_OBS_ACTION", i32, int(fs.observer_loss_action), 0, actions, "",
                         "Observer not converged: 0 continue, 1 hold, 2 land, 3 hold then land"))
    t.register(ParamSpec("FS_HOLD_LAND_T", f32, fs.hold_then_land_s, 0.0, 600.0, "s",
                         "Hold time before landing (action 3)"))
    t.register(ParamSpec("FS_GEOF_ACTION", i32, int(fs.geofence_action), 0, actions, "", "Geofence breach action"))
    t.register(ParamSpec("FF_LAND_SPEED", f32, fs.land_speed_m_s, 0.1, 5.0, "m/s", "Landing descent speed"))
    if (controller if controller is not None else mission.controller.kind) != "indi":
        return t
    gains = mission.controller.indi
    for key, label, unit in INDI_GAINS:
        for axis, value in zip("XYZ", getattr(gains, key)):
            lo, hi = _gain_limits(float(value), key)
            t.register(ParamSpec(f"IND_{label}_{axis}", f32, float(value), lo, hi, unit,
                                 f"INDI gain {key} along {axis}"))
    fc = gains.filter_cutoff_hz
    top = min(FILTER_CUTOFF_MAX_FRACTION * mission.sim.control_rate_hz, FILTER_CUTOFF_MAX_HZ)
    t.register(ParamSpec("IND_FILT_HZ", f32, fc, min(FILTER_CUTOFF_MIN_HZ, fc), max(top, fc), "Hz",
                         "INDI filter cut-off (IMU and rotor speeds)"))
    return t
