r"""The count noise model: variance of each of a frame's six counts (docs/model.md).

The first terms are each frame edge's (:meth:`CountNoise.quantisation_variance`, per
edge; they do not add up over frames), the texture's adds up over frames
(:meth:`CountNoise.process_variance`: process noise on the EKF's count residual). The
floor's slow height ripple is not noise here: it is a state of the filter
(:mod:`estimator.ekf`), because it is a scale that persists over half a metre, and white
noise cannot say that.

Symbols: :math:`\hat z` predicted counts of the frame (6,), :math:`z` measured counts,
:math:`\Delta\hat z` change of the predicted counts since the previous frame, T the frame
period, :math:`T_i` the mice's report interval, :math:`k_{a,i}` counts per mm of sensor
i's axis a, all counts raw.

.. math::
    \sigma^2 = \min(\sigma_{q}^2(r),\ m)/\nu + \sigma_0^2 + 2\,f(r)\big(\tau_j / T\,|\hat z|\big)^2
             + 2\,\big(g\,(T_i/T)^2\,\Delta\hat z\big)^2 + c\,\hat d_i\,k_{a,i}^2,
    \qquad m = \max(|\hat z|, |z|),\quad
    \hat d_i = \big|(\hat z_{x,i}/k_{x,i},\ \hat z_{y,i}/k_{y,i})\big|\ \mathrm{mm}

- quantisation: a frame's count is the difference of two cumulative quantisation errors.
  The framer spreads each report over its poll window, so the cumulative count at a frame
  edge is interpolated between two reports' whole cumulative counts, each off by U(0, 1):
  at fraction w of the window its error has variance :math:`(w^2 + (1-w)^2)/12`, 1/18 on
  average, so :math:`\sigma_q = \sqrt{2/18} = 0.33` count on a moving axis. A mouse that
  moves less than a count per poll (:math:`r = |\hat z|\,T_i/T < 1` counts per poll)
  reports each count alone, at the poll where it completes, and the framer can only place
  it in that poll's window: its edge is then off by U(0, 1) of a count, 1/12, and
  :math:`\sigma_q^2(r)` goes linearly from 2/12 at r = 0 to :math:`\sigma_q^2` at r = 1/2
  (:data:`SPARSE_GAIN`; the first frames after a rest, and slow axes). On an axis moving
  less than a count per frame a count appears in a fraction :math:`m` of frames: variance
  about m.
  The measured :math:`|z|` enters only through this bounded term, so a faulty reading
  can raise its own variance to at most :math:`\sigma_q^2` (the gate stays sharp);
- the quantisation's persistence :math:`\nu` (:meth:`CountNoise.phase_turn_rate`; 1 for
  lsq, which solves each frame alone): the frames it takes an edge's sub-count phase to
  turn through a whole count err alike, and the EKF takes their errors as one;
- a floor :math:`\sigma_0^2` (:data:`FLOOR_COUNT2`) keeps R positive definite at rest;
- the floor's texture: variance :math:`c` mm² per mm the sensor travels
  (``distance_noise_mm_per_sqrt_m`` squared, per metre), :math:`\hat d_i`, on both of its
  axes: the floor disturbs the sensor's reading along and across its motion alike, so an
  axis that does not move (the radial axis in a spin) still gets the noise of the
  sensor's travel;
- report-time jitter :math:`\tau_j`: count rate times the misplaced window edge (a
  mouse's firmware reads its sensor some way before the USB poll the report is stamped
  with), at each of the frame's two edges; like quantisation it does not add up, and like
  quantisation it is interpolated between two reports' independent errors at an edge,
  which keeps :data:`INTERPOLATED` = 2/3 of its variance on average (the factor that
  makes 1/18 of 1/12), all of it where a mouse reports less than once a poll;
- the poll window's interpolation: the framer spreads each report evenly over its window,
  while under an acceleration the count grows quadratically there, so an edge at
  fraction w of a window is off by :math:`w(1-w)/2\,(T_i/T)^2\,\Delta\hat z`, rms
  g = 0.091 of :math:`(T_i/T)^2\Delta\hat z` (per edge: it does not add up either).
"""

from __future__ import annotations

import numpy as np
from trimouse.estimator.config import EstimatorConfig

FLOOR_COUNT2 = 1.0e-3
PHASE_UNKNOWN_COUNT2 = 1.0 / 12.0  # variance of a sub-count remainder nothing pins: U(0, 1)
# E[w^2 + (1 - w)^2] for w ~ U(0, 1): the share of an error's variance left when an edge is
# interpolated between two reports with independent errors
INTERPOLATED = 2.0 / 3.0
# A mouse moving r < 1/2 counts per poll has its counts placed alone: the framer's edges are
# then off by U(0, 1) of a count; measured on the simulator's count-space truth (the error
# of a frame's counts: 2/12 at r = 0.1, 2/18 from r = 0.5 on), the share 1 - 2r.
SPARSE_GAIN = 2.0
# 1 / variance of a phase uniform on [0, 1): a random walk of v count^2 a frame forgets the
# sub-count phase in 1 / (12 v) frames
PHASE_TURNS_PER_VARIANCE = 1.0 / PHASE_UNKNOWN_COUNT2


def carried_rounding_mean(
    mean: np.ndarray, travel_counts: np.ndarray, dead_band_counts: float
) -> np.ndarray:
    """Each axis's mean rounding remainder (counts, true travel minus reported) after it
    travels ``travel_counts`` (signed): a mouse that reports its travel's integer part
    toward zero keeps a remainder uniform over one count on the side it moves, (0, 1) or
    (-1, 0); travel shifts that window, and the truncation folds it back at either side,
    so its mean moves with the travel and stops at +-dead_band_counts / 2 (a mouse that
    rounds down: dead band 0, the mean a constant the filter leaves out)."""
    half = 0.5 * dead_band_counts
    return np.clip(mean + travel_counts, -half, half)


def sensor_travel_mm(z: np.ndarray, counts_per_mm: np.ndarray) -> np.ndarray:
    """Each sensor's travel in mm, :math:`\\hat d_i` (3,), from its counts (6,)."""
    zz = np.asarray(z, dtype=float).reshape(-1, 2) / counts_per_mm
    return np.hypot(zz[:, 0], zz[:, 1])


class CountNoise:
    """Evaluates the variance model above for one configuration (cheap per call).

    ``counts_per_mm`` (3, 2): the sensors' resolutions, to turn the floor's noise in mm
    into counts of each axis.
    """

    def __init__(self, config: EstimatorConfig, counts_per_mm: np.ndarray) -> None:
        self.quant2 = config.quantisation_count_rms**2
        self.counts_per_mm = np.asarray(counts_per_mm, dtype=float).reshape(-1, 2)
        # count^2 per mm of a sensor's travel, per axis (6,)
        per_mm = config.distance_noise_mm_per_sqrt_m**2 / 1000.0
        self.dist_count2_per_mm = per_mm * self.counts_per_mm.reshape(-1) ** 2
        self.jitter_s = config.report_jitter_s
        self.interp_gain = config.poll_interpolation_gain
        self.interval_s = config.report_interval_s or config.frame_period_s
        self.persistence_frames = config.quantisation_persistence_frames

    def _intervals(self, interval_s: np.ndarray | None) -> np.ndarray | float:
        """Per axis (6,) the mice's report intervals, or the configured one."""
        return self.interval_s if interval_s is None else np.repeat(interval_s, 2)

    def _sparseness(self, z_pred: np.ndarray, dt_s: float,
                    interval_s: np.ndarray | None) -> np.ndarray:
        """max(1 - 2r, 0) (6,), r the predicted counts per poll: 0 where the mouse reports
        at least every other poll, 1 where it has not moved a count."""
        per_poll = np.abs(z_pred) * (self._intervals(interval_s) / dt_s)
        return np.maximum(1.0 - SPARSE_GAIN * per_poll, 0.0)

    def edge_quantisation(self, z_pred: np.ndarray, dt_s: float,
                          interval_s: np.ndarray | None = None) -> np.ndarray:
        """sigma_q^2(r) / 2 (6,): one edge's quantisation variance on a moving axis, at r
        predicted counts per poll (module docstring)."""
        half = self.quant2 * 0.5
        sparse = max(PHASE_UNKNOWN_COUNT2 - half, 0.0)
        return half + sparse * self._sparseness(z_pred, dt_s, interval_s)

    def quantisation_variance(
        self, z_pred: np.ndarray, z_meas: np.ndarray, dt_s: float,
        interval_s: np.ndarray | None = None, dz_pred: np.ndarray | None = None,
        scatter: np.ndarray | None = None,
    ) -> np.ndarray:
        """Variance (6,) of one cumulative count's error at a frame edge: quantisation, the
        report's timing error and the poll window's interpolation (they do not add up
        over frames).

        ``quantisation_count_rms`` is the rms of a frame's count, the difference of two
        edges, so one edge carries half its variance; an axis that moves less than a count
        per frame, about its expected count. ``interval_s`` (3,): the mice's report
        intervals (the frame's), else the configured one; ``dz_pred`` (6,): the change of
        the predicted counts from the previous frame, when known; ``scatter`` (6,): the
        variance that adds up over the frame (:meth:`process_variance`), given by a filter
        that carries the edges' errors from frame to frame (the EKF): the quantisation's
        share is then divided by :meth:`phase_turn_rate` (lsq, which solves each frame
        alone, passes none).
        """
        a = np.abs(z_pred)
        m = np.maximum(a, np.abs(z_meas))
        quant = np.minimum(m, self.edge_quantisation(z_pred, dt_s, interval_s))
        rest = np.zeros_like(a)
        if self.jitter_s:
            kept = INTERPOLATED + (1.0 - INTERPOLATED) * self._sparseness(z_pred, dt_s, interval_s)
            rest += kept * (self.jitter_s / dt_s * a) ** 2
        if dz_pred is not None and self.interp_gain and dt_s > 0:
            ratio = self._intervals(interval_s) / dt_s
            rest += (self.interp_gain * ratio * ratio * dz_pred) ** 2
        if scatter is not None:
            quant = quant / self.phase_turn_rate(a, rest + scatter)
        return quant + rest + FLOOR_COUNT2

    def phase_turn_rate(self, a: np.ndarray, scatter: np.ndarray) -> np.ndarray:
        """Whole turns (6,) of each edge's sub-count phase per frame: the frames of one
        turn err alike, so an edge's quantisation variance is divided by this.

        ``a``: the frame's predicted |counts|; ``scatter``: the variance (count^2) of what
        moves the phase at random from one frame to the next. The phase (uniform:
        variance 1/12) moves on by the fractional part of the frame's count, through a
        whole count in 1/delta frames (delta the count's distance to a whole number),
        and a random walk of ``scatter`` a frame forgets it in 1/(12 scatter) frames: the
        two rates add. Held within [1/quantisation_persistence_frames, 1].
        """
        frac = a - np.floor(a)
        rate = np.minimum(frac, 1.0 - frac) + PHASE_TURNS_PER_VARIANCE * scatter
        return np.clip(rate, 1.0 / self.persistence_frames, 1.0)

    def process_variance(self, z_pred: np.ndarray) -> np.ndarray:
        """Variance (6,) of the error that adds up over frames: the floor's texture."""
        travel = np.repeat(sensor_travel_mm(z_pred, self.counts_per_mm), 2)
        return self.dist_count2_per_mm * travel

    def variance(
        self,
        z_pred: np.ndarray,
        z_meas: np.ndarray,
        dz_pred: np.ndarray | None,
        dt_s: float,
        interval_s: np.ndarray | None = None,
    ) -> np.ndarray:
        """Count variances (6,), count^2, per the module's equation.

        ``z_pred``, ``z_meas``: (6,) counts; ``dz_pred``: (6,) change of the predicted
        counts since the previous frame, or None (no interpolation term, e.g. lsq);
        ``interval_s`` (3,): the mice's report intervals, when the frame knows them.
        """
        # a frame's count is the difference of two edges: twice one edge's variance
        edges = self.quantisation_variance(z_pred, z_meas, dt_s, interval_s, dz_pred)
        return 2.0 * edges - FLOOR_COUNT2 + self.process_variance(z_pred)
