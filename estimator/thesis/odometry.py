r"""The thesis's own algorithm (sections 6-7), reproduced faithfully.

This is the baseline every later figure is compared with, so it is the thesis's method
with its approximations kept, not an improved one. The OCR of the thesis garbles or drops
most equations; each one below is either read from the OCR or, where it is unreadable,
derived from the geometry the text and figures describe (marked *derived*).

Symbols and conventions
-----------------------
Sensor i = 1, 2, 3 (index ``i - 1`` in arrays); nominal angle
:math:`\theta_i = 90° + (i-1)\,120°`; thesis parameters :math:`Ra_i` (mm),
:math:`\delta_i` (rad, **clockwise positive**), :math:`r_{x,i}, r_{y,i}` (mm/count).
:math:`s^{R_i}_i = (s_{x,i}, s_{y,i})` are sensor i's counts in its own right-handed frame
(raw evdev counts with ``flip_y`` applied). The calibrated sensor position in C is
(eqs. 19, 21, 23, 36-38 and :mod:`estimator.params`)

.. math:: p_1 = Ra_1(\sin\delta_1, \cos\delta_1),\quad
          p_2 = -Ra_2(\cos(\tfrac{\pi}{6}-\delta_2), \sin(\tfrac{\pi}{6}-\delta_2)),\quad
          p_3 = Ra_3(\cos(\tfrac{\pi}{6}+\delta_3), -\sin(\tfrac{\pi}{6}+\delta_3))

(the OCR drops the minus signs of p_2's second and p_3's second component; they follow
from sensor 2 at 210° and sensor 3 at 330°).

The thesis's rotation :math:`\varphi` is **clockwise positive**: eqs. 22/24 give
:math:`\varphi = \pi/6 - \tan^{-1}(y'/x') - \delta`, which *decreases* when the sensor's new
position turns counter-clockwise. Our field frame F is CCW positive (docs/frames.md), so the
output heading is :math:`\phi = -\varphi`. Eq. 18's matrix
:math:`[[\cos\varphi, \sin\varphi], [-\sin\varphi, \cos\varphi]]` is then exactly our
:math:`R(\phi)` (body to field): the thesis is self-consistent and eq. 18 maps unchanged.

The algorithm, one iteration (one frame) at a time
--------------------------------------------------
Eqs. 11-16 (*derived*; 11-13 are missing from the OCR): the coordinate-change matrix
:math:`A_i` takes sensor i's frame into C; it is the rotation by the sensor's x-axis angle
:math:`\psi_i = \theta_i - 90° - \delta_i`, i.e. :math:`A_1` is the clockwise rotation by
:math:`\delta_1`, :math:`A_2 = R(120° - \delta_2)`, :math:`A_3 = R(240° - \delta_3)`.
The sensor's displacement in C is

.. math:: d_i = A_i\,\mathrm{diag}(r_{x,i}, r_{y,i})\, s^{R_i}_i .

The OCR of eq. 17 (and 19, 36-38) prints the resolutions multiplying the components
*after* :math:`A_i`, :math:`\mathrm{diag}(r_{x,i}, r_{y,i})\,A_i\, s^{R_i}_i`. That is only
consistent with the thesis's own calibration (eqs. 2-3 measure :math:`r_{x,i}, r_{y,i}`
along the sensor's own axes) when :math:`r_{x,i} = r_{y,i}`; the default
(:attr:`ResolutionAxes.SENSOR`) applies them on the sensor's axes, the literal print is
available as :attr:`ResolutionAxes.BODY` (see ``tests/estimator/test_thesis.py`` for its size).

Eq. 17: the centre's displacement is the mean :math:`x_c = \tfrac13\sum_i d_i` (exact only
when the reference point is the sensors' centroid).

Eqs. 19, 21, 23: each sensor's new position, seen from the new centre, in the previous
frame C-1: :math:`q_i = p_i + d_i - x_c`.

Eqs. 20, 22, 24 (20 is missing from the OCR, *derived* like 22/24; 22/24 read):

.. math:: \varphi_{t,1} = \tan^{-1}(x'_1/y'_1) - \delta_1,\quad
          \varphi_{t,2} = \tfrac{\pi}{6} - \tan^{-1}(y'_2/x'_2) - \delta_2,\quad
          \varphi_{t,3} = -\tfrac{\pi}{6} - \tan^{-1}(y'_3/x'_3) - \delta_3

with the principal-value :math:`\tan^{-1}` as printed (not atan2; they agree while each
sensor stays within ±90° of its reference direction in one frame, i.e. always). Sensor 1
uses x'/y' because its y'/x' would cross the branch at x' = 0, its nominal position.
A zero denominator gives ±π/2, like the thesis's constant in eqs. 43/48/53.

Eq. 25 (*derived*: "the mean value at each iteration"):
:math:`\varphi_t = \tfrac13\sum_i \varphi_{t,i}`.

Eq. 18 (read; the subscript of the matrix is garbled): the field position moves by
:math:`x^F_t = x^F_{t-1} + [[\cos\varphi, \sin\varphi], [-\sin\varphi, \cos\varphi]]\,x_c`
with :math:`\varphi = \varphi_{t-1}`, the heading of the previous iteration, because
:math:`x_c` is expressed in C-1 (the frame at the start of the step).

Eq. 26: :math:`\varphi = \sum_t \varphi_t`.

The heading per frame is :math:`\tan^{-1}(\omega T)`, not :math:`\omega T`, on a rotation
about the centroid (a mouse integrates its arc along its own turning axes, so
:math:`q_i = p_i + \omega T J p_i`): the departure is :math:`(\omega T)^3/3` per frame.
The translation is the first-order :math:`x_c = vT` instead of :math:`V(\omega T)vT`: a
departure of about :math:`\tfrac12\,\omega T\,|v| T` per frame. With the reference point
off the centroid by :math:`\bar c`, :math:`x_c` gains :math:`\omega T J\bar c` (the thesis
tracks the centroid). ``tests/estimator/test_thesis.py`` measures all three.

Appendix I, the distance gate (:attr:`Gate.DISTANCE`), is :mod:`estimator.thesis.distance_gate`.
:attr:`Gate.PARITY` is not a thesis gate: asking for it raises :class:`ValueError`
("the thesis method supports --gate distance|none"); the command line maps its default
gate for ``--method thesis``. :attr:`Gate.NONE` runs eqs. 11-26 with no check and returns
no gate record.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np
from trimouse.estimator.method_types import Decision, Gate, GateRecord, StepResult
from trimouse.estimator.params import NOMINAL_ANGLE_RAD, RobotParams, to_thesis_view
from trimouse.estimator.plausibility import PlausibilityScreen
from trimouse.estimator.records import N_SENSORS, Frame, FrameBatch, PoseSample
from trimouse.estimator.step_batch import StepBatch
from trimouse.estimator.thesis.distance_gate import (
    GATE_NAME,
    ThesisDistanceGate,
    UnresolvedFaults,
    correction_vectors,
    sensor_distances_mm,
)
from trimouse.estimator.thesis_batch import update_batch as _update_batch

_HALF_PI = 0.5 * math.pi
_PI_6 = math.pi / 6.0


class ResolutionAxes(enum.Enum):
    """Where eq. 17 applies the resolutions (see the module docstring)."""

    SENSOR = "sensor"  # d_i = A_i diag(r) s_i: the resolutions on the sensor's own axes
    BODY = "body"  # d_i = diag(r) A_i s_i: the OCR's literal print of eqs. 17, 19, 36-38


class ThesisIncrement(NamedTuple):
    """One iteration's result, before accumulation.

    ``dx_mm, dy_mm``: the centre's displacement :math:`x_c` in C-1 (eq. 17);
    ``dphi_rad``: the rotation, CCW positive (minus eq. 25's :math:`\\varphi_t`);
    ``decision``, ``sensor`` (1-3 or None), ``statistic`` (max |distance change|, mm),
    ``distance_change_mm`` (3 values: distances 1, 2, 3; empty without the gate),
    ``detail``: what the gate record's detail carries.
    """

    dx_mm: float
    dy_mm: float
    dphi_rad: float
    decision: Decision
    sensor: int | None
    statistic: float
    distance_change_mm: tuple[float, ...]
    detail: dict


def _atan_ratio(num: float, den: float) -> float:
    """The thesis's principal-value tan^-1(num / den); ±pi/2 when den == 0."""
    if den == 0.0:
        return math.copysign(_HALF_PI, num)
    return math.atan(num / den)


class ThesisOdometry(ThesisDistanceGate):
    """The thesis's dead reckoning, frame by frame (a :class:`FrameEstimator`).

    Parameters
    ----------
    params : RobotParams
        Converted to the thesis view (Ra, delta, rx, ry). When a sensor's axes are not
        tangential/radial (``ThesisView.exact`` False) its :math:`A_i` uses the sensor's
        actual axis angle (delta plus the view's remainder) while positions and the
        reference angles of eqs. 20-24 use the position's delta; with an exact view these
        are the thesis's twelve parameters and nothing else.
    gate : Gate
        ``Gate.DISTANCE`` (Appendix I) or ``Gate.NONE``; ``Gate.PARITY`` raises ValueError.
    start_time_s : float
        Time of the initial pose (the origin, heading 0).
    distance_tolerance_mm : float or None
        The gate's margin per iteration; None: the parameters' ``distance_gate_mm``
        (thesis: 0.5 mm).
    resolution_axes : ResolutionAxes
        Where eq. 17 applies the resolutions (module docstring).
    unresolved : UnresolvedFaults
        What to do when two or more sensors fail.
    """

    def __init__(
        self,
        params: RobotParams,
        *,
        gate: Gate = Gate.DISTANCE,
        start_time_s: float = 0.0,
        distance_tolerance_mm: float | None = None,
        resolution_axes: ResolutionAxes = ResolutionAxes.SENSOR,
        unresolved: UnresolvedFaults = UnresolvedFaults.USE,
    ) -> None:
        if gate is Gate.PARITY:
            raise ValueError(
                "the thesis method supports --gate distance|none (parity is not a thesis gate)"
            )
        if gate not in (Gate.DISTANCE, Gate.NONE):
            raise ValueError(f"unknown gate {gate!r}")
        if distance_tolerance_mm is None:
            distance_tolerance_mm = params.estimator.distance_gate_mm
        if not (distance_tolerance_mm > 0.0 and math.isfinite(distance_tolerance_mm)):
            raise ValueError(f"distance tolerance must be positive, got {distance_tolerance_mm}")
        self.gate = gate
        self.distance_tolerance_mm = float(distance_tolerance_mm)
        self.resolution_axes = resolution_axes
        self.unresolved = unresolved
        self.view = to_thesis_view(params)
        self.screen = PlausibilityScreen(params)

        ra = [s.radius_mm for s in self.view.sensors]
        delta = [s.delta_rad for s in self.view.sensors]
        self._delta = tuple(delta)
        # Calibrated positions (eqs. 19/21/23): Ra (cos(theta - delta), sin(theta - delta)).
        self._px = tuple(ra[i] * math.cos(NOMINAL_ANGLE_RAD[i] - delta[i]) for i in range(3))
        self._py = tuple(ra[i] * math.sin(NOMINAL_ANGLE_RAD[i] - delta[i]) for i in range(3))
        # A_i = R(psi_i), psi_i = theta_i - 90 deg - delta_i (+ remainder if not exact).
        psi = [
            NOMINAL_ANGLE_RAD[i] - _HALF_PI - delta[i] + self.view.axis_remainder_rad[i]
            for i in range(3)
        ]
        self._cos_a = tuple(math.cos(p) for p in psi)
        self._sin_a = tuple(math.sin(p) for p in psi)
        self._rx = tuple(s.res_x_mm for s in self.view.sensors)
        self._ry = tuple(s.res_y_mm for s in self.view.sensors)
        self._ysign = tuple(float(v) for v in params.y_signs())
        self.distances_mm = sensor_distances_mm(self.view)
        self._correction = correction_vectors(self._px, self._py, self.distances_mm)

        self._t_s = float(start_time_s)
        self._x_mm = 0.0
        self._y_mm = 0.0
        self._varphi_rad = 0.0  # the thesis's heading, eq. 26, clockwise positive

    # ------------------------------------------------------------------ state
    @property
    def heading_thesis_rad(self) -> float:
        """Eq. 26's :math:`\\varphi`, clockwise positive (the output heading is its negative)."""
        return self._varphi_rad

    @property
    def positions_mm(self) -> np.ndarray:
        """The calibrated sensor positions of eqs. 19/21/23 in C, shape (3, 2), mm."""
        return np.c_[self._px, self._py]

    @property
    def pose(self) -> PoseSample:
        """The current pose in F: mm, rad CCW positive."""
        return PoseSample(self._t_s, self._x_mm, self._y_mm, -self._varphi_rad)

    # ------------------------------------------------------------------ one frame
    def update(self, frame: Frame) -> StepResult:
        """Run one iteration on ``frame`` and return the pose after it (and the gate record);
        a sensor with implausible counts left out (:mod:`estimator.plausibility`)."""
        return self.screen.update(frame, self._update)

    def _update(self, frame: Frame) -> StepResult:
        inc = self.increment(frame.counts, frame.present)
        # Eq. 18 with the previous heading, mapped: R(phi_{t-1}) with phi = -varphi.
        c = math.cos(self._varphi_rad)
        s = math.sin(self._varphi_rad)
        self._x_mm += c * inc.dx_mm + s * inc.dy_mm
        self._y_mm += -s * inc.dx_mm + c * inc.dy_mm
        self._varphi_rad -= inc.dphi_rad  # eq. 26
        self._t_s = float(frame.t_end_s)
        pose = PoseSample(self._t_s, self._x_mm, self._y_mm, -self._varphi_rad)
        if self.gate is Gate.NONE:
            return StepResult(pose=pose)
        detail = dict(inc.detail)
        if inc.distance_change_mm:
            detail["distance_change_mm"] = list(inc.distance_change_mm)
        record = GateRecord(
            t_s=self._t_s,
            gate=GATE_NAME,
            statistic=inc.statistic,
            threshold=self.distance_tolerance_mm,
            decision=inc.decision,
            sensor=inc.sensor,
            detail=detail,
        )
        return StepResult(pose=pose, gate=record)

    def update_batch(self, frames: FrameBatch) -> StepBatch:
        """Frames in a row on the compiled path (estimator.thesis_batch): row j is what
        :meth:`update` gives for frame j."""
        frames, bad = self.screen.batch(frames)
        out = _update_batch(self, frames, GATE_NAME)
        self.screen.mark_batch(out, bad)
        return out

    def increment(self, counts: np.ndarray, present: np.ndarray | None = None) -> ThesisIncrement:
        """Eqs. 11-25 (and Appendix I when gated) on one frame's raw counts (3, 2)."""
        flat = np.asarray(counts, dtype=float).reshape(-1).tolist()
        if len(flat) != 2 * N_SENSORS:
            raise ValueError(f"counts must have shape (3, 2), got {np.shape(counts)}")
        absent = [] if present is None else [i for i in range(N_SENSORS) if not bool(present[i])]
        if not absent and not any(flat):
            return ThesisIncrement(0.0, 0.0, 0.0, Decision.IDLE, None, 0.0, (), {})

        # Eqs. 11-16: each sensor's displacement in C (mm).
        dx = [0.0, 0.0, 0.0]
        dy = [0.0, 0.0, 0.0]
        body_axes = self.resolution_axes is ResolutionAxes.BODY
        for i in range(N_SENSORS):
            if i in absent:
                continue
            sx = flat[2 * i]
            sy = flat[2 * i + 1] * self._ysign[i]
            ca, sa = self._cos_a[i], self._sin_a[i]
            if body_axes:
                dx[i] = self._rx[i] * (ca * sx - sa * sy)
                dy[i] = self._ry[i] * (sa * sx + ca * sy)
            else:
                ex = self._rx[i] * sx
                ey = self._ry[i] * sy
                dx[i] = ca * ex - sa * ey
                dy[i] = sa * ex + ca * ey

        decision = Decision.ACCEPT
        sensor: int | None = None
        statistic = 0.0
        changes: tuple[float, ...] = ()
        detail: dict = {}
        if self.gate is Gate.DISTANCE:
            outcome = self._distance_gate(dx, dy, absent)
            decision, sensor, statistic, changes, detail = outcome
            if decision is Decision.COAST:
                return ThesisIncrement(0.0, 0.0, 0.0, decision, None, statistic, changes, detail)

        # Eq. 17: the centre's displacement, the mean of the three.
        xc = (dx[0] + dx[1] + dx[2]) / 3.0
        yc = (dy[0] + dy[1] + dy[2]) / 3.0
        # Eqs. 19, 21, 23: new sensor positions seen from the new centre, in C-1.
        px, py, delta = self._px, self._py, self._delta
        q1x, q1y = px[0] + dx[0] - xc, py[0] + dy[0] - yc
        q2x, q2y = px[1] + dx[1] - xc, py[1] + dy[1] - yc
        q3x, q3y = px[2] + dx[2] - xc, py[2] + dy[2] - yc
        # Eqs. 20, 22, 24 (clockwise positive) and 25 (their mean).
        varphi1 = _atan_ratio(q1x, q1y) - delta[0]
        varphi2 = _PI_6 - _atan_ratio(q2y, q2x) - delta[1]
        varphi3 = -_PI_6 - _atan_ratio(q3y, q3x) - delta[2]
        varphi_t = (varphi1 + varphi2 + varphi3) / 3.0
        return ThesisIncrement(xc, yc, -varphi_t, decision, sensor, statistic, changes, detail)
