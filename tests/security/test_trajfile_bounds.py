"""Defect 15 of the issue "Hardening": the trajectory-file decoder checks its reserved bytes and bounds segment
durations (the file-level half; over MAVLink FTP in ``test_staging.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from ffcommon import gcslink, trajfile
from ffcommon.errors import TrajectoryFileError
from ffcommon.polynomial import PiecewisePolynomial
from tests.security._traj_support import patched


def _file(durations: list[float]) -> bytes:
    coeffs = np.zeros((len(durations), 4, 8))
    coeffs[:, 2, :] = -4.0
    poly = PiecewisePolynomial(0.0, np.array(durations), coeffs, "bernstein")
    return trajfile.encode(trajfile.TrajectoryFile(1, "formation", "t", poly, np.zeros(4)))


@pytest.mark.parametrize("offset, fmt, value", [(13, "<B", 1), (14, "<B", 0x80), (15, "<B", 2), (20, "<I", 1),
                                                (20, "<I", 0xFFFFFFFF)])
def test_nonzero_reserved_bytes_are_refused(offset: int, fmt: str, value: int) -> None:
    data = patched(_file([1.0]), offset, fmt, value)
    with pytest.raises(TrajectoryFileError) as exc:
        trajfile.decode(data)
    assert exc.value.reason == "reserved" and "must be zero" in exc.value.detail
    assert gcslink.REASON_BY_DECODER_CODE.get(exc.value.reason, gcslink.UploadReason.CORRUPT) == \
        gcslink.UploadReason.CORRUPT


@pytest.mark.parametrize("duration", [1e-300, 5e-324, 1e-4, 0.000999, 3600.001, 1e300, float("nan"), -1.0, 0.0])
def test_segment_durations_outside_1_ms_to_1_h_are_refused(duration: float) -> None:
    data = patched(_file([2.0, 1.0]), trajfile.HEADER_SIZE + 8, "<d", duration)  # the second segment
    with pytest.raises(TrajectoryFileError) as exc:
        trajfile.decode(data)
    assert exc.value.reason == "durations" and exc.value.detail.startswith("segment 1 lasts ")
    assert "[0.001, 3600] s" in exc.value.detail


@pytest.mark.parametrize("duration", [1e-3, 0.004, 3600.0])
def test_segment_durations_at_the_bounds_decode_and_evaluate(duration: float) -> None:
    traj = trajfile.decode(_file([duration]))
    poly = traj.polynomial
    values = poly.evaluate(poly.start_time_s + 0.5 * duration, 4)  # the compiled path divides by T**4
    assert np.all(np.isfinite(values)) and values[0, 2] == pytest.approx(-4.0)
