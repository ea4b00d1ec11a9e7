"""Hardware in the loop: ``trimouse record`` in a QEMU guest on a real Linux input stack,
with injected motion, an unplug and replug, SIGTERM, an exception in the reader's loop and
SIGKILL. The recorder's guest boot (``rig_run``, tests/hil/recorder_scenario.py) ran every
action; each test checks one outcome of it. Skipped with the reason when QEMU or the kernel
cache is missing (``tests/hil/setup.sh`` installs them).
"""

from __future__ import annotations

import json

import pytest
from hil.guest_files import SENSOR_OF_MOUSE
from hil.prerequisites import HIL_DIR
from hil.recorder_scenario import UNPLUGGED
from trimouse.devices.recording import RawBatch, RecordingReader, RecordingSource
from trimouse.estimator.records import Report, SensorStatus

pytestmark = pytest.mark.hil


def test_recording_holds_every_injected_count_on_the_right_sensor(rig_run):
    # GIVEN a recording of random counts injected into each mouse (mapped by uniq, not port),
    # with one mouse unplugged and replugged in the middle
    r, work = rig_run
    # WHEN it is read back
    totals = {s: [0, 0] for s in (1, 2, 3)}
    status = []
    source = RecordingSource(work / "rec.mcap")
    last = float("-inf")
    for item in source:
        assert item.t_s >= last
        last = item.t_s
        if isinstance(item, Report):
            totals[item.sensor][0] += item.dx
            totals[item.sensor][1] += item.dy
        else:
            status.append(item)
    # THEN every count is there, on its sensor, and nothing was dropped
    assert totals == r["sent"]
    assert not source.truncated
    assert all(st.syn_dropped == 0 and st.late == 0 for st in source.stats.values())
    assert not [s for s in status if isinstance(s, SensorStatus) and s.dropped]


def test_unplug_marks_a_gap_and_the_mouse_is_taken_back(rig_run):
    r, work = rig_run
    source = RecordingSource(work / "rec.mcap")
    items = [i for i in source if isinstance(i, SensorStatus)]
    sensor = SENSOR_OF_MOUSE[UNPLUGGED]
    # THEN the unplugged sensor has one disconnect, then one reconnect, and nothing else does
    assert [(i.sensor, i.connected) for i in items] == [(sensor, False), (sensor, True)]
    assert "ENODEV" in items[0].reason or "EIO" in items[0].reason
    assert len(source.gaps) == 1 and source.gaps[0][0] == sensor
    gap_from, gap_to = source.gaps[0][1], source.gaps[0][2]
    assert gap_to is not None and 0.0 < gap_to - gap_from < 10.0
    assert "LOST" in r["rec_err"] and "back" in r["rec_err"]


def test_sigterm_leaves_no_mouse_grabbed(rig_run):
    r, _ = rig_run
    assert r["rec_rc"] == 0, r["rec_err"]
    assert r["grab_after_sigterm"] and set(r["grab_after_sigterm"].values()) == {"ok"}


def test_exception_in_the_loop_leaves_no_mouse_grabbed(rig_run):
    r, _ = rig_run
    assert r["crash_rc"] == 1 and "RuntimeError: estimator failed" in r["crash_err"]
    assert set(r["grab_after_exception"].values()) == {"ok"}


def test_kill_9_recording_reads_back_to_within_0_2_s(rig_run):
    # GIVEN a recorder killed with SIGKILL while one mouse streams reports
    r, work = rig_run
    assert r["rec9_rc"] == -9
    # WHEN the footer-less file is read
    source = RecordingSource(work / "rec9.mcap")
    reports = [i for i in source if isinstance(i, Report)]
    # THEN it reads without error up to within 0.2 s of the kill: of the reports there were
    # (when the machine paused just before the kill, there were none for that long; the
    # injections' 5 ms period and the 8 ms polls are within the 0.02 s allowed for)
    assert source.truncated
    assert reports, "no reports in the killed recording"
    quiet = max(0.0, r["quiet_before_kill_s"] - 0.02)
    assert r["t_kill"] - reports[-1].t_s < 0.2 + quiet, (r["t_kill"] - reports[-1].t_s, quiet)
    assert set(r["grab_after_kill"].values()) == {"ok"}


def _event_to_read_latencies(recording) -> list[float]:
    """Per raw batch, from its first event's kernel timestamp to the reader's read (s)."""
    lat = []
    for entry in RecordingReader(recording):
        if isinstance(entry, RawBatch):
            sec, usec = next(entry.iter_events())[:2]
            lat.append(entry.read_ns / 1e9 - (sec + usec * 1e-6))
    return sorted(lat)


def test_rig_time_budget_and_measured_figures(rig_run):
    """Not a timing assertion beyond the budget: writes the rig's figures for the notes
    (tests/hil/cache/last_run.json): boot time, recorder CPU per report on the rig (TCG:
    emulated, so an upper bound), and the kernel-event-to-read latency in the guest."""
    r, work = rig_run
    lat = _event_to_read_latencies(work / "rec.mcap")
    t0, t1 = r["rec_cpu"]["t0"], r["rec_cpu"]["t1"]
    n = sum(
        1 for i in RecordingSource(work / "rec.mcap") if isinstance(i, Report) and t0 <= i.t_s <= t1
    )
    figures = {
        "boot_s": round(r["boot_s"], 2),
        "scenario_s": round(r["total_s"], 1),
        "recorder_cpu_s": round(r["rec_cpu"]["cpu_s"], 3),
        "recorder_wall_s": round(r["rec_cpu"]["wall_s"], 3),
        "reports_in_window": n,
        "recorder_cpu_us_per_report": round(1e6 * r["rec_cpu"]["cpu_s"] / max(n, 1), 1),
        "event_to_read_ms_median": round(1e3 * lat[len(lat) // 2], 3),
        "event_to_read_ms_p99": round(1e3 * lat[int(len(lat) * 0.99)], 3),
        "reads": len(lat),
    }
    out = HIL_DIR / "cache" / "last_run.json"
    out.write_text(json.dumps(figures, indent=1) + "\n")
    print(figures)
    assert r["total_s"] < 240, r
