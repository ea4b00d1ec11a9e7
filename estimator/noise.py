r"""The count noise model: variance of each of a frame's six counts (DESIGN.md, "Time").

Symbols: :math:`\hat z` predicted counts of the frame (6,), :math:`z` measured counts,
:math:`\Delta\hat z` change of the predicted counts since the previous frame, T the frame
period, :math:`T_i` the mice's report interval, all counts raw.

.. math::
    \sigma^2 = \min(\sigma_q^2,\ m) + \sigma_0^2 + c_d\,|\hat z|
             + \big(\sqrt2\,\tau_j / T\,|\hat z|\big)^2
             + \big(g\,(T_i/T)\,|\Delta\hat z|\big)^2,
    \qquad m = \max(|\hat z|, |z|)

- quantisation: a frame's count is the difference of two cumulative quantisation errors,
  :math:`\sigma_q = \sqrt{2/12} = 0.41` count on a moving axis; the framer spreads a
  report over its poll window, which does not change the cumulative error at a frame edge
  (it interpolates between two reports' cumulative counts). On an axis moving less than a
  count per frame a count appears in a fraction :math:`m` of frames: variance about m.
  The measured :math:`|z|` enters only through this bounded term, so a faulty reading
  can raise its own variance to at most :math:`\sigma_q^2` (the gate stays sharp);
- a floor :math:`\sigma_0^2` (:data:`FLOOR_COUNT2`) keeps R positive definite at rest;
- distance: variance :math:`c_d` per count covered (surface, height);
- report-time jitter :math:`\tau_j`: count rate times the misplaced window edge;
- asynchrony of separate USB mice: each mouse's frame counts stand for a window shifted by
  up to :math:`T_i`, wrong by about that shift times the change of the count rate.
"""

from __future__ import annotations

import math

import numpy as np

from estimator.config import EstimatorConfig

FLOOR_COUNT2 = 1.0e-3


class CountNoise:
    """Evaluates the variance model above for one configuration (cheap per call)."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.quant2 = config.quantisation_count_rms**2
        self.dist = config.distance_noise_count2_per_count
        self.jitter_s = config.report_jitter_s
        self.async_gain = config.asynchrony_gain
        interval = config.report_interval_s or config.frame_period_s
        self.interval_s = interval

    def quantisation_variance(self, z_pred: np.ndarray, z_meas: np.ndarray) -> np.ndarray:
        """Variance (6,) of one cumulative count's quantisation error at a frame edge.

        ``quantisation_count_rms`` is the rms of a frame's count, the difference of two
        edges, so one edge carries half its variance (1/12 for 0.41 rms); an axis that
        moves less than a count per frame, about its expected count.
        """
        m = np.maximum(np.abs(z_pred), np.abs(z_meas))
        return np.minimum(m, self.quant2 * 0.5) + FLOOR_COUNT2

    def process_variance(
        self, z_pred: np.ndarray, dz_pred: np.ndarray | None, dt_s: float
    ) -> np.ndarray:
        """Variance (6,) of the errors that do add up over frames: distance, jitter, asynchrony."""
        a = np.abs(z_pred)
        var = self.dist * a
        if self.jitter_s:
            jit = math.sqrt(2.0) * self.jitter_s / dt_s
            var += (jit * a) ** 2
        if dz_pred is not None and self.async_gain:
            g = self.async_gain * self.interval_s / dt_s if dt_s > 0 else 0.0
            var += (g * dz_pred) ** 2
        return var

    def variance(
        self,
        z_pred: np.ndarray,
        z_meas: np.ndarray,
        dz_pred: np.ndarray | None,
        dt_s: float,
    ) -> np.ndarray:
        """Count variances (6,), count^2, per the module's equation.

        ``z_pred``, ``z_meas``: (6,) counts; ``dz_pred``: (6,) change of the predicted
        counts since the previous frame, or None (no asynchrony term, e.g. lsq).
        """
        a = np.abs(z_pred)
        m = np.maximum(a, np.abs(z_meas))
        var = np.minimum(m, self.quant2)
        var += FLOOR_COUNT2 + self.dist * a
        if self.jitter_s:
            jit = math.sqrt(2.0) * self.jitter_s / dt_s
            var += (jit * a) ** 2
        if dz_pred is not None and self.async_gain:
            g = self.async_gain * self.interval_s / dt_s if dt_s > 0 else 0.0
            var += (g * dz_pred) ** 2
        return var
