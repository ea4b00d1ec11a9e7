r"""The fault gate: parity relations of the six counts, a chi-squared test, isolation.

Symbols: sensor i at :math:`p_i` (mm, body frame), its frame's counts :math:`z_i` (2,),
its counts-to-body map :math:`M_i = R(\psi_i)\,\mathrm{diag}(1/k_{x,i},\ s_i/k_{y,i})`,
so :math:`d_i = M_i z_i` is its displacement in the body frame (mm).

Rigid motion keeps every inter-sensor distance: for the pair (i, l),

.. math::  r_{il} = e_{il}^\top (d_i - d_l) = 0,\qquad e_{il} = (p_i-p_l)/|p_i-p_l|

for any twist (the constant-twist model gives :math:`d_i - d_l = \omega T J (p_i-p_l)`).
The three pair relations are the rows of :math:`B = N^\top` (3, 6): a basis of the left
null space of the twist Jacobian :math:`H_v` (:math:`B H_v = 0` for every twist and
calibration), in mm of distance change. Relation j is the pair without sensor j, so it is
also the leave-sensor-j-out test (4 counts, 1 relation).

Test: :math:`r = Bz`, :math:`C = B\Sigma B^\top` with :math:`\Sigma` the counts'
covariance (the full noise model of :mod:`estimator.noise`, plus, in the EKF, the
calibration uncertainty :math:`H_c P_{cc} H_c^\top`), :math:`\chi^2 = r^\top C^{-1} r`
against the :math:`\chi^2_3` quantile of the false-alarm probability per frame.

Isolation: when the test fails, each hypothesis "sensor j is faulty" is scored by the
innovation of the four other counts against their own covariance, prior included,
:math:`T_j = y_{-j}^\top S_{-j}^{-1} y_{-j}` (:math:`\chi^2_4` when j is the faulty one:
its one parity relation plus the three directions the motion prior checks). The parity
relation alone cannot name the sensor when a fault is nearly orthogonal to one of its two
relations (a random reading, a lift-off's zero counts: both remaining pairs pass, and at a
burst's start the filtered ratios cannot tell them apart); the predicted counts can, since
the faulty sensor's own counts disagree with the predicted motion. The best hypothesis is
isolated at once (no delay) when the others pass :math:`\chi^2_4` at
``gate_isolation_prob`` and the second best is worse by at least the margin
:math:`2\ln(1/p_\mathrm{iso})` (a likelihood ratio of :math:`1/p_\mathrm{iso}` between
the two hypotheses, both with a free 2-vector fault). Otherwise (and when the covariance
carries no motion prior, as lsq's :math:`\Sigma = R`) the parity relations alone decide:
the one sensor whose leave-one-out relation passes :math:`\chi^2_1` at
``gate_isolation_prob``, ties broken by the filtered ratios (the one below 1 before this
frame), else coast. The leave-one-out parity ratios :math:`r_j^2 / (C_{jj}\,
\chi^2_1(p_\mathrm{iso}))` and their exponential memory (PX4-style ``filtered``) also
feed the calibration-step detector.

The thesis's :math:`\pm 0.5` mm distance rule (:class:`DistanceGate`) uses the same
relations: :math:`r_{il}` is the first-order change of the distance between sensors i and
l over the frame, so the rule is :math:`|r_j| \le 0.5` mm for every pair; the sensor shared
by the failing pairs is the faulty one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# chi2's inverse survival function, from scipy.special: scipy.stats's chi2.isf to the bit,
# and an import of 0.3 s instead of 0.9 s on every command's start
from trimouse.estimator.chi2 import chi2_upper_quantile
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.method_types import Decision, Gate, GateRecord
from trimouse.estimator.records import N_SENSORS

# Relation j is the pair of sensors other than j (0-based indices).
PAIRS: tuple[tuple[int, int], ...] = ((1, 2), (0, 2), (0, 1))
RATIO_CAP = 4.0  # cap of a test ratio inside filtered ratios (the gate's, the step detector's)
RECENT_RATIO = 1.0  # a filtered ratio below this: the leave-one-out test passed recently


def pair_directions(positions_mm: np.ndarray) -> np.ndarray:
    """Unit vectors e_j (3, 2) of relation j's pair (p_i - p_l)/|p_i - p_l|."""
    out = np.empty((len(PAIRS), 2))
    for j, (i, l) in enumerate(PAIRS):
        dp = positions_mm[i] - positions_mm[l]
        norm = float(np.hypot(*dp))
        if norm <= 0.0:
            raise ValueError(f"sensors {i + 1} and {l + 1} coincide")
        out[j] = dp / norm
    return out


_KEEP = tuple(np.array([a for a in range(2 * N_SENSORS) if a // 2 != j]) for j in range(N_SENSORS))

_SIGNS = np.zeros((len(PAIRS), N_SENSORS))
for _j, (_i, _l) in enumerate(PAIRS):
    _SIGNS[_j, _i] = 1.0
    _SIGNS[_j, _l] = -1.0


def counts_to_body_maps(
    counts_per_mm: np.ndarray, orientations_rad: np.ndarray, y_signs: np.ndarray
) -> np.ndarray:
    """M_i (3, 2, 2): raw counts of sensor i -> its displacement in the body frame, mm."""
    c = np.cos(orientations_rad)
    s = np.sin(orientations_rad)
    ix = 1.0 / counts_per_mm[:, 0]
    iy = y_signs / counts_per_mm[:, 1]
    m = np.empty((N_SENSORS, 2, 2))
    m[:, 0, 0] = c * ix
    m[:, 0, 1] = -s * iy
    m[:, 1, 0] = s * ix
    m[:, 1, 1] = c * iy
    return m


def parity_matrix(directions: np.ndarray, maps: np.ndarray) -> np.ndarray:
    r"""B = N^T (3, 6): row j maps the six counts to relation j (mm of distance change).

    .. math:: B_{j,(i)} = e_j^\top M_i,\quad B_{j,(l)} = -e_j^\top M_l
    """
    w = np.einsum("jk,ikm->jim", directions, maps)  # (3 relations, 3 sensors, 2)
    return (w * _SIGNS[:, :, None]).reshape(len(PAIRS), 2 * N_SENSORS)


@dataclass(frozen=True, slots=True)
class GateOutcome:
    """One frame's decision: ``use`` (3,) bool the sensors to update with."""

    decision: Decision
    statistic: float
    threshold: float
    sensor: int | None  # the sensor left out (1-3) when isolated
    use: np.ndarray
    ratios: np.ndarray | None = None  # leave-one-out test ratios (3,) when tested

    def record(self, t_s: float, gate_name: str, detail: dict | None = None) -> GateRecord:
        """The frame's record for the gate log."""
        return GateRecord(
            t_s,
            gate_name,
            self.statistic,
            self.threshold,
            self.decision,
            self.sensor,
            detail if detail is not None else GateRecord._field_defaults["detail"],
        )


class ParityGate:
    """Chi-squared test on the parity vector, isolation by leave-one-out with memory."""

    name = "parity"

    def __init__(self, positions_mm: np.ndarray, config: EstimatorConfig) -> None:
        self.directions = pair_directions(np.asarray(positions_mm, dtype=float))
        self.threshold3 = chi2_upper_quantile(3, config.gate_false_alarm_prob)
        self.threshold1_detect = chi2_upper_quantile(1, config.gate_false_alarm_prob)
        self.threshold1 = chi2_upper_quantile(1, config.gate_isolation_prob)
        self.threshold4 = chi2_upper_quantile(4, config.gate_isolation_prob)
        self.margin = 2.0 * math.log(1.0 / config.gate_isolation_prob)
        self.memory = math.exp(-1.0 / max(config.gate_memory_frames, 1e-9))
        self.filtered = np.zeros(len(PAIRS))
        self._all = np.ones(N_SENSORS, dtype=bool)

    def matrix(
        self, counts_per_mm: np.ndarray, orientations_rad: np.ndarray, y_signs: np.ndarray
    ) -> np.ndarray:
        """The parity matrix B (3, 6) for the current calibration."""
        return parity_matrix(
            self.directions, counts_to_body_maps(counts_per_mm, orientations_rad, y_signs)
        )

    def test(
        self,
        b: np.ndarray,
        z: np.ndarray,
        cov: np.ndarray,
        present: np.ndarray,
        isolation_cov: np.ndarray | None = None,
    ) -> GateOutcome:
        """Test the counts ``z`` (6,) with covariance ``cov`` (6, 6) under parity ``b``;
        ``isolation_cov``: the covariance the leave-one-out hypotheses are scored with (its
        motion prior may be tighter than the estimate's, see :mod:`estimator.ekf.motion_prior`)."""
        r = b @ z
        c = b @ cov @ b.T
        n_present = int(present.sum())
        if n_present == N_SENSORS:
            stat = float(r @ np.linalg.solve(c, r))
            ratios = r * r / (np.diag(c) * self.threshold1)
            previous = self.filtered
            lam = self.memory
            self.filtered = lam * previous + (1.0 - lam) * np.minimum(ratios, RATIO_CAP)
            if stat <= self.threshold3:
                return GateOutcome(Decision.ACCEPT, stat, self.threshold3, None, self._all, ratios)
            j = self.isolate(z, cov if isolation_cov is None else isolation_cov)
            if j is None:
                j = self._isolate_by_parity(ratios, previous)
            if j is None:
                return self._coast(stat, self.threshold3, ratios)
            use = self._all.copy()
            use[j] = False
            return GateOutcome(Decision.ISOLATE, stat, self.threshold3, j + 1, use, ratios)
        if n_present == N_SENSORS - 1:
            j = int(np.flatnonzero(~present)[0])  # relation j is the pair of the others
            stat = float(r[j] * r[j] / c[j, j])
            if stat <= self.threshold1_detect:
                return GateOutcome(Decision.ACCEPT, stat, self.threshold1_detect, None, present)
            return GateOutcome(Decision.COAST, stat, self.threshold1_detect, None, present & False)
        return GateOutcome(Decision.ACCEPT, float("nan"), float("nan"), None, present)

    def leave_one_out(self, z: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """T_j (3,): the innovation statistic of the four counts without sensor j."""
        out = np.empty(N_SENSORS)
        for j in range(N_SENSORS):
            keep = _KEEP[j]
            zk = z[keep]
            out[j] = float(zk @ np.linalg.solve(cov[np.ix_(keep, keep)], zk))
        return out

    def isolate(self, z: np.ndarray, cov: np.ndarray) -> int | None:
        """The faulty sensor (0-based) when one hypothesis clearly explains the data."""
        t = self.leave_one_out(z, cov)
        order = np.argsort(t)
        best, second = t[order[0]], t[order[1]]
        if best <= self.threshold4 and second - best >= self.margin:
            return int(order[0])
        return None

    @staticmethod
    def _isolate_by_parity(ratios: np.ndarray, previous: np.ndarray) -> int | None:
        """Fallback without a usable prior (e.g. lsq, Sigma = R): the one sensor whose
        leave-one-out parity relation passes, ties broken by the filtered ratios."""
        cand = np.flatnonzero(ratios <= 1.0)
        if cand.size > 1:
            cand = cand[previous[cand] < RECENT_RATIO]
        return int(cand[0]) if cand.size == 1 else None

    def _coast(self, stat: float, thr: float, ratios: np.ndarray) -> GateOutcome:
        return GateOutcome(Decision.COAST, stat, thr, None, np.zeros(N_SENSORS, dtype=bool), ratios)


class DistanceGate:
    """The thesis's rule on the same relations: every pair's distance change <= 0.5 mm.

    ``statistic`` is the largest |distance change| (mm); the sensor shared by all failing
    pairs is isolated; failing pairs that share none (or all three failing, which share
    none) coast. The relations are the first-order distance change of the thesis's
    check (the thesis compares distances recomputed after the step; the difference is
    second order in the step).
    """

    name = "distance"

    def __init__(self, positions_mm: np.ndarray, config: EstimatorConfig) -> None:
        self.directions = pair_directions(np.asarray(positions_mm, dtype=float))
        self.limit_mm = config.distance_gate_mm
        self._all = np.ones(N_SENSORS, dtype=bool)

    matrix = ParityGate.matrix

    def test(
        self,
        b: np.ndarray,
        z: np.ndarray,
        cov: np.ndarray,
        present: np.ndarray,
        isolation_cov: np.ndarray | None = None,
    ) -> GateOutcome:
        """The rule on ``b @ z`` (``cov`` and ``isolation_cov`` unused: it counts mm)."""
        r = np.abs(b @ z)
        if not present.all():
            # Only the pair of the two present sensors is meaningful.
            j = int(np.flatnonzero(~present)[0]) if (~present).sum() == 1 else None
            if j is None:
                return GateOutcome(Decision.ACCEPT, float("nan"), self.limit_mm, None, present)
            stat = float(r[j])
            ok = stat <= self.limit_mm
            return GateOutcome(
                Decision.ACCEPT if ok else Decision.COAST,
                stat,
                self.limit_mm,
                None,
                present if ok else present & False,
            )
        stat = float(r.max())
        fail = r > self.limit_mm
        if not fail.any():
            return GateOutcome(Decision.ACCEPT, stat, self.limit_mm, None, self._all)
        if int(fail.sum()) == 2:
            # Relation k is the pair without sensor k: the two failing pairs share the
            # sensor whose own relation (the pair of the other two) passed.
            j = int(np.flatnonzero(~fail)[0])
            use = self._all.copy()
            use[j] = False
            return GateOutcome(Decision.ISOLATE, stat, self.limit_mm, j + 1, use)
        return GateOutcome(
            Decision.COAST, stat, self.limit_mm, None, np.zeros(N_SENSORS, dtype=bool)
        )


def make_gate(
    kind: Gate, positions_mm: np.ndarray, config: EstimatorConfig
) -> ParityGate | DistanceGate | None:
    """The gate object of ``kind`` for sensors at ``positions_mm`` (3, 2); None for no gate."""
    if kind is Gate.PARITY:
        return ParityGate(positions_mm, config)
    if kind is Gate.DISTANCE:
        return DistanceGate(positions_mm, config)
    return None
