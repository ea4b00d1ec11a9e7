"""The compiled kernels' facts from their one source: the state offsets from
estimator.state, the twist matrix from estimator.kinematics."""

from __future__ import annotations

import numpy as np
from trimouse.estimator import _kernel_layout as L
from trimouse.estimator._ekf_kernel_model import twist_matrix_into as compiled_twist_matrix
from trimouse.estimator.kinematics import Geometry, twist_jacobian, twist_matrix_into
from trimouse.estimator.records import N_SENSORS
from trimouse.estimator.state import S


def _geometry(seed: int) -> Geometry:
    rng = np.random.default_rng(seed)
    angles = np.radians([90.0, 210.0, 330.0]) + rng.normal(0, 0.05, 3)
    return Geometry(
        positions_mm=60.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1),
        orientations_rad=np.radians([0.0, 120.0, 240.0]) + rng.normal(0, 0.03, 3),
        counts_per_mm=(1.0 / 0.0635) * (1.0 + rng.normal(0, 0.1, (3, 2))),
        y_signs=np.array([-1.0, 1.0, -1.0]),
    )


def _jp(geometry: Geometry) -> np.ndarray:
    p = geometry.positions_mm
    return np.stack([-p[:, 1], p[:, 0]], axis=1)  # J p, J = [[0, -1], [1, 0]]


def test_entrywise_twist_matrix_is_the_matrix_product_form():
    g = _geometry(5)
    out = np.full((2 * N_SENSORS, 3), np.nan)
    twist_matrix_into(g.counts_per_mm, g.orientations_rad, g.y_signs, _jp(g), out)
    np.testing.assert_allclose(out, twist_jacobian(g), rtol=1e-13, atol=1e-9)


def test_the_kernels_compile_the_same_twist_matrix_to_the_bit():
    g = _geometry(6)
    args = (g.counts_per_mm, g.orientations_rad, g.y_signs, _jp(g))
    python, compiled = np.empty((6, 3)), np.empty((6, 3))
    twist_matrix_into(*args, python)
    compiled_twist_matrix(*args, compiled)
    assert np.array_equal(python, compiled)


def test_kernel_offsets_name_the_layouts_states():
    assert (L.X, L.Y, L.HEADING) == (S.position.start, S.position.start + 1, S.heading)
    assert (L.VX, L.VY, L.OMEGA) == (S.velocity.start, S.velocity.start + 1, S.omega)
    assert L.TWIST == S.twist.start and L.SCALE == S.scale
    for sensor in range(N_SENSORS):
        res = S.res(sensor + 1)
        assert L.res_index(sensor, 0) == res.start and L.res_index(sensor, 1) == res.start + 1
        assert L.misalign_index(sensor) == S.misalign(sensor + 1).start
        assert L.RIPPLE + sensor == S.ripple_of(sensor + 1)
    flags = {
        "calib": [L.is_calib(i) for i in range(S.dim)],
        "ripple": [L.is_ripple(i) for i in range(S.dim)],
        "residual": [L.is_residual(i) for i in range(S.dim)],
    }
    for name, sl in (("calib", S.calib), ("ripple", S.ripple), ("residual", S.residual)):
        assert flags[name] == [sl.start <= i < sl.stop for i in range(S.dim)]
    assert (L.MOTION, L.MOTION + L.N_MOTION) == (S.motion.start, S.motion.stop)
