r"""The count noise model: variance of each of a frame's six counts (DESIGN.md, "Time").

The first three terms are each frame edge's (:meth:`CountNoise.quantisation_variance`,
per edge; they do not add up over frames), the others add up over frames
(:meth:`CountNoise.process_variance`: process noise on the EKF's count residual).

Symbols: :math:`\hat z` predicted counts of the frame (6,), :math:`z` measured counts,
:math:`\Delta\hat z` change of the predicted counts since the previous frame, T the frame
period, :math:`T_i` the mice's report interval, all counts raw.

.. math::
    \sigma^2 = \min(\sigma_q^2,\ m) + \sigma_0^2 + 2\,\big(\tau_j / T\,|\hat z|\big)^2
             + c_d\,\hat d_i + \big(s\,|\hat z|\big)^2
             + \big(g\,(T_i/T)\,|\Delta\hat z|\big)^2,
    \qquad m = \max(|\hat z|, |z|),\quad \hat d_i = \big|(\hat z_{x,i}, \hat z_{y,i})\big|

- quantisation: a frame's count is the difference of two cumulative quantisation errors.
  The framer spreads each report over its poll window, so the cumulative count at a frame
  edge is interpolated between two reports' whole cumulative counts, each off by U(0, 1):
  at fraction w of the window its error has variance :math:`(w^2 + (1-w)^2)/12`, 1/18 on
  average, so :math:`\sigma_q = \sqrt{2/18} = 0.33` count on a moving axis (1/12 per
  edge, 0.41, where a mouse reports less often than the frame). On an axis moving less than a
  count per frame a count appears in a fraction :math:`m` of frames: variance about m.
  The measured :math:`|z|` enters only through this bounded term, so a faulty reading
  can raise its own variance to at most :math:`\sigma_q^2` (the gate stays sharp);
- a floor :math:`\sigma_0^2` (:data:`FLOOR_COUNT2`) keeps R positive definite at rest;
- distance: variance :math:`c_d` per count the sensor travels, :math:`\hat d_i`, on both
  of its axes: the floor's texture and height disturb the sensor's reading along and
  across its motion alike, so an axis that does not move (the radial axis in a spin)
  still gets the noise of the sensor's travel;
- report-time jitter :math:`\tau_j`: count rate times the misplaced window edge (a
  mouse's firmware reads its sensor some way before the USB poll the report is stamped
  with), at each of the frame's two edges; like quantisation it does not add up;
- scale ripple s: a relative error of the counts that does add up, the slow change of
  the resolution with the floor's height under each sensor, which no white per-frame
  model expresses exactly (process noise on the count residual: without it the
  simulated flat floor's UMBmark E_max doubled and its pose NEES rose to 12, 3 expected);
- asynchrony of separate USB mice: each mouse's frame counts stand for a window shifted by
  up to :math:`T_i`, wrong by about that shift times the change of the count rate.
"""

from __future__ import annotations

import numpy as np

from estimator.config import EstimatorConfig

FLOOR_COUNT2 = 1.0e-3
PHASE_UNKNOWN_COUNT2 = 1.0 / 12.0  # variance of a sub-count remainder nothing pins: U(0, 1)


def sensor_travel(z: np.ndarray) -> np.ndarray:
    """Each sensor's travel in counts, |(z_x, z_y)|, on both of its axes: (6,) from (6,)."""
    zz = np.asarray(z, dtype=float).reshape(-1, 2)
    return np.repeat(np.hypot(zz[:, 0], zz[:, 1]), 2)


class CountNoise:
    """Evaluates the variance model above for one configuration (cheap per call)."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.quant2 = config.quantisation_count_rms**2
        self.dist = config.distance_noise_count2_per_count
        self.jitter_s = config.report_jitter_s
        self.scale = config.scale_noise_rms
        self.async_gain = config.asynchrony_gain
        interval = config.report_interval_s or config.frame_period_s
        self.interval_s = interval

    def quantisation_variance(
        self, z_pred: np.ndarray, z_meas: np.ndarray, dt_s: float
    ) -> np.ndarray:
        """Variance (6,) of one cumulative count's error at a frame edge: quantisation and
        the report's timing error (they do not add up over frames).

        ``quantisation_count_rms`` is the rms of a frame's count, the difference of two
        edges, so one edge carries half its variance; an axis that moves less than a count
        per frame, about its expected count.
        """
        a = np.abs(z_pred)
        m = np.maximum(a, np.abs(z_meas))
        var = np.minimum(m, self.quant2 * 0.5) + FLOOR_COUNT2
        if self.jitter_s:
            var += (self.jitter_s / dt_s * a) ** 2
        return var

    def process_variance(
        self, z_pred: np.ndarray, dz_pred: np.ndarray | None, dt_s: float
    ) -> np.ndarray:
        """Variance (6,) of the errors that do add up over frames: distance, scale ripple,
        asynchrony."""
        a = np.abs(z_pred)
        var = self.dist * sensor_travel(z_pred) + (self.scale * a) ** 2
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
        # a frame's count is the difference of two edges: twice one edge's variance
        edges = 2.0 * self.quantisation_variance(z_pred, z_meas, dt_s) - FLOOR_COUNT2
        return edges + self.process_variance(z_pred, dz_pred, dt_s)
