r"""What the mice cannot observe, and the EKF's initial covariance built around it.

From the mice alone three kinds of direction are not observable (docs/model.md): the global
scale (all resolutions together against the speed: :math:`a \to a + \epsilon`,
:math:`\xi \to e^{-\epsilon}\xi` leaves every count unchanged), the common orientation of
the sensors together with their positions (a rotation of the whole rig: :math:`\psi_i \to
\psi_i + \beta`, :math:`p_i \to R(\beta)p_i`, :math:`v \to R(\beta)v`), and the
reference point (:math:`p_i \to p_i + c`, :math:`v \to v - \omega Jc`). This filter holds
the positions at their given values, so of these only the global scale is exactly
unobservable in its state; the common misalignment :math:`\bar b` is then observable
only through the positions it was given (a rotation of the rig without its positions),
i.e. no better than the positions are known, and is treated as unobservable too.
:func:`unobservable_calibration_directions` gives the two directions (mean log
resolution, mean misalignment); ``tests/estimator/test_observability.py`` shows the rank of the
mice's Fisher information and its null space.

Handling: the calibration random walk is projected onto the complement of these two
directions (:math:`\Pi = I - UU^\top`), so they receive no process noise, and the
calibration's prior is projected too, so the gain never moves them (the mice give them
no information): the mean log resolution and the mean misalignment stay exactly at the
given parameters. How well the given scale is known is not lost: the mean of the
resolutions' prior variance (from the parameters' ``*_std``, else ``res_prior_std``)
becomes the variance of g, which only the pose sees, so that the pose's covariance says
what a wrong scale does to it. The observable combinations (resolution ratios between
sensors and axes, relative misalignments) are estimated. A gyro or an absolute fix makes
the rest observable: :meth:`EkfOdometry.update_measurement` takes any extra measurement
(z, h, H, R) over the full state.
"""

from __future__ import annotations

import numpy as np
from trimouse.estimator.noise import PHASE_UNKNOWN_COUNT2
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import N_SENSORS
from trimouse.estimator.state import S

_N_CALIB = S.dim_calib
_POSE0_VAR_MM2 = 1e-6
_POSE0_VAR_RAD2 = 1e-12


def unobservable_calibration_directions() -> np.ndarray:
    """U (9, 2): unit directions in the calibration sub-state the mice cannot observe.

    Column 0: all log resolutions together (global scale); column 1: all misalignments
    together (common orientation, held with the positions).
    """
    u = np.zeros((_N_CALIB, 2))
    u[S.calib_res_offsets(), 0] = 1.0
    u[S.calib_misalign_offsets(), 1] = 1.0
    return u / np.linalg.norm(u, axis=0)


def calibration_prior_variance(params: RobotParams) -> np.ndarray:
    """Prior variance (9,) of the calibration states: each resolution's and orientation's
    standard deviation where the parameters give one (``res_x_mm_std`` relative to its
    value: a log ratio), else the configured ``res_prior_std`` and ``misalign_prior_std_rad``."""
    cfg = params.estimator
    out = np.empty(_N_CALIB)
    for i, sp in enumerate(params.sensors):
        stds = (
            cfg.res_prior_std if sp.res_x_mm_std is None else sp.res_x_mm_std / sp.res_x_mm,
            cfg.res_prior_std if sp.res_y_mm_std is None else sp.res_y_mm_std / sp.res_y_mm,
            cfg.misalign_prior_std_rad
            if sp.orientation_rad_std is None
            else sp.orientation_rad_std,
        )
        out[3 * i : 3 * i + 3] = np.square(stds)
    return out


def observable_projector() -> np.ndarray:
    """Pi (9, 9) = I - U U^T: removes the unobservable calibration directions."""
    u = unobservable_calibration_directions()
    return np.eye(_N_CALIB) - u @ u.T


def initial_covariance(params: RobotParams, self_calibration: bool, ripple: bool) -> np.ndarray:
    """P (S.dim, S.dim) at the start: the pose known, the twist's and the calibration's
    priors, the ripple stationary, each residual's sub-count phase unknown."""
    cfg = params.estimator
    n = S.dim
    p0 = np.zeros(n)
    p0[S.position] = _POSE0_VAR_MM2  # the start pose is the origin, known to 1 um
    p0[S.heading] = _POSE0_VAR_RAD2
    p0[S.velocity] = cfg.twist_prior_std_mm_s**2
    p0[S.omega] = cfg.omega_prior_std_rad_s**2
    if self_calibration:
        p0[S.calib] = calibration_prior_variance(params)
    if ripple:
        p0[S.ripple] = cfg.scale_ripple_rms**2  # stationary from the start: the floor is there
    p = np.diag(p0)
    if self_calibration:
        # Hard constraint: no prior variance, no process noise along the unobservable
        # directions, so the gain never moves them (U^T K = 0, kept by Joseph form).
        # The mean log resolution's prior variance (the given parameters' scale is
        # known no better) goes to the scale state, which only the pose sees.
        proj = observable_projector()
        prior = p[S.calib, S.calib].copy()
        p[S.calib, S.calib] = proj @ prior @ proj
        u = unobservable_calibration_directions()[:, 0]
        p[S.scale, S.scale] = float(u @ prior @ u) / len(S.calib_res_offsets())
    p[S.residual, S.residual] = np.diag(
        np.full(2 * N_SENSORS, PHASE_UNKNOWN_COUNT2)
    )  # the sub-count phase of each axis at the start: unknown, ~U(0, 1)
    return p


def positive_definite_coordinates(self_calibration: bool, ripple: bool) -> np.ndarray:
    """The rows (m, S.dim) that take P to the coordinates it is positive definite in: pose,
    twist, the observable calibration, the ripple when modelled, the scale, the residual."""
    n = S.dim
    if self_calibration:
        w, vecs = np.linalg.eigh(observable_projector())
        v = vecs[:, w > 0.5]  # (9, 7): the observable calibration coordinates
    else:
        v = np.zeros((_N_CALIB, 0))  # calibration held: no calibration coordinates
    blocks = [np.eye(n)[: S.calib.start], v.T @ np.eye(n)[S.calib]]
    if ripple:
        blocks.append(np.eye(n)[S.ripple])
    if self_calibration:
        blocks.append(np.eye(n)[[S.scale]])
    blocks.append(np.eye(n)[S.residual])
    return np.vstack(blocks)
