"""The motion run's pose errors against the simulated truth, on the rig's time line: the
truth and the reports with the rig's time-line shifts applied as :func:`hil.timeline.play`
applied them, the host replay of such reports, and the errors at every rest."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from trimouse.devices.simulator import SimulationResult
from trimouse.devices.source import ListSource
from trimouse.estimator.factory import default_gate
from trimouse.estimator.records import Report

from trimouse.pipeline import replay_steps

from .motion_plan import METHOD, SLOW, slowed_params, slowed_reports
from .timeline import shift_at


def shift_reports(
    result: SimulationResult, shifts: list[tuple[float, float]]
) -> tuple[list[Report], np.ndarray]:
    """The slowed reports with the rig's time-line shifts (PlayLog.shifts: its stalls and
    the replug pause) applied exactly as the rig's player applied them, i.e. the motion the
    rig actually injected: every report of play time >= ``at`` later by the shift. Returns
    them and the truth on the same time line (rows t_s, x_mm, y_mm, phi_rad in slowed,
    shifted time), held still during each pause."""
    reports = slowed_reports(result)
    first = reports[0].t_s
    out = [replace(x, t_s=x.t_s + shift_at(x.t_s - first, shifts)) for x in reports]
    truth = result.truth_array().copy()
    play = truth[:, 0] * SLOW - first
    truth[:, 0] = truth[:, 0] * SLOW + np.array([shift_at(t, shifts) for t in play])
    holds = []  # the pose held from the shift's start to its end
    for at, _ in shifts:
        k = min(int(np.searchsorted(play, at)), len(truth) - 1)
        row = truth[k - 1] if k > 0 else truth[0]
        holds.append((truth[k, 0] - 1e-9, *row[1:4]))
    truth = np.vstack([truth[:, :4], np.array(holds).reshape(-1, 4)])
    return out, truth[np.argsort(truth[:, 0], kind="stable")]


def host_replay(reports: list[Report], result: SimulationResult) -> np.ndarray:
    """``reports`` replayed on the host (same params and method as the rig): TUM rows."""
    steps = replay_steps(ListSource(reports), slowed_params(result), METHOD, default_gate(METHOD))
    return np.array([(s.pose.t_s, s.pose.x_mm, s.pose.y_mm, s.pose.phi_rad) for s in steps])


def pose_errors(
    est: np.ndarray,
    result: SimulationResult,
    offset_s: float,
    shifts: list[tuple[float, float]] | None = None,
) -> np.ndarray:
    """Errors (mm, deg) of ``est`` (TUM rows t, x, y, phi) against the truth at each rest:
    the middle of the pause after every move (alignment-insensitive), the last row = end.
    ``shifts`` (the rig's PlayLog.shifts: stalls, the replug pause): the truth on the
    shifted time line (:func:`shift_reports`), each rest delayed by the shifts made before
    it; ``offset_s``: ``est``'s clock minus that time line's."""
    plan = result.plan
    rests = [
        plan.t_stop_s[m] + 0.5 * move.pause_after_s for m, move in enumerate(result.scenario.moves)
    ]
    shifts = shifts or []
    _, truth = shift_reports(result, shifts)
    first = min(r.t_s for r in result.reports if isinstance(r, Report)) * SLOW
    rows = []
    for t_sim in rests:
        t_line = t_sim * SLOW + shift_at(t_sim * SLOW - first, shifts)
        tt = truth[min(np.searchsorted(truth[:, 0], t_line), len(truth) - 1)]
        e = est[min(np.searchsorted(est[:, 0], t_line + offset_s), len(est) - 1)]
        rows.append((math.hypot(e[1] - tt[1], e[2] - tt[2]), abs(math.degrees(e[3] - tt[3]))))
    end = result.final_pose
    e = est[-1]
    rows.append((math.hypot(e[1] - end[0], e[2] - end[1]), abs(math.degrees(e[3] - end[2]))))
    return np.array(rows)
