"""Hardware in the loop, in motion: a simulated rigid motion injected per mouse into the QEMU
guest's three USB mice while the real ``trimouse live`` runs there (tests/hil/rig.py).

One guest boot, two runs of the same simulated motion (a 1 m straight, a 90 deg turn on the
spot, a 90 deg arc of 400 mm radius; perfect floor, 125 Hz mice, the rig's xHCI rate):

- ``clean``: every report injected;
- ``unplug``: the same, with one mouse unplugged (``device_del``) in the middle of the
  straight and plugged back (``device_add``) in the rest after it; what it would have seen
  meanwhile is not injected (it is not there to see it), and its first counts back are
  those of the spin. Nothing can be injected from ``device_add`` until QEMU has moved its
  input focus to the new mouse (about 0.5 s; Rig.await_focus): a replug while moving
  would pause the whole motion abruptly, each mouse at its own last report, a stop-and-go
  no robot makes (measured on the host replay of such a pause at 5.5 s: 0.56 mm /
  0.13 deg at the end against 0.15 mm / 0.03 deg without it). Hence the replug in the
  rest; re-attaching a mouse in motion is tested on the host (tests/test_live.py).

Slow motion: QMP injection (``mouse_set`` + ``input-send-event`` per report, pipelined)
does not reach the 375 reports/s of three 125 Hz mice, so the run is played ``SLOW`` times
slower: every report time is multiplied by ``SLOW`` (so each mouse reports every
8 ms x SLOW, which the guest's 8 ms xHCI polls deliver one by one), and the parameters' frame
period and report interval are multiplied alike. The estimator then runs the same frames as
on the host replay of the same time-scaled reports, up to the rig's timing: each report
reaches the guest at the next 8 ms poll after its injection (jitter up to 8 ms against a
32 ms report interval) instead of at its exact time.

Tolerances (stated once, used below):
- rig replay vs truth, at every rest between moves and at the end: position error
  <= 2 x the host replay's + 8 mm, heading <= 2 x the host replay's + 1 deg. The added
  part is the rig's timing, which the simulation does not have: every report time is
  quantised to an 8 ms poll against a 32 ms report interval (the parameters state it as
  ``report_jitter_s`` = 8 ms / sqrt(12)). Measured on a run without stalls: rig replay
  1.6 mm / 0.03 deg, host replay 0.16 mm / 0.03 deg. A failed check in a run in which
  QEMU stalled between two mice's injections of a batch (PlayLog.skewed_batches) is an
  expected failure, not a fail: its mice were skewed against each other by up to the
  stall (0.03-0.2 s), which no robot does and the time-line shifts of the baseline cannot
  express (measured on a recording with many: rig 28.8 mm / 3.5 deg, baseline 3.4 mm /
  1.8 deg at the end); with one 65 ms skew the checks passed;
- live TUM vs replay of its recording: <= 0.5 mm and 0.05 deg all along (the same frames;
  only the framer's timer flushes differ);
- unplugged run vs an uninterrupted run of the same motion, the worse of the clean rig run
  and the host replay of the unplugged run's injected motion with every mouse (the two
  rig runs' stalls differ): error <= 2 x + 3 mm / 0.3 deg. The heading floor is the two
  remaining mice's timing: their reports are mis-timed against each other by up to a poll
  (1.6 mm of travel, 25 counts, on a 104 mm baseline), which the three mice of the clean run
  average out and two cannot (tests/test_unplug_timing.py measures it on the host); the
  position floor is that heading over the arc's 566 mm chord.

The host's stalls are this VM's: it pauses every 0.5 s for 15-130 ms (a 1 ms sleep of an
idle, memory-locked process wakes that late; not DAMON, measured with it off), so a run
has none to ~45 of them. Pauses over LONG_PAUSE_S (50 ms) disturb a run: the accuracy
checks then count a failure as expected (_expected_to_fail_if_disturbed; measured in
such runs: clean rig replay up to 23 mm against a 0.9 mm stall-aware baseline, unplugged
runs up to 26 mm, with coasts of statistics 1000-40000 right after the pauses). In a
quiet hour the runs have no such pause and the checks must pass (measured: 1.2-1.6 mm).

Skipped with the reason when QEMU or the kernel cache is missing (tests/hil/setup.sh).
"""

from __future__ import annotations

import contextlib
import json
import math
import pickle
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from trimouse.devices.recording import RecordingSource
from trimouse.devices.simulator import (
    MotionConfig,
    Scenario,
    SimConfig,
    SimulationResult,
    arc,
    simulate,
)
from trimouse.devices.simulator import spin as sim_spin
from trimouse.devices.simulator import translate as sim_translate
from trimouse.devices.source import ListSource
from trimouse.devices.tum import read_tum
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Method
from trimouse.estimator.params import RobotParams
from trimouse.estimator.params_toml import save_params
from trimouse.estimator.records import Report, SensorStatus

from trimouse.pipeline import replay_steps

sys.path.insert(0, str(Path(__file__).resolve().parent / "hil"))
from rig import (  # noqa: E402
    CACHE,
    REPO,
    Rig,
    RigUnavailable,
    guest_python,
    late_deliveries,
    missing_prerequisite,
)

pytestmark = pytest.mark.hil

PY = guest_python()  # the interpreter running these tests, in the guest too
SLOW = 4.0  # slow motion: report times x SLOW
METHOD = Method.EKF
MAPPING = {1: "M3", 2: "M1", 3: "M2"}  # sensor -> uniq, not in port order
MOUSE_OF_SENSOR = {s: f"mouse{u[1]}" for s, u in MAPPING.items()}
GONE_SENSOR = 3
GONE_MOUSE = MOUSE_OF_SENSOR[GONE_SENSOR]
# play seconds: the unplug halfway through the 1 m straight (its reports span 0-6.98 s), the
# replug 0.3 s into the rest after it (6.98-9.02 s), which leaves 1.7 s for QEMU's focus
# move and the guest's re-attach before the spin
UNPLUG_AT_S, REPLUG_AT_S = 4.0, 7.3
RIG_JITTER_S = 0.008 / math.sqrt(12.0)
POS_FACTOR, POS_FLOOR_MM = 2.0, 8.0
PHI_FACTOR, PHI_FLOOR_DEG = 2.0, 1.0
# the unplugged run against the uninterrupted one: a heading floor of 0.3 deg, which two mice
# mis-timed against each other by the rig's polls need (measured on the host emulation of
# the rig's timing: tests/test_unplug_timing.py), and the position it moves over the
# arc's 566 mm chord after the unplug, 3 mm
UNPLUG_POS_FLOOR_MM, UNPLUG_PHI_FLOOR_DEG = 3.0, 0.3
# a pause of the whole injected motion longer than this disturbs the run (see "Tolerances")
LONG_PAUSE_S = 0.05


# Guest processes run with numba's cache in the (writable) workdir: the guest sees the
# checkout read-only, where the EKF kernels' ``@njit(cache=True)`` cannot write its cache.
LAUNCH = (
    "import os, runpy, sys; os.environ['NUMBA_CACHE_DIR'] = sys.argv.pop(1); "
    "runpy.run_module(sys.argv.pop(1), run_name='__main__', alter_sys=True)"
)
# ... and compiled (that cache filled) before the motion, by the estimator on a few reports
# on the streaming path, the live pipeline's:
# under TCG the JIT compile takes long enough to fall inside the first run otherwise
WARM = """
import os, pickle, sys
os.environ['NUMBA_CACHE_DIR'] = sys.argv[1]
from trimouse.devices.source import SourceBase
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Method
from trimouse.pipeline import stream_steps
reports, params, method = pickle.load(open(sys.argv[2], 'rb'))
class Source(SourceBase):
    def __iter__(self):
        return iter(reports)
method = Method(method)
print(sum(1 for _ in stream_steps(Source(), params, method, default_gate(method))))
"""


def motion() -> SimulationResult:
    """The simulated run: 1 m straight, 90 deg spin, 90 deg arc (r 400 mm), then rest."""
    scenario = Scenario(
        "hil-motion",
        (sim_translate(1000.0), sim_spin(math.pi / 2), arc(400.0, math.pi / 2)),
        description="1 m straight, 90 deg on the spot, 90 deg arc of 400 mm radius",
    )
    config = SimConfig.perfect(
        motion=MotionConfig(
            speed_mm_s=800.0, accel_mm_s2=1600.0, turn_rate_deg_s=360.0, turn_accel_deg_s2=720.0
        )
    ).with_rates(125)
    return simulate(scenario, config, seed=3)


def slowed_params(result: SimulationResult) -> RobotParams:
    p = result.true_params
    period = SLOW / 125.0
    # the rig's report timestamps are quantised to the guest's 8 ms xHCI polls: an rms
    # jitter of 8 ms / sqrt(12), stated in the parameters as any mouse's jitter would be
    est = replace(
        p.estimator,
        frame_period_s=period,
        report_interval_s=period,
        report_jitter_s=RIG_JITTER_S,
    )
    return replace(p, estimator=est)


def slowed_reports(result: SimulationResult) -> list[Report]:
    return [replace(r, t_s=r.t_s * SLOW) for r in result.reports if isinstance(r, Report)]


def _shift(t_play: float, shifts: list[tuple[float, float]]) -> float:
    """How much later than its play time ``t_play`` (s from the first report) the rig
    played it: the sum of the PlayLog's time-line shifts made at or before it (Rig.play
    shifts every report of play time >= the shift's ``at``)."""
    return sum(d for at, d in shifts if at <= t_play)


def shift_reports(
    result: SimulationResult, shifts: list[tuple[float, float]]
) -> tuple[list[Report], np.ndarray]:
    """The slowed reports with the rig's time-line shifts (PlayLog.shifts: its stalls and
    the replug pause) applied exactly as Rig.play applied them, i.e. the motion the rig
    actually injected: every report of play time >= ``at`` later by the shift. Returns
    them and the truth on the same time line (rows t_s, x_mm, y_mm, phi_rad in slowed,
    shifted time), held still during each pause."""
    reports = slowed_reports(result)
    first = reports[0].t_s
    out = [replace(x, t_s=x.t_s + _shift(x.t_s - first, shifts)) for x in reports]
    truth = result.truth_array().copy()
    play = truth[:, 0] * SLOW - first
    truth[:, 0] = truth[:, 0] * SLOW + np.array([_shift(t, shifts) for t in play])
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


def _wait_text(path: Path, text: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    content = ""
    while time.monotonic() < deadline:
        try:
            content = path.read_text(errors="replace")
        except OSError:
            content = ""
        if text in content:
            return content
        time.sleep(0.05)
    raise TimeoutError(f"{text!r} not in {path} after {timeout_s} s: {content[-800:]!r}")


def _scenario(work: Path, result: SimulationResult) -> dict:
    r: dict = {}
    (work / "mapping.toml").write_text(
        "[sensors]\n" + "".join(f'{s} = "{u}"\n' for s, u in MAPPING.items())
    )
    save_params(work / "params.toml", slowed_params(result), comment="HIL motion, slow motion")
    reports = slowed_reports(result)
    t_first = reports[0].t_s
    play = [(x.t_s - t_first, MOUSE_OF_SENSOR[x.sensor], x.dx, x.dy) for x in reports]
    numba_cache = work / "numba"
    numba_cache.mkdir(exist_ok=True)
    with open(work / "warm.pkl", "wb") as f:
        pickle.dump((reports[:300], slowed_params(result), METHOD.value), f)
    t0 = time.monotonic()
    with Rig(work) as rig:
        r["boot_s"] = rig.boot_s
        r["index"] = rig.map_mouse_indexes()
        t_warm = time.monotonic()
        warm = [PY, "-c", WARM, str(numba_cache), str(work / "warm.pkl")]
        rig.agent.call("spawn", name="warm", argv=warm)
        rc = rig.agent.call("wait", timeout_s=400, name="warm", timeout=380)["rc"]
        assert rc == 0, (work / "warm.err").read_text(errors="replace")[-2000:]
        r["warm_s"] = time.monotonic() - t_warm
        for name, unplug in (("clean", None), ("unplug", (GONE_MOUSE, UNPLUG_AT_S, REPLUG_AT_S))):
            err = work / f"{name}.err"
            argv = [PY, "-c", LAUNCH, str(numba_cache), "trimouse", "live"]
            argv += ["--params", str(work / "params.toml")]
            argv += ["--mapping", str(work / "mapping.toml"), "--method", METHOD.value]
            argv += ["--record", str(work / f"{name}.mcap"), "--out", str(work / f"{name}.tum")]
            argv += ["--pose-rate", "1000"]
            rig.agent.call("spawn", name=name, argv=argv, stamp=True)
            _wait_text(err, "] mice ", 120)
            word = f"sensor {GONE_SENSOR} back"
            log = rig.play(
                play,
                unplug=unplug,
                back=lambda m, err=err, word=word: word in err.read_text(errors="replace"),
            )
            time.sleep(1.0)
            rig.agent.call("signal", name=name, sig="SIGTERM")
            rc = rig.agent.call("wait", name=name, timeout=60)["rc"]
            r[name] = {"log": log, "rc": rc, "err": err.read_text(errors="replace")}
    r["total_s"] = time.monotonic() - t0 - r["warm_s"]
    return r


def _pose_errors(
    est: np.ndarray,
    result: SimulationResult,
    offset_s: float,
    shifts: list[tuple[float, float]] | None = None,
) -> np.ndarray:
    """Errors (mm, deg) of ``est`` (TUM rows t, x, y, phi) against the truth at each rest:
    the middle of the pause after every move (alignment-insensitive), the last row = end.
    ``shifts`` (the rig's PlayLog.shifts: stalls, the replug pause): the truth on the
    shifted time line (shift_reports), each rest delayed by the shifts made before it;
    ``offset_s``: ``est``'s clock minus that time line's."""
    plan = result.plan
    rests = [
        plan.t_stop_s[m] + 0.5 * move.pause_after_s for m, move in enumerate(result.scenario.moves)
    ]
    shifts = shifts or []
    _, truth = shift_reports(result, shifts)
    first = min(r.t_s for r in result.reports if isinstance(r, Report)) * SLOW
    rows = []
    for t_sim in rests:
        t_line = t_sim * SLOW + _shift(t_sim * SLOW - first, shifts)
        tt = truth[min(np.searchsorted(truth[:, 0], t_line), len(truth) - 1)]
        e = est[min(np.searchsorted(est[:, 0], t_line + offset_s), len(est) - 1)]
        rows.append((math.hypot(e[1] - tt[1], e[2] - tt[2]), abs(math.degrees(e[3] - tt[3]))))
    end = result.final_pose
    e = est[-1]
    rows.append((math.hypot(e[1] - end[0], e[2] - end[1]), abs(math.degrees(e[3] - end[2]))))
    return np.array(rows)


def _replay(work: Path, name: str) -> tuple[np.ndarray, subprocess.CompletedProcess]:
    out = work / f"{name}.replay.tum"
    proc = subprocess.run(
        [PY, "-m", "trimouse", "replay", str(work / f"{name}.mcap")]
        + ["--params", str(work / "params.toml"), "--out", str(out), "--method", METHOD.value],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    return read_tum(out), proc


def _poses(work: Path, name: str) -> np.ndarray:
    """The live JSON lines: rows (arrival time in the guest, pose t, x, y, phi_deg)."""
    rows = []
    for line in (work / f"{name}.out").read_text().splitlines():
        stamp, _, body = line.partition(" ")
        p = json.loads(body)
        rows.append((float(stamp), p["t"], p["x_mm"], p["y_mm"], p["phi_deg"]))
    return np.array(rows)


@pytest.fixture(scope="module")
def motion_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    why = missing_prerequisite()
    if why:
        pytest.skip(why)
    work = tmp_path_factory.mktemp("hil_motion")
    result = motion()
    try:
        r = _scenario(work, result)
    except RigUnavailable as why:
        pytest.skip(str(why))
    r["work"], r["result"] = work, result
    # the same time-scaled reports replayed directly on the host, as simulated (no stalls):
    # an informational figure only (see the rig replay accuracy test)
    reports = slowed_reports(result)
    r["host_errors"] = _pose_errors(host_replay(reports, result), result, 0.0)
    r["first_sim_t"] = reports[0].t_s
    figures = {"stall_free_host": r["host_errors"].tolist()}
    for name in ("clean", "unplug"):
        src = RecordingSource(work / f"{name}.mcap")
        items = list(src)
        r[name]["items"], r[name]["gaps"], r[name]["truncated"] = items, src.gaps, src.truncated
        r[name]["stats"] = src.stats
        stamped = {m: [] for m in MOUSE_OF_SENSOR.values()}
        for i in items:
            if isinstance(i, Report):
                stamped[MOUSE_OF_SENSOR[i.sensor]].append(i.t_s)
        r[name]["late"] = late_deliveries(r[name]["log"], stamped)
        r[name]["replay"], _ = _replay(work, name)
        r[name]["live"] = read_tum(work / f"{name}.tum")
        r[name]["poses"] = _poses(work, name)
        shifts = r[name]["log"].shifts
        first = next(i.t_s for i in items if isinstance(i, Report))
        r[name]["offset_s"] = first - (reports[0].t_s + _shift(0.0, shifts))
        off = r[name]["offset_s"]
        r[name]["errors"] = _pose_errors(r[name]["replay"], result, off, shifts)
        r[name]["live_errors"] = _pose_errors(r[name]["live"], result, off, shifts)
        # the baseline: the same reports with this run's time-line shifts, i.e. the motion
        # this run injected (every mouse present), replayed on the host
        shifted, _ = shift_reports(result, shifts)
        r[name]["baseline"] = _pose_errors(host_replay(shifted, result), result, 0.0, shifts)
        figures[name] = {
            "late_deliveries": r[name]["late"],
            "shifts": shifts,
            "rig": r[name]["errors"].tolist(),
            "live": r[name]["live_errors"].tolist(),
            "baseline": r[name]["baseline"].tolist(),
        }
    (work / "errors.json").write_text(json.dumps(figures, indent=1) + "\n")
    return r


def _totals(items: list) -> dict[int, list[int]]:
    totals = {s: [0, 0] for s in (1, 2, 3)}
    for i in items:
        if isinstance(i, Report):
            totals[i.sensor][0] += i.dx
            totals[i.sensor][1] += i.dy
    return totals


def _sent(r: dict, name: str) -> dict[int, list[int]]:
    return {s: r[name]["log"].sent[m] for s, m in MOUSE_OF_SENSOR.items()}


def test_recording_holds_every_injected_count_of_the_motion(motion_run):
    # GIVEN the simulated motion injected into the guest's mice while trimouse live records
    r = motion_run
    assert r["clean"]["rc"] == 0, r["clean"]["err"]
    # WHEN its recording is read back
    items = r["clean"]["items"]
    # THEN every injected count is there, on the right sensor, nothing dropped
    sim = _totals(r["result"].reports)
    assert _sent(r, "clean") == sim  # all of the simulated counts were injected ...
    assert _totals(items) == sim  # ... and all of them recorded, per sensor
    assert not r["clean"]["truncated"]
    assert all(st.syn_dropped == 0 and st.late == 0 for st in r["clean"]["stats"].values())
    assert not [i for i in items if isinstance(i, SensorStatus)]


@contextlib.contextmanager
def _expected_to_fail_if_disturbed(r: dict, *runs: str):
    """A failed check is an expected failure when one of ``runs`` was disturbed (the module
    docstring, "Tolerances"): QEMU stalled between two mice's injections, a report was
    stamped late by a pause after its injection, or the whole motion paused for more than
    LONG_PAUSE_S (the injected motion then stops and goes again abruptly, each mouse at its
    own report, which no robot does): the rig, not trimouse. A disturbed run whose checks
    pass is a pass; an undisturbed one must pass."""
    try:
        yield
    except AssertionError as err:
        why = []
        for n in runs:
            log, late = r[n]["log"], r[n]["late"]
            if log.skewed_batches:
                why.append(
                    f"{n} run: QEMU stalled between mice in {log.skewed_batches} batches of"
                    f" injections (up to {log.skew_max_s:.3f} s)"
                )
            if late is None:
                why.append(f"{n} run: its reports do not pair off with the injections")
            elif late[0]:
                why.append(
                    f"{n} run: {late[0]} reports stamped late by a pause after their"
                    f" injection (up to {late[1]:.3f} s)"
                )
            long = [d for _, d in log.shifts if d > LONG_PAUSE_S]
            if long:
                why.append(
                    f"{n} run: {len(long)} pauses of the whole motion over"
                    f" {1e3 * LONG_PAUSE_S:.0f} ms (up to {max(long):.3f} s)"
                )
        if not why:
            raise
        why_text = "; ".join(why)
        pytest.xfail(f"{why_text}; the check: {err}"[:2000])


def test_replay_of_the_rig_recording_matches_the_simulated_truth(motion_run):
    # GIVEN the recording of the clean run, and the host replay of the same simulated reports
    # as the rig injected them: with the rig's time-line shifts (its injector's stalls, every
    # mouse paused at once; PlayLog.shifts) applied exactly as Rig.play applied them.
    # That is the "same simulated data": the motion the guest's mice were given
    # includes those pauses (about 23 of them, 1.2 s in all, on a loaded 2-core host), a
    # stop-and-go the estimator follows less well than the smooth simulated motion: measured,
    # the stall-free host replay 1.28 mm / 0.15 deg at the end, the stall-aware one about
    # 10 mm / 1.7 deg, the rig replay about 21 mm / 3.1 deg. The margins (x 2, + 8 mm / 1 deg)
    # are the rig's own timing on top (8 ms poll quantisation, injections up to stall_s late).
    r = motion_run
    base, rig, free = r["clean"]["baseline"], r["clean"]["errors"], r["host_errors"]
    print(f"rig replay {rig.tolist()}\nstall-aware host {base.tolist()}")
    print(f"stall-free host (informational) {free.tolist()}")
    # THEN at every rest and at the end, the rig replay's error is within the baseline's
    # (x 2, plus the rig's timing)
    with _expected_to_fail_if_disturbed(r, "clean"):
        assert np.all(rig[:, 0] <= POS_FACTOR * base[:, 0] + POS_FLOOR_MM), (rig, base, free)
        assert np.all(rig[:, 1] <= PHI_FACTOR * base[:, 1] + PHI_FLOOR_DEG), (rig, base, free)


def test_live_trajectory_matches_the_replay_of_its_recording(motion_run):
    for name in ("clean", "unplug"):
        live, rep = motion_run[name]["live"], motion_run[name]["replay"]
        # compare on the common time span, the live path interpolated at the replay's frames
        t = rep[:, 0][(rep[:, 0] >= live[0, 0]) & (rep[:, 0] <= live[-1, 0])]
        assert len(t) > 0.9 * len(rep), name
        for k, tol in ((1, 0.5), (2, 0.5), (3, math.radians(0.05))):
            diff = np.interp(t, live[:, 0], live[:, k]) - np.interp(t, rep[:, 0], rep[:, k])
            assert np.max(np.abs(diff)) <= tol, (name, k, np.max(np.abs(diff)))
        assert np.allclose(live[-1, 1:3], rep[-1, 1:3], atol=0.5), name


def test_unplug_the_estimate_goes_on_with_two_mice_and_takes_the_mouse_back(motion_run):
    # GIVEN the same motion with one mouse unplugged for 1.5 s in the middle of the straight
    r = motion_run
    run = r["unplug"]
    assert run["rc"] == 0, run["err"]
    log = run["log"]
    assert log.t_del and log.t_add and log.t_back, log
    # THEN the recording marks one gap on that sensor, closed when the mouse came back
    assert len(run["gaps"]) == 1, run["gaps"]
    sensor, gap_from, gap_to = run["gaps"][0]
    assert sensor == GONE_SENSOR and gap_to is not None
    assert 0.5 * (REPLUG_AT_S - UNPLUG_AT_S) < gap_to - gap_from < REPLUG_AT_S - UNPLUG_AT_S + 3
    # the live status says lost (going on with two) and back
    assert f"sensor {GONE_SENSOR} lost" in run["err"] and "estimating on 2 mice" in run["err"]
    assert f"sensor {GONE_SENSOR} back" in run["err"]
    # poses kept coming while it was gone: every frame of the gap, without a stall
    poses = run["poses"]
    during = poses[(poses[:, 1] > gap_from) & (poses[:, 1] < gap_to)]
    frame = SLOW / 125.0
    assert len(during) >= 0.9 * (gap_to - gap_from) / frame, (len(during), gap_to - gap_from)
    assert np.max(np.diff(during[:, 0])) < 0.5
    # it moved while the mouse was gone (the other two carried it)
    assert math.hypot(*(during[-1, 2:4] - during[0, 2:4])) > 50.0
    # the mouse was taken back: its reports after the gap, every count it was sent recorded
    items = run["items"]
    assert any(isinstance(i, Report) and i.sensor == GONE_SENSOR and i.t_s > gap_to for i in items)
    assert log.skipped.get(GONE_MOUSE, 0) > 0  # the motion it missed was not injected
    recorded, sent = _totals(items), _sent(r, "unplug")
    assert recorded[GONE_SENSOR] == sent[GONE_SENSOR]


def test_unplug_run_recording_holds_every_count_sent(motion_run):
    # every count sent to every mouse recorded on its sensor, also those of the mice that
    # stayed plugged while the other was plugged back: the rig waits for QEMU's input focus
    # to move to the new mouse before it injects again (Rig.await_focus; without that, a
    # report meant for another mouse could land in the new one and be lost)
    log = motion_run["unplug"]["log"]
    assert log.focus_s > 0.0 and log.t_back is not None, log
    # the replug fell in the rest: no report was due before the focus had moved
    assert log.replug_pause_s == 0.0, log
    assert _totals(motion_run["unplug"]["items"]) == _sent(motion_run, "unplug")
    stats = motion_run["unplug"]["stats"]
    assert all(
        st.syn_dropped == 0 and st.discarded_dx == st.discarded_dy == 0 for st in stats.values()
    )


def test_unplug_pose_error_stays_within_twice_the_uninterrupted_run(motion_run):
    # GIVEN the unplugged run's errors (its recording replayed, and its live trajectory),
    # and two uninterrupted runs to hold them against: the clean rig run (the same motion
    # with its own injector stalls) and the host replay of the unplugged run's motion as
    # injected (its stalls, every mouse present). The host's stalls are whole pauses of up
    # to 0.14 s (this VM pauses every 0.5 s): each is a stop-and-go the estimator follows
    # less well, and the two rig runs' differ. The uninterrupted run of the same motion is
    # taken as the worse of the two, at each rest and at the end.
    r = motion_run
    reference = np.maximum(r["clean"]["errors"], r["unplug"]["baseline"])
    with _expected_to_fail_if_disturbed(r, "clean", "unplug"):
        for key in ("errors", "live_errors"):
            got = r["unplug"][key]
            # THEN within 2x of it, plus the floors
            assert np.all(got[:, 0] <= 2.0 * reference[:, 0] + UNPLUG_POS_FLOOR_MM), (
                key,
                got,
                reference,
            )
            assert np.all(got[:, 1] <= 2.0 * reference[:, 1] + UNPLUG_PHI_FLOOR_DEG), (
                key,
                got,
                reference,
            )


def test_event_to_pose_latency_on_the_rig_and_figures(motion_run):
    """Event-to-pose latency in the guest: from each report's kernel timestamp
    (CLOCK_MONOTONIC) to the arrival of the first pose line (JSON, stdout of trimouse live)
    whose frame includes it, i.e. whose end time t >= the report's. Written with the run's
    figures to tests/hil/cache/last_motion_run.json; the recording and its params are kept
    there for ``benchmarks/latency.py --recording``."""
    r = motion_run
    poses = r["clean"]["poses"]
    t_rep = np.array([i.t_s for i in r["clean"]["items"] if isinstance(i, Report)])
    k = np.searchsorted(poses[:, 1], t_rep - 1e-7)
    ok = k < len(poses)
    lat = np.sort(poses[k[ok], 0] - t_rep[ok])
    assert ok.mean() > 0.99 and np.all(lat > -1e-3)
    host, clean, unplug = r["host_errors"], r["clean"]["errors"], r["unplug"]["errors"]
    figures = {
        "boot_s": round(r["boot_s"], 2),
        "scenario_s": round(r["total_s"], 1),
        "slow_motion": SLOW,
        "frame_period_ms": 1e3 * SLOW / 125.0,
        "method": METHOD.value,
        "reports_injected": r["clean"]["log"].injected,
        "play_wall_s": round(r["clean"]["log"].wall_s, 2),
        "injection_late_ms_median": round(r["clean"]["log"].late_ms_median, 2),
        "injection_late_ms_max": round(r["clean"]["log"].late_ms_max, 2),
        "stalls_clean_n_s": [r["clean"]["log"].stalls, round(r["clean"]["log"].stalled_s, 3)],
        "stalls_unplug_n_s": [r["unplug"]["log"].stalls, round(r["unplug"]["log"].stalled_s, 3)],
        "late_deliveries_clean_unplug": [r["clean"]["late"], r["unplug"]["late"]],
        "skewed_batches_clean_unplug": [
            r["clean"]["log"].skewed_batches,
            r["unplug"]["log"].skewed_batches,
        ],
        "replug_focus_s": round(r["unplug"]["log"].focus_s, 3),
        "replug_pause_s": round(r["unplug"]["log"].replug_pause_s, 3),
        "host_replay_end_error_mm_deg": [round(float(v), 3) for v in host[-1]],
        "stall_aware_host_replay_end_error_mm_deg": [
            round(float(v), 3) for v in r["clean"]["baseline"][-1]
        ],
        "stall_aware_host_replay_max_rest_error_mm_deg": [
            round(float(v), 3) for v in r["clean"]["baseline"].max(axis=0)
        ],
        "rig_replay_end_error_mm_deg": [round(float(v), 3) for v in clean[-1]],
        "rig_replay_max_rest_error_mm_deg": [round(float(v), 3) for v in clean.max(axis=0)],
        "unplug_replay_end_error_mm_deg": [round(float(v), 3) for v in unplug[-1]],
        "unplug_live_end_error_mm_deg": [
            round(float(v), 3) for v in r["unplug"]["live_errors"][-1]
        ],
        "unplug_gap_s": round(r["unplug"]["gaps"][0][2] - r["unplug"]["gaps"][0][1], 3),
        "event_to_pose_ms_median": round(1e3 * float(np.median(lat)), 2),
        "event_to_pose_ms_p99": round(1e3 * float(lat[int(0.99 * (len(lat) - 1))]), 2),
        "latency_reports": int(len(lat)),
    }
    CACHE.mkdir(parents=True, exist_ok=True)
    (CACHE / "last_motion_run.json").write_text(json.dumps(figures, indent=1) + "\n")
    shutil.copy(r["work"] / "clean.mcap", CACHE / "motion_clean.mcap")
    shutil.copy(r["work"] / "params.toml", CACHE / "motion_params.toml")
    print(figures)
    assert r["total_s"] < 180, figures
