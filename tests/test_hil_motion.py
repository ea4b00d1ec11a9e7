"""Hardware in the loop, in motion: a simulated rigid motion injected per mouse into the QEMU
guest's three USB mice while the real ``trimouse live`` runs there (``motion_run``,
tests/hil/motion_scenario.py; the motion and its slow motion: tests/hil/motion_plan.py).
Here the clean run, every report injected: its counts, its accuracy against the simulated
truth, the live trajectory against the replay of its recording, the latency in the guest.
The tolerances are stated in tests/hil/motion_tolerances.py; a failed accuracy check of a
run the rig disturbed is an expected failure (tests/hil/disturbance.py).

Skipped with the reason when QEMU or the kernel cache is missing (tests/hil/setup.sh).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hil.disturbance import expected_to_fail_if_disturbed
from hil.motion_analysis import sent, totals
from hil.motion_plan import METHOD, SLOW
from hil.motion_tolerances import (
    LIVE_PHI_RAD,
    LIVE_POS_MM,
    PHI_FACTOR,
    PHI_FLOOR_DEG,
    POS_FACTOR,
    POS_FLOOR_MM,
)
from hil.prerequisites import CACHE
from trimouse.estimator.records import Report, SensorStatus

SCENARIO_BUDGET_S = 300.0

pytestmark = pytest.mark.hil


def test_recording_holds_every_injected_count_of_the_motion(motion_run):
    # GIVEN the simulated motion injected into the guest's mice while trimouse live records
    r = motion_run
    assert r["clean"]["rc"] == 0, r["clean"]["err"]
    # WHEN its recording is read back
    items = r["clean"]["items"]
    # THEN every injected count is there, on the right sensor, nothing dropped
    sim = totals(r["result"].reports)
    assert sent(r, "clean") == sim  # all of the simulated counts were injected ...
    assert totals(items) == sim  # ... and all of them recorded, per sensor
    assert not r["clean"]["truncated"]
    assert all(st.syn_dropped == 0 and st.late == 0 for st in r["clean"]["stats"].values())
    assert not [i for i in items if isinstance(i, SensorStatus)]


def test_replay_of_the_rig_recording_matches_the_simulated_truth(motion_run):
    # GIVEN the recording of the clean run, and the host replay of the same simulated reports
    # as the rig injected them: with the rig's time-line shifts (its injector's stalls, every
    # mouse paused at once; PlayLog.shifts) applied exactly as the rig's player applied them.
    # The motion the guest's mice were given includes those pauses (about 23 of them, 1.2 s
    # in all, on a loaded 2-core host), a stop-and-go the estimator follows less well than
    # the smooth simulated motion: measured, the stall-free host replay 1.28 mm / 0.15 deg at
    # the end, the stall-aware one about 10 mm / 1.7 deg, the rig replay about 21 mm /
    # 3.1 deg. The margins (x 2, + 8 mm / 1 deg) are the rig's own timing on top (8 ms poll
    # quantisation, injections up to stall_s late).
    r = motion_run
    base, rig, free = r["clean"]["baseline"], r["clean"]["errors"], r["host_errors"]
    print(f"rig replay {rig.tolist()}\nstall-aware host {base.tolist()}")
    print(f"stall-free host (informational) {free.tolist()}")
    # THEN at every rest and at the end, the rig replay's error is within the baseline's
    # (x 2, plus the rig's timing)
    with expected_to_fail_if_disturbed(r, "clean"):
        assert np.all(rig[:, 0] <= POS_FACTOR * base[:, 0] + POS_FLOOR_MM), (rig, base, free)
        assert np.all(rig[:, 1] <= PHI_FACTOR * base[:, 1] + PHI_FLOOR_DEG), (rig, base, free)


def test_live_trajectory_matches_the_replay_of_its_recording(motion_run):
    for name in ("clean", "unplug"):
        live, rep = motion_run[name]["live"], motion_run[name]["replay"]
        # compare on the common time span, the live path interpolated at the replay's frames
        t = rep[:, 0][(rep[:, 0] >= live[0, 0]) & (rep[:, 0] <= live[-1, 0])]
        assert len(t) > 0.9 * len(rep), name
        for k, tol in ((1, LIVE_POS_MM), (2, LIVE_POS_MM), (3, LIVE_PHI_RAD)):
            diff = np.interp(t, live[:, 0], live[:, k]) - np.interp(t, rep[:, 0], rep[:, k])
            assert np.max(np.abs(diff)) <= tol, (name, k, np.max(np.abs(diff)))
        assert np.allclose(live[-1, 1:3], rep[-1, 1:3], atol=LIVE_POS_MM), name


def _event_to_pose_latencies(run: dict) -> tuple[np.ndarray, float]:
    """Per report, from its kernel timestamp to the arrival of the first pose line whose
    frame includes it (s, sorted), and the fraction of reports that have such a line."""
    poses = run["poses"]
    t_rep = np.array([i.t_s for i in run["items"] if isinstance(i, Report)])
    k = np.searchsorted(poses[:, 1], t_rep - 1e-7)
    ok = k < len(poses)
    return np.sort(poses[k[ok], 0] - t_rep[ok]), ok.mean()


def _rounded(row: np.ndarray) -> list[float]:
    return [round(float(v), 3) for v in row]


def _injector_figures(r: dict) -> dict:
    """The injector's figures of both runs."""
    clean, unplug = r["clean"]["log"], r["unplug"]["log"]
    return {
        "reports_injected": clean.injected,
        "play_wall_s": round(clean.wall_s, 2),
        "injection_late_ms_median": round(clean.late_ms_median, 2),
        "injection_late_ms_max": round(clean.late_ms_max, 2),
        "stalls_clean_n_s": [clean.stalls, round(clean.stalled_s, 3)],
        "stalls_unplug_n_s": [unplug.stalls, round(unplug.stalled_s, 3)],
        "late_deliveries_clean_unplug": [r["clean"]["late"], r["unplug"]["late"]],
        "skewed_batches_clean_unplug": [clean.skewed_batches, unplug.skewed_batches],
        "replug_focus_s": round(unplug.focus_s, 3),
        "replug_pause_s": round(unplug.replug_pause_s, 3),
    }


def _error_figures(r: dict) -> dict:
    """The pose errors of both runs and of the host replays, at the end and worst at rest."""
    host, clean, unplug = r["host_errors"], r["clean"]["errors"], r["unplug"]["errors"]
    baseline = r["clean"]["baseline"]
    gap = r["unplug"]["gaps"][0]
    return {
        "host_replay_end_error_mm_deg": _rounded(host[-1]),
        "stall_aware_host_replay_end_error_mm_deg": _rounded(baseline[-1]),
        "stall_aware_host_replay_max_rest_error_mm_deg": _rounded(baseline.max(axis=0)),
        "rig_replay_end_error_mm_deg": _rounded(clean[-1]),
        "rig_replay_max_rest_error_mm_deg": _rounded(clean.max(axis=0)),
        "unplug_replay_end_error_mm_deg": _rounded(unplug[-1]),
        "unplug_live_end_error_mm_deg": _rounded(r["unplug"]["live_errors"][-1]),
        "unplug_gap_s": round(gap[2] - gap[1], 3),
    }


def test_event_to_pose_latency_on_the_rig_and_figures(motion_run):
    """Event-to-pose latency in the guest: from each report's kernel timestamp
    (CLOCK_MONOTONIC) to the arrival of the first pose line (JSON, stdout of trimouse live)
    whose frame includes it, i.e. whose end time t >= the report's. Written with the run's
    figures to tests/hil/cache/last_motion_run.json; the recording and its params are kept
    there for ``benchmarks/latency.py --recording``."""
    r = motion_run
    lat, with_pose = _event_to_pose_latencies(r["clean"])
    assert with_pose > 0.99 and np.all(lat > -1e-3)
    figures = {
        "boot_s": round(r["boot_s"], 2),
        "scenario_s": round(r["total_s"], 1),
        "slow_motion": SLOW,
        "frame_period_ms": 1e3 * SLOW / 125.0,
        "method": METHOD.value,
        **_injector_figures(r),
        **_error_figures(r),
        "event_to_pose_ms_median": round(1e3 * float(np.median(lat)), 2),
        "event_to_pose_ms_p99": round(1e3 * float(lat[int(0.99 * (len(lat) - 1))]), 2),
        "latency_reports": int(len(lat)),
    }
    CACHE.mkdir(parents=True, exist_ok=True)
    (CACHE / "last_motion_run.json").write_text(json.dumps(figures, indent=1) + "\n")
    shutil.copy(r["work"] / "clean.mcap", CACHE / "motion_clean.mcap")
    shutil.copy(r["work"] / "params.toml", CACHE / "motion_params.toml")
    print(figures)
    # the rig's budget under software emulation (both runs, warm-up apart): 188 s measured
    # on a slow host, so it guards against a hang or a runaway, not a few per cent
    assert r["total_s"] < SCENARIO_BUDGET_S, figures
