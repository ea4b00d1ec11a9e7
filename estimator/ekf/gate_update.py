"""Steps 2 and 3 of the EKF's frame on the numpy path: the gate before the gain, then
the update with the rows the gate kept.

The innovation :math:`y = z - \rho` and :math:`S = P_{\rho\rho} + R` come first; the
gate (:mod:`estimator.gate`) tests the parity vector :math:`By` with :math:`BSB^\top`
and chooses the sensors. The gain's calibration and ripple rows come from the parity
relations alone (:meth:`GateUpdate._calibration_gain`); the Joseph form keeps P exact for
that gain. Then the residual is re-anchored on the measured counts.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.ekf.linalg import inv
from trimouse.estimator.ekf.model import MeasurementModel
from trimouse.estimator.gate import (
    DistanceGate,
    GateOutcome,
    ParityGate,
    counts_to_body_maps,
    parity_matrix,
)
from trimouse.estimator.method_types import Decision, StepResult
from trimouse.estimator.noise import carried_rounding_mean
from trimouse.estimator.records import N_SENSORS, Frame, PoseSample
from trimouse.estimator.state import S


class GateUpdate:
    """The gate and the update's part of :class:`estimator.ekf.EkfOdometry` (a mixin)."""

    x: np.ndarray
    P: np.ndarray
    self_calibration: bool
    updates: int
    last_nis: float
    last_nis_dof: int
    _model: MeasurementModel
    _gate: ParityGate | DistanceGate | None
    _kf: Any
    _rho_idx: np.ndarray
    _learn_idx: np.ndarray
    _pair_dirs: np.ndarray
    _merged: bool
    _pending_z: np.ndarray | None
    _prev_zhat_rate: np.ndarray | None
    _rounding: np.ndarray
    config: EstimatorConfig

    def _gate_update(
        self,
        frame: Frame,
        z: np.ndarray,
        dt: float,
        k: np.ndarray,
        psi: np.ndarray,
        hv: np.ndarray,
        r: np.ndarray,
    ) -> StepResult:
        """Steps 2-4 (innovation, gate, update, pose) on the numpy or filterpy path."""
        model = self._model
        x = self.x
        # 2. innovation and its covariance, before any gain
        rho = x[S.residual]
        y = z - rho
        s = self.P[S.residual, S.residual] + np.diag(r)
        present = np.asarray(frame.present, dtype=bool)
        outcome: GateOutcome | None = None
        # 3. the gate
        tw_prior = self.x[S.twist].copy()
        if self._gate is not None:
            b = self._gate.matrix(k, psi, model.signs)
            outcome = self._gate.test(b, y, s, present, self._isolation_cov(s, hv, dt))
            use = outcome.use
        else:
            use = present
        rows = np.repeat(use, 2)
        if rows.any():
            self._measurement_update(y, s, r, rows, use, k, psi)
        else:
            self.last_nis = float("nan")
            self.last_nis_dof = 0
        anchored = self._reanchor_residual(outcome, z, rows, present)
        # 4. the pose, with the frame's posterior twist
        self._propagate_pose(dt)
        self._carry_count_rate(hv @ self.x[S.twist], dt, anchored)
        self._remember_twist_change(dt, tw_prior)
        if self.self_calibration and outcome is not None and rows.any():
            self._watch_steps(outcome, z, k, dt)
        return self._numpy_result(frame, outcome)

    def _carry_count_rate(self, rate: np.ndarray, dt: float, anchored: np.ndarray) -> None:
        """Keep the frame's posterior count rate (6,) for the next, and carry the mean of
        each axis's rounding remainder along the frame's travel (docs/model.md, a
        reversal): a mouse that reports its travel's integer part toward zero keeps a
        remainder on the side it last moved, so when an axis reverses the mean moves with
        its travel through ``reversal_dead_band_counts`` and the residual (measured about
        that mean) takes the change. The travel is the residual's own: the counts the
        frame re-anchored it on (``anchored``, NaN where its phase was forgotten: there
        the posterior rate's) plus the change of the residual, whose sum over frames is
        the counts' sum, exact. The shift is known only as well as that travel, which
        on an axis barely moving is noise the window would rectify into a wandering mean:
        the residual's variance takes the shift's square, so that a mean in mid-band is
        held loosely. An axis whose rate changed sign since the previous frame's gets
        ``reversal_count_rms``^2 on its residual's variance."""
        prev = self._prev_zhat_rate
        if prev is not None:
            flipped = self._rho_idx[rate * prev < 0.0]
            self.P[flipped, flipped] += self.config.reversal_count_rms**2
        self._prev_zhat_rate = rate
        n = self._rho_idx.size
        mean, last = self._rounding[:n], self._rounding[n:]
        rho = self.x[S.residual]
        travel = np.where(np.isnan(anchored), rate * dt, rho - last + anchored)
        moved = carried_rounding_mean(mean, travel, self.config.reversal_dead_band_counts)
        shift = moved - mean
        self.P[self._rho_idx, self._rho_idx] += shift**2
        rho -= shift
        mean[:] = moved
        last[:] = rho

    def _measurement_update(
        self,
        y: np.ndarray,
        s: np.ndarray,
        r: np.ndarray,
        rows: np.ndarray,
        use: np.ndarray,
        k: np.ndarray,
        psi: np.ndarray,
    ) -> None:
        """The update with the counts of ``rows`` (6,) (the sensors ``use`` (3,))."""
        if rows.all():
            yr, sr, rr, idx = y, s, r, self._rho_idx
        else:
            yr, sr, rr = y[rows], s[np.ix_(rows, rows)], r[rows]
            idx = self._rho_idx[rows]
        sinv = inv(sr)
        self.last_nis = float(yr @ sinv @ yr)
        pc = self.P[:, idx]
        kg = pc @ sinv
        self._calibration_gain(kg, pc, sr, use, k, psi)
        self.x = self.x + kg @ yr
        if self._kf is None:
            # Joseph form (I-KH)P(I-KH)^T + KRK^T with H the row selector, expanded
            # to thin products: P - K P_r. - P_.r K^T + K (P_rr + R) K^T (exact for
            # any K; the same matrix as the full product, tested to 1e-9).
            kp = kg @ pc.T
            pj = self.P - kp - kp.T + (kg @ sr) @ kg.T
        else:  # the reference: filterpy's predictions, the full Joseph product
            pj = self._joseph_full(kg, idx, rr)
        self.P = 0.5 * (pj + pj.T)
        self.last_nis_dof = int(yr.size)

    def _reanchor_residual(
        self, outcome: GateOutcome | None, z: np.ndarray, rows: np.ndarray, present: np.ndarray
    ) -> np.ndarray:
        """Re-anchor the residual on the frame's counts; returns what each axis's residual
        was re-anchored on (6,): its counts, 0 when they wait, NaN when its phase was lost.
        A sensor left out (faulty, coasted, absent) loses its sub-count phase: its residual
        restarts from the prior, uncorrelated, so a fault's counts never linger in the
        state. Except the first coast with all three sensors present: its counts are kept
        for the next frame to measure with its own (the residual still holds this frame's
        prediction). What no single exclusion explains is most often timing, a report of
        one mouse landing in the next frame, and the two frames together are consistent;
        if they are not, that second coast drops both."""
        if (
            outcome is not None
            and outcome.decision is Decision.COAST
            and not self._merged
            and bool(present.all())
        ):
            self._pending_z = z.copy()
            return np.zeros(self._rho_idx.size)
        self.x[S.residual] -= np.where(rows, z, 0.0)
        if not rows.all():
            lost = self._rho_idx[~rows]
            self.x[lost] = 0.0
            self._forget_phase(lost)
        return np.where(rows, z, np.nan)

    def _numpy_result(self, frame: Frame, outcome: GateOutcome | None) -> StepResult:
        """The end of a frame on the numpy path: health, the pose and the gate record."""
        health_ok = self._health()
        self.updates += 1
        xx = self.x
        pose = PoseSample(
            frame.t_end_s, float(xx[0]), float(xx[1]), float(xx[2]), self.P[S.pose, S.pose].copy()
        )
        rec = None
        if outcome is not None:
            detail: dict = {"nis": self.last_nis}
            if not health_ok:
                detail["health"] = "fail"
            rec = outcome.record(frame.t_end_s, self._gate.name, detail)  # type: ignore[union-attr]
        calib = xx[S.calib].copy() if self.self_calibration else None
        return StepResult(pose, rec, calib)

    def _calibration_gain(
        self,
        kg: np.ndarray,
        pc: np.ndarray,
        sr: np.ndarray,
        use: np.ndarray,
        k: np.ndarray,
        psi: np.ndarray,
    ) -> None:
        """The calibration's and the ripple's rows of the gain, from the parity relations
        alone (in place): what makes them change is a violation of the rig's rigidity,
        never the motion prior. A calibration error that looks like a motion (in a
        straight run, scales of the sensors' axes that read as a turn) cannot then be
        traded for one, whatever the twist's prior says; the Joseph form keeps P exact for
        this gain. ``kg`` (n, m), ``pc`` = P[:, rows] (n, m), ``sr`` (m, m)."""
        learn = self._learn_idx
        if not learn.size:
            return
        b = parity_matrix(self._pair_dirs, counts_to_body_maps(k, psi, self._model.signs))
        n_use = int(use.sum())
        if n_use == N_SENSORS:
            bu = b
        elif n_use == N_SENSORS - 1:  # relation j is the pair of the other two
            j = int(np.flatnonzero(~use)[0])
            bu = b[j : j + 1, np.repeat(use, 2)]
        else:
            kg[learn] = 0.0
            return
        c = bu @ sr @ bu.T
        kg[learn] = (pc[learn] @ bu.T) @ np.linalg.solve(c, bu)
