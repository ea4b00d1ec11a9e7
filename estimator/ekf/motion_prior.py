r"""The EKF's motion prior: the twist within the robot's limits, the calibration's random
walk, the floor ripple's decay, and the narrower twist prior the isolation is scored with.

Per frame of length T the twist may change by ``max_accel_mm_s2 * T`` (and
``max_angular_accel_rad_s2 * T``) at one standard deviation, so the prior never holds an
estimate back from a manoeuvre; it serves the gate's isolation and coasting.
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.ekf.model import MeasurementModel
from trimouse.estimator.ekf.observability import observable_projector
from trimouse.estimator.state import S

_N_CALIB = S.dim_calib
CHANGE_MEMORY_S = 0.25  # time constant of the twist's recent change, for isolation
ISOLATION_FLOOR = 0.1  # the isolation's twist prior: at least this share of the limits
ISOLATION_GAIN = 4.0  # ... and at most this many times the twist's recent mean square change


class MotionPrior:
    """The process model's part of :class:`estimator.ekf.EkfOdometry` (a mixin: it works on
    the filter's state ``x``, ``P``)."""

    x: np.ndarray
    P: np.ndarray
    _model: MeasurementModel

    def _init_motion_prior(self, cfg: EstimatorConfig) -> None:
        # the robot's limits over one frame: (a_max T)^2 per frame (see _process_noise)
        self._twist_limits = np.array(
            [cfg.max_accel_mm_s2, cfg.max_accel_mm_s2, cfg.max_angular_accel_rad_s2]
        )
        proj = observable_projector()
        qc = np.zeros(_N_CALIB)
        qc[S.calib_res_offsets()] = cfg.res_walk_per_sqrt_m**2
        qc[S.calib_misalign_offsets()] = cfg.misalign_walk_rad_per_sqrt_m**2
        self._q_calib_per_m = proj @ np.diag(qc) @ proj
        self._twist_change2 = (self._twist_limits * cfg.frame_period_s) ** 2  # limits at first
        # the calibration Jacobian's linearisation point (calib_linearisation_s): the smoothed
        # twist and its trend per second, updated in place by the numpy step and the kernels
        self._lin_twist = np.zeros(6)

    def _process_noise(self, dt: float) -> None:
        """Step 1a: the twist within the robot's limits over the frame, the calibration's
        random walk (per metre driven), the ripple moving on along each sensor's travel
        (Gauss-Markov in distance). All from the prior twist."""
        model = self._model
        tw = self.x[S.twist]
        qtw = (self._twist_limits * dt) ** 2
        qc = None
        if self.self_calibration:
            dist_m = (math.hypot(tw[0], tw[1]) + abs(tw[2]) * model.mean_radius_mm) * dt
            qc = self._q_calib_per_m * (dist_m * 1e-3)
        decay = q_rip = None
        if self.ripple:
            decay = np.exp(-model.sensor_travel_mm(tw, dt) / self._ripple_len_mm)
            q_rip = self._ripple_var * (1.0 - decay * decay)
        if self._kf is not None:
            self._process_noise_filterpy(qtw, qc, decay, q_rip)
            return
        p = self.P
        if decay is not None:
            rp = S.ripple
            p[rp] *= decay[:, None]
            p[:, rp] *= decay[None, :]
            p[self._rip_idx, self._rip_idx] += q_rip
            self.x[rp] *= decay
        p[self._tw_idx, self._tw_idx] += qtw
        if qc is not None:
            p[S.calib, S.calib] += qc

    def _change_memory(self, dt: float) -> float:
        return math.exp(-dt / CHANGE_MEMORY_S)

    def _isolation_cov(self, s: np.ndarray, hv: np.ndarray, dt: float) -> np.ndarray:
        """S with the twist's prior narrowed from the robot's limits to what the twist has
        been doing (4 x the recent mean square change per frame, at least a tenth of the
        limits): the leave-one-out hypotheses are told apart by the motion prior, and
        a limit-wide prior lets a faulty sensor's reading pass for a manoeuvre. Only the
        isolation is scored with it; the estimate keeps the limits."""
        lim = (self._twist_limits * dt) ** 2
        narrow = np.clip(ISOLATION_GAIN * self._twist_change2, ISOLATION_FLOOR**2 * lim, lim)
        g = hv * dt
        return s - (g * (lim - narrow)) @ g.T

    def _remember_twist_change(self, dt: float, tw_prior: np.ndarray) -> None:
        """The twist's recent mean square change per frame (for :meth:`_isolation_cov`)."""
        lam = self._change_memory(dt)
        self._twist_change2 = lam * self._twist_change2 + (1.0 - lam) * np.square(
            self.x[S.twist] - tw_prior
        )
