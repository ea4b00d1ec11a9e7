r"""The EKF's calibration-step detector.

A floor change or a knocked sensor is a step, not a drift (the random walk is kept small
so that poorly excited axes do not wander). The detector regresses, over a window of
``calib_step_window_s`` (five chunks) of accepted frames, each sensor's counts on the counts
predicted for it by the least-squares twist of the other two (second moments of 10-frame
count sums, so that quantisation does not dilute the regression): a complex similarity
:math:`q_i` (scale and rotation) per sensor. A step of sensor j is declared when
:math:`|q_j - 1|` is at least 4 % (carpet texture stays below), beyond 5 standard
deviations of that sensor's states, and within ``calib_step_max_rel`` (a lift-off reads as
scale -1); when correcting sensor j by :math:`q_j` leaves the other two consistent (and
no other hypothesis comes close); and when the per-chunk estimates agree within
``calib_step_scatter`` (random readings scatter). Then that sensor's states are
re-initialised at the direct estimate (per-axis scales and rotation from the 2x2 fit when
both directions were excited, else the isotropic similarity), their correlations reset
and their standard deviations set to ``calib_step_res_std`` and
``calib_step_misalign_std_rad`` (on that sensor alone: the prior says the others did not
change, which is what resolves the step's share of the unobservable scale); the filter
refines it from there. Counted in :attr:`EkfOdometry.calibration_steps`.
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.ekf.model import MeasurementModel
from trimouse.estimator.gate import RATIO_CAP, GateOutcome
from trimouse.estimator.method_types import Decision
from trimouse.estimator.records import N_SENSORS
from trimouse.estimator.state import S

try:  # the detector's compiled chunk test; without numba, the numpy path
    from trimouse.estimator import _step_detector_kernels as _step_kern
except ImportError:  # pragma: no cover - numba missing
    _step_kern = None

_STEP_MIN = 0.04  # smaller similarity changes (carpet: ~3 % texture) are not steps
_STEP_BLOCK = 10  # frames summed before their second moments are taken
_STEP_MIN_RATE = 1.0  # mean predicted counts per frame a window needs for the test
_STEP_NSIGMA = 5.0  # a step: a similarity change beyond this many std of the states
_STEP_OTHERS = 0.6  # the other sensors' similarity deviations, at most this share of it
_STEP_COND = 0.05  # predicted-motion eigenvalue ratio for a per-axis (not isotropic) fit
_STEP_CHUNKS = 5  # chunks per calib_step_window_s
_RING_LEN, _RING_HEAD, _RING_QUIET_UNTIL = 0, 1, 2  # as _step_detector_kernels.R_*
_KEEP_ROWS = [np.array([r for r in range(2 * N_SENSORS) if r // 2 != i]) for i in range(N_SENSORS)]


class StepDetector:
    """The step detector's part of :class:`estimator.ekf.EkfOdometry` (a mixin)."""

    config: EstimatorConfig
    x: np.ndarray
    P: np.ndarray
    t_s: float
    ripple: bool
    calibration_steps: int
    _fast: bool
    _model: MeasurementModel
    _k_args: tuple
    _texture_mm2_per_mm: float

    def _init_step_detector(self, cfg: EstimatorConfig) -> None:
        self._slow_ratios = np.zeros(N_SENSORS)  # the gate's leave-one-out ratios, filtered
        self._step_szz = np.zeros((2 * N_SENSORS, 2 * N_SENSORS))
        self._step_n = 0
        self._step_chunk_t0: float | None = None
        # the window's chunks: a ring of their block moments and blocks (close_chunk)
        self._step_n_chunks = _STEP_CHUNKS
        self._ring_szz = np.zeros((_STEP_CHUNKS, 2 * N_SENSORS, 2 * N_SENSORS))
        self._ring_blocks = np.zeros(_STEP_CHUNKS)
        self._ring_st = np.array([0.0, 0.0, -math.inf])  # held, oldest's slot, quiet until
        self.step_block_frames = _STEP_BLOCK
        self.step_screen = (float(_STEP_BLOCK * _STEP_MIN_RATE) ** 2, _STEP_MIN)
        self._step_chunk_s = cfg.calib_step_window_s / _STEP_CHUNKS
        self._step_zsum = np.zeros(2 * N_SENSORS)
        self._step_blocks = 0

    def _watch_steps(self, outcome: GateOutcome, z: np.ndarray, k: np.ndarray, dt: float) -> None:
        """Calibration-step detector (module docstring, "Calibration steps"), numpy path."""
        cfg = self.config
        if outcome.ratios is not None:  # the kernel's filtered ratios, kept alike
            lam = math.exp(-dt / max(cfg.calib_step_window_s, dt))
            self._slow_ratios = lam * self._slow_ratios + (1.0 - lam) * np.minimum(
                outcome.ratios, RATIO_CAP
            )
        if outcome.decision is Decision.ACCEPT and outcome.use.all():
            self._watch_steps_tail(z, dt)

    def _watch_steps_tail(self, z: np.ndarray, dt: float) -> None:
        """One accepted frame with all three sensors: accumulate its second moments; at
        the end of each chunk, the direct similarity estimates and the step test."""
        zs = self._step_zsum
        zs += z
        self._step_n += 1
        if self._step_n < _STEP_BLOCK:
            return
        # the second moments of block sums: the quantisation error of a sum of counts is
        # that of one count (it does not add up), so the regression is not diluted
        self._step_szz += zs[:, None] * zs
        self._step_blocks += 1
        zs[:] = 0.0
        self._step_n = 0
        t = self.t_s
        if self._step_chunk_t0 is None:
            self._step_chunk_t0 = t
            return
        if t - self._step_chunk_t0 < self._step_chunk_s:
            return
        self._close_step_chunk(t)

    def _step_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(G (6, 6), ks (6,)) at the current calibration: G z = each sensor's counts as
        predicted by the least-squares twist of the other two; ks z = the counts in mm in
        each sensor's right-handed frame."""
        if self._fast:
            g = np.empty((2 * N_SENSORS, 2 * N_SENSORS))
            ks = np.empty(2 * N_SENSORS)
            if _step_kern.step_maps(self.x, *self._k_args[:4], self.ripple, g, ks):
                return g, ks
        kk, psi = self._model.calibration(self.x, True, self.ripple)
        hv = self._model.twist_matrix(kk, psi)
        g = np.zeros((2 * N_SENSORS, 2 * N_SENSORS))
        for i in range(N_SENSORS):
            o = _KEEP_ROWS[i]
            g[2 * i : 2 * i + 2, o] = hv[2 * i : 2 * i + 2] @ np.linalg.pinv(hv[o])
        ks = np.empty(2 * N_SENSORS)
        ks[0::2] = 1.0 / kk[:, 0]
        ks[1::2] = self._model.signs / kk[:, 1]
        return g, ks

    def _close_step_chunk(self, t: float) -> None:
        """The end of a chunk: its moments into the window's ring, the screens, and when a
        step is a candidate, its hypotheses (:meth:`_step_candidate`)."""
        if self._fast:
            candidate = _step_kern.close_chunk(
                self._ring_szz, self._ring_blocks, self._ring_st, self._step_szz,
                float(self._step_blocks), t, self.x, *self._k_args[:4], self.ripple,
                *self.step_screen,
                np.empty((2 * N_SENSORS, 2 * N_SENSORS)), np.empty(2 * N_SENSORS),
            )  # fmt: skip
        else:
            candidate = self._close_chunk_numpy(t)
        self._step_blocks = 0
        self._step_chunk_t0 = t
        if candidate:
            self._step_candidate(t)

    def _window_chunks(self) -> tuple[np.ndarray, float]:
        """The window's chunks' block moments, oldest first (n, 6, 6), and their blocks."""
        ln, head = int(self._ring_st[_RING_LEN]), int(self._ring_st[_RING_HEAD])
        order = [(head + c) % self._step_n_chunks for c in range(ln)]
        return self._ring_szz[order], float(self._ring_blocks[order].sum())

    def _close_chunk_numpy(self, t: float) -> bool:
        """close_chunk (estimator._step_detector_kernels) on the numpy path."""
        st, n_win = self._ring_st, self._step_n_chunks
        ln, head = int(st[_RING_LEN]), int(st[_RING_HEAD])
        if ln < n_win:
            slot, ln = (head + ln) % n_win, ln + 1
        else:
            slot, head = head, (head + 1) % n_win
        self._ring_szz[slot] = self._step_szz
        self._ring_blocks[slot] = self._step_blocks
        self._step_szz[:] = 0.0
        st[_RING_LEN], st[_RING_HEAD] = ln, head
        if ln < n_win or t < st[_RING_QUIET_UNTIL]:
            return False
        g, ks = self._step_maps()
        chunks, n_blocks = self._window_chunks()
        q, den, _, _ = _similarities(chunks.sum(axis=0), g, ks)
        # enough motion: on average _STEP_MIN_RATE predicted counts per frame (smaller k)
        kmin = 1.0 / np.max(np.abs(ks).reshape(N_SENSORS, 2), axis=1)
        if np.any(den * kmin**2 < n_blocks * (_STEP_BLOCK * _STEP_MIN_RATE) ** 2):
            return False
        return bool(np.abs(q - 1.0).max() >= _STEP_MIN)  # smaller: left to the random walk

    def _step_candidate(self, t: float) -> None:
        """A similarity change in the window: which sensor's step explains it, if one."""
        cfg = self.config
        g, ks = self._step_maps()
        chunks, n_blocks = self._window_chunks()
        tot = chunks.sum(axis=0)
        q, den, _, _ = _similarities(tot, g, ks)
        kmin = 1.0 / np.max(np.abs(ks).reshape(N_SENSORS, 2), axis=1)
        if np.any(den * kmin**2 < n_blocks * (_STEP_BLOCK * _STEP_MIN_RATE) ** 2):
            return  # (screened already, unless the kernel's maps were singular)
        dev = np.abs(q - 1.0)
        if dev.max() < _STEP_MIN:
            return
        j = _explaining_sensor(tot, g, ks, q, dev)
        if j is None:
            return  # no single sensor explains it
        pj = self.P.diagonal()[S.calib][3 * j : 3 * j + 3]
        allowed = pj.max()
        if self.ripple:  # the floor's ripple moves the sensor's scale too
            allowed += self.P[S.ripple_of(j + 1), S.ripple_of(j + 1)]
        # and the floor's texture noise scatters the window's own estimate: over a travel
        # D = sqrt(n_blocks * sum |v|^2) its variance is about 2 c D / sum |v|^2 (the
        # measured sensor's noise and that of the two predicting it)
        allowed += 2.0 * self._texture_mm2_per_mm * math.sqrt(n_blocks / den[j])
        if dev[j] < _STEP_NSIGMA * math.sqrt(max(allowed, 0.0)):
            return  # within what the filter still allows for that sensor: it learns it
        qj = q[j]
        rel, ang = abs(qj) - 1.0, math.atan2(qj.imag, qj.real)
        if max(abs(rel), abs(ang)) > cfg.calib_step_max_rel:
            return  # a lift-off (scale -1) or worse: a fault, not a floor
        qc = np.empty(len(chunks), dtype=complex)
        dc = np.empty(len(chunks))
        for n_, ch in enumerate(chunks):
            qq, dd, _, _ = _similarities(ch, g, ks)
            qc[n_], dc[n_] = qq[j], dd[j]
        scatter = math.sqrt(float(np.sum(dc * np.abs(qc - qj) ** 2) / np.sum(dc)))
        if scatter > cfg.calib_step_scatter:
            return  # not one consistent similarity over the window: random readings
        # per-axis scales and rotation: A = C_uv C_vv^-1 = diag(e_x, e_y) R(-delta)
        _, _, cuv_all, cvv_all = _similarities(tot, g, ks)
        cuv, cvv = cuv_all[j], cvv_all[j]
        w = np.linalg.eigvalsh(cvv)
        if w[0] > _STEP_COND * w[1]:
            amat = cuv @ np.linalg.inv(cvv)
            ex, ey = math.hypot(*amat[0]), math.hypot(*amat[1])
            delta = 0.5 * (math.atan2(amat[0, 1], amat[0, 0]) + math.atan2(-amat[1, 0], amat[1, 1]))
            dax, day = math.log(ex), math.log(ey)
        else:  # one direction barely excited: the isotropic similarity
            dax = day = math.log1p(rel)
            delta = -ang
        self._declare_step(j + 1, dax, day, delta)
        self._ring_st[_RING_QUIET_UNTIL] = t + cfg.calib_step_window_s

    def _declare_step(self, sensor: int, dax: float, day: float, delta: float) -> None:
        """Re-initialise the sensor's calibration states at the direct estimate."""
        cfg = self.config
        idx = np.arange(S.res(sensor).start, S.res(sensor).stop)
        idx_mis = S.misalign(sensor).start
        self.x[idx[0]] += dax
        self.x[idx[1]] += day
        self.x[idx_mis] += delta
        allidx = np.append(idx, idx_mis)
        self.P[allidx, :] = 0.0
        self.P[:, allidx] = 0.0
        self.P[idx, idx] = cfg.calib_step_res_std**2
        self.P[idx_mis, idx_mis] = cfg.calib_step_misalign_std_rad**2
        self.calibration_steps += 1
        self._ring_st[_RING_LEN] = self._ring_st[_RING_HEAD] = 0.0
        self._step_szz[:] = 0.0
        self._step_zsum[:] = 0.0
        self._step_n = 0
        self._step_blocks = 0
        self._step_chunk_t0 = None
        self._slow_ratios[:] = 0.0


def _similarities(
    szz: np.ndarray, g: np.ndarray, ks: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """From the second moments of the counts: per sensor the complex similarity q (3,)
    of its measured against its predicted motion (u = q v in its complex frame), sum
    |v|^2 (3,), and the blocks sum u v^T, sum v v^T (3, 2, 2), all in mm."""
    cmp_ = (ks[:, None] * (szz @ g.T)) * ks[None, :]
    cpp = (ks[:, None] * (g @ szz @ g.T)) * ks[None, :]
    cuv = np.empty((N_SENSORS, 2, 2))
    cvv = np.empty((N_SENSORS, 2, 2))
    for i in range(N_SENSORS):
        sl = slice(2 * i, 2 * i + 2)
        cuv[i], cvv[i] = cmp_[sl, sl], cpp[sl, sl]
    den = cvv[:, 0, 0] + cvv[:, 1, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        q = (cuv[:, 0, 0] + cuv[:, 1, 1] + 1j * (cuv[:, 1, 0] - cuv[:, 0, 1])) / den
    return q, den, cuv, cvv


def _explaining_sensor(
    tot: np.ndarray, g: np.ndarray, ks: np.ndarray, q: np.ndarray, dev: np.ndarray
) -> int | None:
    """The one sensor (0-based) whose step by its similarity q_j explains the window's
    moments ``tot``: corrected by q_j, the other two agree again, and no other hypothesis
    comes close. None when no single sensor does."""
    resid = np.full(N_SENSORS, np.inf)
    for j in range(N_SENSORS):  # hypothesis j: correct its counts, re-predict the others
        corr = np.eye(2 * N_SENSORS)
        corr[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] /= q[j].real ** 2 + q[j].imag ** 2
        c_, s_ = q[j].real, q[j].imag  # u' = conj(q) u / |q|^2 in the complex frame
        blk = np.array([[c_, s_], [-s_, c_]])
        ksj = ks[2 * j : 2 * j + 2]
        corr[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = (
            (blk / ksj[:, None]) * ksj[None, :] / (c_ * c_ + s_ * s_)
        )
        qh, _, _, _ = _similarities(tot, g @ corr, ks)
        resid[j] = np.abs(np.delete(qh, j) - 1.0).max()
    j = int(np.argmin(resid))
    if resid[j] > _STEP_OTHERS * dev[j] or resid[j] > 0.5 * np.delete(resid, j).min():
        return None
    return j
