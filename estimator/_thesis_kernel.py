"""numba kernel of the thesis method's batch path (estimator.thesis_batch): eqs. 11-26
and the distance test of Appendix I on frame after frame, the arithmetic of
:meth:`estimator.thesis.ThesisOdometry.update` operation for operation. A frame with an
absent sensor, or whose distances the test finds off (a fault to name and rebuild), is
left to the Python path: the kernel returns at it."""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator._batch_rows import has_motion
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator.records import N_SENSORS

EV_DONE, EV_PYTHON = 0, 1
_HALF_PI = 0.5 * math.pi
_PI_6 = math.pi / 6.0
# Layout of ``geo`` (3, 9) per sensor: px, py, delta, cos_a, sin_a, rx, ry, y sign, distance
G_PX, G_PY, G_DELTA, G_COS, G_SIN, G_RX, G_RY, G_YSIGN, G_DIST = range(9)
# Layout of ``pose`` (4,): x_mm, y_mm, the thesis's varphi (clockwise), t_s
P_X, P_Y, P_VARPHI, P_T = 0, 1, 2, 3


@njit(cache=CACHE)
def _atan_ratio(num, den):
    if den == 0.0:
        return math.copysign(_HALF_PI, num)
    return math.atan(num / den)


@njit(cache=CACHE)
def _displacements_into(z, geo, body_axes, dx, dy):
    """Eqs. 11-16: each sensor's counts as its displacement in the body frame, mm."""
    for i in range(N_SENSORS):
        sx = z[2 * i]
        sy = z[2 * i + 1] * geo[i, G_YSIGN]
        ca, sa = geo[i, G_COS], geo[i, G_SIN]
        if body_axes:
            dx[i] = geo[i, G_RX] * (ca * sx - sa * sy)
            dy[i] = geo[i, G_RY] * (sa * sx + ca * sy)
        else:
            ex = geo[i, G_RX] * sx
            ey = geo[i, G_RY] * sy
            dx[i] = ca * ex - sa * ey
            dy[i] = sa * ex + ca * ey


@njit(cache=CACHE)
def _distance_test(geo, dx, dy, tolerance, changes):
    """Eqs. 36-41: the distances between the sensors' new positions against the given
    ones, their changes into ``changes``; returns (all within ``tolerance``, the largest
    change), stopping at the first one off."""
    statistic = 0.0
    for k in range(N_SENSORS):
        a, b = k, (k + 1) % N_SENSORS  # DISTANCE_PAIRS: (0, 1), (1, 2), (2, 0)
        ax, ay = geo[a, G_PX] + dx[a], geo[a, G_PY] + dy[a]
        bx, by = geo[b, G_PX] + dx[b], geo[b, G_PY] + dy[b]
        ex, ey = ax - bx, ay - by
        change = math.sqrt(ex * ex + ey * ey) - geo[k, G_DIST]
        changes[k] = change
        if abs(change) > tolerance:
            return False, statistic
        if k == 0 or abs(change) > statistic:
            statistic = abs(change)
    return True, statistic


@njit(cache=CACHE)
def _move(geo, dx, dy, pose):
    """Eqs. 17-26: the centroid's displacement and the heading's change, the pose moved
    by both (eq. 18 with the previous heading)."""
    xc = (dx[0] + dx[1] + dx[2]) / 3.0  # eq. 17
    yc = (dy[0] + dy[1] + dy[2]) / 3.0
    q1x, q1y = geo[0, G_PX] + dx[0] - xc, geo[0, G_PY] + dy[0] - yc
    q2x, q2y = geo[1, G_PX] + dx[1] - xc, geo[1, G_PY] + dy[1] - yc
    q3x, q3y = geo[2, G_PX] + dx[2] - xc, geo[2, G_PY] + dy[2] - yc
    varphi1 = _atan_ratio(q1x, q1y) - geo[0, G_DELTA]  # eqs. 20, 22, 24, 25
    varphi2 = _PI_6 - _atan_ratio(q2y, q2x) - geo[1, G_DELTA]
    varphi3 = -_PI_6 - _atan_ratio(q3y, q3x) - geo[2, G_DELTA]
    dphi = -((varphi1 + varphi2 + varphi3) / 3.0)
    c = math.cos(pose[P_VARPHI])
    s = math.sin(pose[P_VARPHI])
    pose[P_X] += c * xc + s * yc
    pose[P_Y] += -s * xc + c * yc
    pose[P_VARPHI] -= dphi  # eq. 26


@njit(cache=CACHE)
def _write_row(j, t, pose, statistic, decision, o_t, o_pose, o_stat, o_dec):
    pose[P_T] = t
    o_t[j] = t
    o_pose[j, 0] = pose[P_X]
    o_pose[j, 1] = pose[P_Y]
    o_pose[j, 2] = -pose[P_VARPHI]
    o_stat[j] = statistic
    o_dec[j] = decision


@njit(cache=CACHE)
def run_frames(
    j0, n, t_end, counts, present, geo, body_axes, gated, tolerance, pose,
    idle_code, accept_code, o_t, o_pose, o_stat, o_changes, o_dec,
):  # fmt: skip
    """Frames ``j0`` to ``n - 1``; returns (the frame it stopped at, EV_*)."""
    dx = np.zeros(N_SENSORS)  # each sensor's displacement in the body frame, mm
    dy = np.zeros(N_SENSORS)
    for j in range(j0, n):
        if not (present[j, 0] and present[j, 1] and present[j, 2]):
            return j, EV_PYTHON
        z = counts[j]
        if not has_motion(z):  # eq. 18 with a zero increment, as the Python path adds it
            c = math.cos(pose[P_VARPHI])
            s = math.sin(pose[P_VARPHI])
            pose[P_X] += c * 0.0 + s * 0.0
            pose[P_Y] += -s * 0.0 + c * 0.0
            pose[P_VARPHI] -= 0.0
            for k in range(N_SENSORS):
                o_changes[j, k] = math.nan
            _write_row(j, t_end[j], pose, 0.0, idle_code, o_t, o_pose, o_stat, o_dec)
            continue
        _displacements_into(z, geo, body_axes, dx, dy)
        statistic = 0.0
        if gated:
            within, statistic = _distance_test(geo, dx, dy, tolerance, o_changes[j])
            if not within:
                return j, EV_PYTHON  # a fault to name: the Python path
        _move(geo, dx, dy, pose)
        _write_row(j, t_end[j], pose, statistic, accept_code, o_t, o_pose, o_stat, o_dec)
    return n, EV_DONE
