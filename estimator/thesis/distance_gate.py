r"""The thesis's distance gate (its Appendix I, :attr:`Gate.DISTANCE`), reproduced faithfully.

Eqs. 27-32: with :math:`\gamma_{12} = 2\pi/3 + \delta_1 - \delta_2` (and cyclically) the
angle at the centre between two sensors, :math:`Ra_1\cos\alpha_1 = Ra_2\cos(\gamma_{12}-
\alpha_1)` (eq. 27) gives :math:`\tan\alpha_1 = (Ra_1/Ra_2 - \cos\gamma_{12})/
\sin\gamma_{12}` (eqs. 28-29, *derived* from the garbled lines), and
:math:`\mathrm{distance}_1 = Ra_1\sin\alpha_1 + Ra_2\sin(\gamma_{12}-\alpha_1)` (eq. 30;
31, 32 for distance 2 = sensors 2-3 and distance 3 = sensors 3-1). This equals
:math:`|p_1 - p_2|` exactly (tested); :func:`sensor_distances_mm` uses the thesis's form.

Eqs. 36-41: after each iteration the new sensor positions :math:`n_i = p_i + d_i` (in C-1;
each iteration restarts from the calibrated positions) give :math:`d_{12}, d_{23}, d_{13}`,
compared with distances 1, 2, 3 at ±0.5 mm. Sensor 1 is faulty when distances 1 and 3 are
both off, sensor 2 when 1 and 2, sensor 3 when 2 and 3.

Eqs. 42-56 (mostly garbled, *derived*): the failed sensor k's new position is rebuilt from
the two good ones. :math:`\beta_k` (eqs. 42, 47, 52) is the direction of the good sensors'
edge; :math:`\theta_k` (eqs. 44, 49, 54) adds the calibrated triangle's interior angle at
the known sensor (eqs. 33-35: a, b, c); the new position is the known sensor's plus the
known distance along :math:`\theta_k` (eqs. 45, 50, 55), and the corrected displacement is
:math:`d_k = n_k'' - p_k` (eqs. 46, 51, 56). The known sensor is the one the text names:
sensor 3 for sensor 1, sensor 1 for sensors 2 and 3 (eq. 55 prints "distance 2", i.e.
sensor 2's side; both give the same point when the good pair keeps its distance). This
module computes the same construction with vectors: the edge's unit vector rotated by the
signed interior angle (taken from the calibrated positions, exactly the angles of eqs.
33-35). It equals the :math:`\tan^{-1}` form whenever :math:`|\beta_k| < 90°`, i.e. for any
rotation below 90° in one frame, and needs no special case for eqs. 43/48/53. The position
algorithm then runs with the corrected displacement.

Cases the thesis leaves open, and what this module does:

- Exactly one distance off: no sensor has both of its distances off, the thesis's rule
  names none, the data is used as is (``ACCEPT``, ``detail["mismatched"]`` lists it).
- All three off (two or more sensors failing): the thesis says it "is not possible to know
  which one gives the correct data" and gives no action. Default
  (:attr:`UnresolvedFaults.USE`): use the data as is (``ACCEPT``,
  ``detail["faulty"] = "several"``); :attr:`UnresolvedFaults.SKIP`: no motion this frame
  (``COAST``).
- A sensor not ``present`` (disconnected): the thesis has no notion of it. With the gate it
  is the failed sensor, rebuilt from the other two (``ISOLATE``, ``detail["absent"]``),
  provided their own distance holds; two absent is unresolved. Without the gate its counts
  are zero.
- Counts no robot can make (a sensor beyond ``max_sensor_speed_mm_s``): the sensor is
  absent for the frame, as above, and the record says ``IMPLAUSIBLE``
  (:mod:`estimator.plausibility`).
- A frame with no counts at all and every sensor present is ``IDLE``: the increment is
  exactly zero (the algorithm would give zero up to the rounding of
  :math:`\tan^{-1}(\tan\delta) - \delta`), and costs almost nothing.

The ±0.5 mm tolerance is per iteration (per frame), so what it means depends on the frame
period T: a faulty sensor that errs by less than 0.5 mm per frame passes every frame (at
1 kHz frames that is 500 mm/s of spurious motion; at the thesis's 400 frames/s, 200 mm/s),
and longer frames let more distance-proportional noise and model error into one test.
Even a clean rotation changes :math:`|n_i - n_j|` by :math:`D(\sqrt{1+(\omega T)^2}-1)
\approx D(\omega T)^2/2` (the sensors integrate along their turning axes): with
D = 104 mm (Ra = 60 mm) false alarms start at :math:`\omega T \approx 0.098` rad per frame.
"""

from __future__ import annotations

import enum
import math

from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.method_types import Decision
from trimouse.estimator.params import ThesisView
from trimouse.estimator.records import N_SENSORS

# Section 7: "the chosen error margin was ±0.5 mm" (the setting distance_gate_mm's default)
DISTANCE_TOLERANCE_MM = EstimatorConfig().distance_gate_mm
GATE_NAME = "distance"

# Distances in the thesis's numbering: distance 1 = sensors 1-2, 2 = sensors 2-3, 3 = 3-1
# (eqs. 30-32), as 0-based sensor pairs.
DISTANCE_PAIRS: tuple[tuple[int, int], ...] = ((0, 1), (1, 2), (2, 0))
# The two distances (0-based) that involve each sensor (0-based): section 7.
_DISTANCES_OF_SENSOR: tuple[frozenset[int], ...] = (
    frozenset({0, 2}),
    frozenset({0, 1}),
    frozenset({1, 2}),
)
# For a failed sensor k: (known sensor a, other good sensor b), 0-based (Appendix I text).
_CORRECTION_FROM: tuple[tuple[int, int], ...] = ((2, 1), (0, 2), (0, 1))


class UnresolvedFaults(enum.Enum):
    """What the distance gate does when it cannot name one faulty sensor."""

    USE = "use"  # the data as is (the thesis gives no other action)
    SKIP = "skip"  # no motion this frame (decision COAST)


def sensor_distances_mm(view: ThesisView) -> tuple[float, float, float]:
    """Eqs. 27-32: distances 1 (sensors 1-2), 2 (2-3), 3 (3-1) from the calibration, mm.

    .. math:: \\tan\\alpha = \\frac{Ra_i/Ra_j - \\cos\\gamma}{\\sin\\gamma},\\quad
              \\mathrm{distance} = Ra_i\\sin\\alpha + Ra_j\\sin(\\gamma - \\alpha),\\quad
              \\gamma = \\tfrac{2\\pi}{3} + \\delta_i - \\delta_j

    Equal to :math:`|p_i - p_j|` exactly (the thesis's form is kept).
    """
    out = []
    for i, j in DISTANCE_PAIRS:
        ra_i, ra_j = view.sensors[i].radius_mm, view.sensors[j].radius_mm
        gamma = 2.0 * math.pi / 3.0 + view.sensors[i].delta_rad - view.sensors[j].delta_rad
        alpha = math.atan((ra_i / ra_j - math.cos(gamma)) / math.sin(gamma))
        out.append(ra_i * math.sin(alpha) + ra_j * math.sin(gamma - alpha))
    return (out[0], out[1], out[2])


def correction_vectors(
    px: tuple[float, ...], py: tuple[float, ...], distances_mm: tuple[float, float, float]
) -> tuple[tuple[float, float], ...]:
    """Eqs. 42-56's constants per failed sensor k, with the known sensor a and the other
    good one b: the known distance |p_k - p_a| times (cos, sin) of the signed interior
    angle at a from edge a->b to edge a->k."""
    corr = []
    for k, (a, b) in enumerate(_CORRECTION_FROM):
        ex, ey = px[b] - px[a], py[b] - py[a]
        kx, ky = px[k] - px[a], py[k] - py[a]
        angle = math.atan2(ex * ky - ey * kx, ex * kx + ey * ky)
        length = distances_mm[_pair_index(a, k)]
        corr.append((length * math.cos(angle), length * math.sin(angle)))
    return tuple(corr)


class ThesisDistanceGate:
    """Appendix I's part of :class:`estimator.thesis.ThesisOdometry` (a mixin)."""

    distance_tolerance_mm: float
    distances_mm: tuple[float, float, float]
    unresolved: UnresolvedFaults
    _px: tuple[float, ...]
    _py: tuple[float, ...]
    _correction: tuple[tuple[float, float], ...]

    def _distance_gate(
        self, dx: list[float], dy: list[float], absent: list[int]
    ) -> tuple[Decision, int | None, float, tuple[float, ...], dict]:
        """Eqs. 36-56 in place on ``dx, dy``: test, name the faulty sensor, rebuild it."""
        # Eqs. 36-38: new sensor positions in C-1.
        nx = [self._px[i] + dx[i] for i in range(N_SENSORS)]
        ny = [self._py[i] + dy[i] for i in range(N_SENSORS)]
        # Eqs. 39-41 against distances 1, 2, 3.
        # sqrt of the sum of squares as eqs. 39-41 write it (and the compiled batch path
        # computes it: math.hypot's own rounding is CPython's, not the C library's)
        changes = tuple(
            _distance(nx[i] - nx[j], ny[i] - ny[j]) - self.distances_mm[k]
            for k, (i, j) in enumerate(DISTANCE_PAIRS)
        )
        testable = [
            k for k, (i, j) in enumerate(DISTANCE_PAIRS) if i not in absent and j not in absent
        ]
        statistic = max((abs(changes[k]) for k in testable), default=0.0)
        off = frozenset(k for k in testable if abs(changes[k]) > self.distance_tolerance_mm)
        detail: dict = {}
        if absent:
            detail["absent"] = [i + 1 for i in absent]

        failed: int | None = None
        if len(absent) == 1:
            if not off:
                failed = absent[0]
        elif not absent:
            if not off:
                return Decision.ACCEPT, None, statistic, changes, detail
            if len(off) == 1:
                detail["mismatched"] = [k + 1 for k in sorted(off)]
                return Decision.ACCEPT, None, statistic, changes, detail
            if len(off) == 2:
                failed = _DISTANCES_OF_SENSOR.index(off)
        if failed is not None and self._rebuild(failed, nx, ny, dx, dy):
            return Decision.ISOLATE, failed + 1, statistic, changes, detail

        # Two or more sensors failing (or absent): the thesis cannot know which.
        detail["faulty"] = "several"
        if off:
            detail["mismatched"] = [k + 1 for k in sorted(off)]
        if self.unresolved is UnresolvedFaults.SKIP:
            return Decision.COAST, None, statistic, changes, detail
        return Decision.ACCEPT, None, statistic, changes, detail

    def _rebuild(
        self, k: int, nx: list[float], ny: list[float], dx: list[float], dy: list[float]
    ) -> bool:
        """Eqs. 42-56: sensor k's new position from the good ones, and its displacement."""
        a, b = _CORRECTION_FROM[k]
        ex, ey = nx[b] - nx[a], ny[b] - ny[a]
        norm = math.hypot(ex, ey)
        if norm == 0.0:
            return False
        ex, ey = ex / norm, ey / norm
        lc, ls = self._correction[k]  # known distance times (cos, sin) of the interior angle
        new_x = nx[a] + lc * ex - ls * ey  # eqs. 45, 50, 55
        new_y = ny[a] + ls * ex + lc * ey
        dx[k] = new_x - self._px[k]  # eqs. 46, 51, 56
        dy[k] = new_y - self._py[k]
        return True


def _distance(dx: float, dy: float) -> float:
    return math.sqrt(dx * dx + dy * dy)


def _pair_index(i: int, j: int) -> int:
    """Index (0-2) of the thesis's distance between 0-based sensors i and j."""
    for k, pair in enumerate(DISTANCE_PAIRS):
        if set(pair) == {i, j}:
            return k
    raise ValueError(f"no distance between sensors {i + 1} and {j + 1}")
