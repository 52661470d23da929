"""Binary payloads of the agent-to-agent wire (zenoh ``ref``, ``est``, ``health``).

Little-endian, fixed size, versioned. Every payload starts with the same
28-byte header::

    offset size type  field
    0      1    u8    version (= WIRE_VERSION)
    1      1    u8    kind: 1 ref (leader reference), 2 est (follower estimate), 3 health
    2      2    u16   sender: system id of the publishing agent
    4      4    u32   sequence: control-step index k of the sample
    8      8    f64   time_s: vehicle time the sample is for (s)
    16     8    i64   sent_unix_ns: sender's wall clock when it was put (ns; latency only)
    24     2    u16   flags: bit 0 converged, bit 1 leader
    26     2    u16   reserved (0)

then, for ``ref``/``est`` (172 bytes in all), the 18 numbers of
:meth:`ffcommon.reference.ReferenceSample.to_vector` as f64 (position orders
0..4 × x, y, z, then ψ, ψ̇, ψ̈); for ``health`` (52 bytes) three f64:
the largest disagreement with a neighbour (m), the age of the newest
neighbour sample (s), the number of live neighbours.

A receiver decodes with :func:`decode_sample` / :func:`decode_health`, which
check the size, version, kind, that the sender matches the key the payload
arrived on, that every number is finite and at most :data:`SAMPLE_VALUE_LIMIT`
in magnitude, and that the sample is neither
older than ``max_age_s`` nor further than ``max_age_s`` in the future of the
receiver's clock; anything else raises :class:`onboard.errors.WireError`
with a reason that :class:`DropCounts` tallies.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from ffcommon.reference import N_VALUES, ReferenceSample
from onboard.errors import WireError

WIRE_VERSION: int = 1
"""Version byte of every payload."""
HEADER = struct.Struct("<BBHIdqHH")
SAMPLE_BODY = struct.Struct(f"<{N_VALUES}d")
HEALTH_BODY = struct.Struct("<3d")
_SAMPLE = struct.Struct(f"<BBHIdqHH{N_VALUES}d")
SAMPLE_VALUE_LIMIT = 1.0e4
"""Largest magnitude of any number of a sample (m, m/s, ... rad): 10 km is past any workspace, and a flown
trajectory's derivatives and unwrapped yaw stay orders of magnitude below it; a neighbour that sends more is
faulty, whatever its credentials."""
"""Header and body of a ``ref``/``est`` payload in one struct (one call per payload each way)."""
SAMPLE_SIZE: int = HEADER.size + SAMPLE_BODY.size
"""Bytes in a ``ref``/``est`` payload (172)."""
HEALTH_SIZE: int = HEADER.size + HEALTH_BODY.size
"""Bytes in a ``health`` payload (52)."""
FLAG_CONVERGED: int = 0x1
FLAG_LEADER: int = 0x2


class Kind(IntEnum):
    """What a payload carries."""

    REF = 1
    EST = 2
    HEALTH = 3


_KIND_OF = {int(k): k for k in Kind}


@dataclass(frozen=True)
class SampleMessage:
    """A decoded ``ref`` or ``est`` payload."""

    kind: Kind
    """REF (the leader's reference) or EST (a follower's estimate)."""
    sender: int
    """System id of the publisher."""
    sequence: int
    """Control-step index of the sample."""
    sample: ReferenceSample
    """The 18 numbers at ``sample.time_s`` (vehicle time, s)."""
    sent_unix_ns: int
    """Sender's wall clock at put time (ns)."""
    flags: int
    """FLAG_* bits."""

    @property
    def converged(self) -> bool:
        """The sender's own health verdict when it published."""
        return bool(self.flags & FLAG_CONVERGED)


@dataclass(frozen=True)
class HealthMessage:
    """A decoded ``health`` payload."""

    sender: int
    """System id of the publisher."""
    sequence: int
    """Control-step index."""
    time_s: float
    """Vehicle time of the verdict (s)."""
    sent_unix_ns: int
    """Sender's wall clock at put time (ns)."""
    converged: bool
    """Whether the sender considers its estimate converged."""
    disagreement_m: float
    """Largest position disagreement with a live neighbour (m)."""
    newest_age_s: float
    """Age of the newest neighbour sample at the verdict (s)."""
    live_neighbours: int
    """Neighbours heard within the timeout."""


@dataclass
class DropCounts:
    """Payloads rejected on receipt, by reason (mutable tally owned by one receiver)."""

    by_reason: dict[str, int] = field(default_factory=dict)
    """Count per :attr:`onboard.errors.WireError.reason`."""

    def add(self, reason: str) -> None:
        """Count one drop."""
        self.by_reason[reason] = self.by_reason.get(reason, 0) + 1

    @property
    def total(self) -> int:
        """All drops."""
        return sum(self.by_reason.values())


def encode_sample(kind: Kind, sender: int, sequence: int, sample: ReferenceSample,
                  sent_unix_ns: int, flags: int = 0) -> bytes:
    """Pack a ``ref``/``est`` payload (172 bytes)."""
    if kind not in (Kind.REF, Kind.EST):
        raise ValueError(f"encode_sample carries ref or est, not {kind!r}")
    position = np.asarray(sample.position, dtype=float).reshape(15).tolist()
    yaw = np.asarray(sample.yaw, dtype=float).reshape(3).tolist()
    return _SAMPLE.pack(WIRE_VERSION, int(kind), sender, sequence & 0xFFFFFFFF, float(sample.time_s),
                        int(sent_unix_ns), flags, 0, *position, *yaw)


def encode_health(sender: int, sequence: int, time_s: float, sent_unix_ns: int, converged: bool,
                  disagreement_m: float, newest_age_s: float, live_neighbours: int) -> bytes:
    """Pack a ``health`` payload (52 bytes); infinities are sent as NaN-free large numbers."""
    big = 1e300
    dis = min(float(disagreement_m), big) if not math.isnan(disagreement_m) else big
    age = min(float(newest_age_s), big) if not math.isnan(newest_age_s) else big
    head = HEADER.pack(WIRE_VERSION, int(Kind.HEALTH), sender, sequence & 0xFFFFFFFF, float(time_s),
                       int(sent_unix_ns), FLAG_CONVERGED if converged else 0, 0)
    return head + HEALTH_BODY.pack(dis, age, float(live_neighbours))


def _check_header(version: int, k: int, sender: int, time_s: float, kind: Kind | tuple[Kind, ...],
                  expected_sender: int, now_s: float, max_age_s: float) -> Kind:
    """The checks every payload's header passes, in this order; its kind."""
    if version != WIRE_VERSION:
        raise WireError("version", f"version {version}, expected {WIRE_VERSION}")
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if k not in kinds:  # an IntEnum compares equal to its int
        raise WireError("kind", f"kind {k}, expected {[int(x) for x in kinds]}")
    if sender != expected_sender:
        raise WireError("sender", f"sender {sender} on the key of agent {expected_sender}")
    if not math.isfinite(time_s):
        raise WireError("nan", "timestamp is not finite")
    if now_s - time_s > max_age_s:
        raise WireError("stale", f"sample of t={time_s:.4f} s is {now_s - time_s:.4f} s old (> {max_age_s} s)")
    if time_s - now_s > max_age_s:
        raise WireError("future", f"sample of t={time_s:.4f} s is {time_s - now_s:.4f} s ahead of the receiver")
    return _KIND_OF[k]


def _header(payload: bytes, size: int, kind: Kind | tuple[Kind, ...], expected_sender: int,
            now_s: float, max_age_s: float) -> tuple:
    if len(payload) != size:
        raise WireError("size", f"{len(payload)} bytes, expected {size}")
    version, k, sender, seq, time_s, sent_ns, flags, _ = HEADER.unpack_from(payload)
    return (_check_header(version, k, sender, time_s, kind, expected_sender, now_s, max_age_s), sender, seq, time_s,
            sent_ns, flags)


def decode_sample(payload: bytes, expected_sender: int, now_s: float, max_age_s: float,
                  kind: Kind | tuple[Kind, ...] = (Kind.REF, Kind.EST)) -> SampleMessage:
    """Unpack and validate a ``ref``/``est`` payload.

    Parameters
    ----------
    payload
        The bytes as received.
    expected_sender
        The agent whose key the payload arrived on.
    now_s
        Receiver's vehicle time (s).
    max_age_s
        Largest accepted |now_s − time_s| (s).
    kind
        Accepted kind(s).

    Raises
    ------
    WireError
        ``size``, ``version``, ``kind``, ``sender``, ``nan``, ``range``, ``stale`` or ``future``.
    """
    payload = bytes(payload)
    if len(payload) != SAMPLE_SIZE:
        raise WireError("size", f"{len(payload)} bytes, expected {SAMPLE_SIZE}")
    fields = _SAMPLE.unpack(payload)
    version, k, sender, seq, time_s, sent_ns, flags = fields[:7]
    k = _check_header(version, k, sender, time_s, kind, expected_sender, now_s, max_age_s)
    numbers = fields[8:]
    try:
        total = math.fsum(numbers)  # inf or nan exactly when one of the numbers is
    except OverflowError:  # finite numbers whose partial sums overflow: all finite
        total = 0.0
    except ValueError:  # inf and -inf among them
        total = math.nan
    if not math.isfinite(total):
        bad = sum(1 for x in numbers if not math.isfinite(x))
        raise WireError("nan", f"{bad} of {N_VALUES} values are not finite")
    values = np.array(numbers)
    if np.abs(values).max() > SAMPLE_VALUE_LIMIT:
        raise WireError("range", f"a value of {np.abs(values).max():.3g} exceeds {SAMPLE_VALUE_LIMIT:g} in magnitude")
    # position and yaw are views of one fresh array that nothing else holds
    return SampleMessage(k, sender, seq, ReferenceSample(time_s, values[:15].reshape(5, 3), values[15:]),
                         sent_ns, flags)


def decode_health(payload: bytes, expected_sender: int, now_s: float, max_age_s: float) -> HealthMessage:
    """Unpack and validate a ``health`` payload (same checks as :func:`decode_sample`)."""
    _, sender, seq, time_s, sent_ns, flags = _header(bytes(payload), HEALTH_SIZE, Kind.HEALTH, expected_sender,
                                                     now_s, max_age_s)
    dis, age, live = HEALTH_BODY.unpack_from(payload, HEADER.size)
    if not (math.isfinite(dis) and math.isfinite(age) and math.isfinite(live)):
        raise WireError("nan", "health values are not finite")
    return HealthMessage(sender, seq, time_s, sent_ns, bool(flags & FLAG_CONVERGED), dis, age, int(live))
