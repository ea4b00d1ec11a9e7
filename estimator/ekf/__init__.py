"""The extended Kalman filter over pose, body twist, calibration and floor ripple
(:mod:`estimator.ekf.filter` describes the model; each part has its module here)."""

from trimouse.estimator.ekf.filter import EkfOdometry
from trimouse.estimator.ekf.kernel_step import HAVE_NUMBA
from trimouse.estimator.ekf.observability import (
    calibration_prior_variance,
    observable_projector,
    unobservable_calibration_directions,
)

__all__ = [
    "HAVE_NUMBA",
    "EkfOdometry",
    "calibration_prior_variance",
    "observable_projector",
    "unobservable_calibration_directions",
]
