"""Quaternion helpers are consistent with each other."""

from __future__ import annotations

import numpy as np

from ffcommon import quaternion as qt


def test_matrix_round_trip_and_product() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        q = qt.normalize(rng.normal(size=4))
        p = qt.normalize(rng.normal(size=4))
        np.testing.assert_allclose(qt.from_rotation_matrix(qt.to_rotation_matrix(q)), q, atol=1e-12)
        np.testing.assert_allclose(qt.to_rotation_matrix(qt.multiply(p, q)),
                                   qt.to_rotation_matrix(p) @ qt.to_rotation_matrix(q), atol=1e-12)


def test_euler() -> None:
    q = qt.from_euler_zyx(0.1, -0.2, 0.3)
    np.testing.assert_allclose(qt.to_euler_zyx(q), (0.1, -0.2, 0.3), atol=1e-12)
    assert abs(qt.tilt_angle(qt.from_euler_zyx(0.3, 0.0, 1.0)) - 0.3) < 1e-12
