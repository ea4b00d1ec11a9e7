"""The framer on mixed-rate mice: every count kept, frames true to the motion.

The reports here come from a small generator written for this test (independent of the
simulator): each mouse polls on its own clock (rate, phase, jitter), accumulates its
motion with the sub-count remainder kept, and sends nothing when it has nothing.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from trimouse.devices.framer import Framer
from trimouse.estimator.records import Report, SensorStatus, Watermark

RATES_HZ = (125.0, 500.0, 1000.0)


def travel_counts(t: np.ndarray, sensor_index: int) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative true motion of each mouse in counts: smooth speed changes, a stop."""
    speed = 2000.0 * (1 + sensor_index)  # counts/s at full speed
    ramp = np.clip(t / 0.5, 0.0, 1.0) * np.clip((4.0 - t) / 0.5, 0.0, 1.0)  # stop after 4 s
    # integral of speed*ramp*(cos, sin) of a slowly turning direction, by fine cumulative sum
    direction = 0.3 * t + sensor_index
    return speed * ramp * np.cos(direction), speed * ramp * np.sin(direction)


def make_reports(duration_s: float, seed: int, rates=RATES_HZ, jitter_s: float = 50e-6):
    rng = np.random.default_rng(seed)
    fine_dt = 1e-5
    t = np.arange(0.0, duration_s, fine_dt)
    reports = []
    cumulative = []
    for i, rate in enumerate(rates):
        vx, vy = travel_counts(t, i)
        cx = np.concatenate([[0.0], np.cumsum(vx[:-1] * fine_dt)])
        cy = np.concatenate([[0.0], np.cumsum(vy[:-1] * fine_dt)])
        cumulative.append((t, cx, cy))
        period = 1.0 / rate
        phase = rng.uniform(0, period)
        polls = np.arange(phase, duration_s - 1e-3, period)
        polls = np.clip(polls + rng.normal(0, jitter_s, len(polls)), 0, duration_s - 1e-3)
        polls.sort()
        sent_x = sent_y = 0
        for tp in polls:
            x = np.interp(tp, t, cx)
            y = np.interp(tp, t, cy)
            dx = math.trunc(x - sent_x)  # remainder kept for the next poll
            dy = math.trunc(y - sent_y)
            if dx or dy:
                reports.append(Report(float(tp), i + 1, dx, dy))
                sent_x += dx
                sent_y += dy
    reports.sort(key=lambda r: r.t_s)
    return reports, cumulative


def test_mixed_rate_mice_keep_every_count_and_frames_follow_the_motion():
    # GIVEN 125 Hz, 500 Hz and 1 kHz mice with 50 us jitter, moving and then stopping
    reports, cumulative = make_reports(5.0, seed=11)
    framer = Framer(frame_period_s=0.008)
    # WHEN they are framed at 8 ms
    frames = list(framer.frames(reports))
    counts = np.array([f.counts for f in frames])
    # THEN no count is lost or made up
    for i in range(3):
        sent = [
            sum(r.dx for r in reports if r.sensor == i + 1),
            sum(r.dy for r in reports if r.sensor == i + 1),
        ]
        assert np.allclose(counts[:, i, :].sum(axis=0), sent, rtol=0, atol=1e-9)
        assert framer.count_totals[i] == sent
    # AND each frame's counts agree with the true motion over the frame within the stated
    # tolerance: one count of quantisation, plus 5 % of one report interval's motion (the
    # position of the motion inside a poll window is unknown); measured: at most 0.99
    # counts for every mouse, against bounds of 1.8 / 1.4 / 1.3 counts
    for i, rate in enumerate(RATES_HZ):
        t, cx, cy = cumulative[i]
        starts = np.array([f.t_start_s for f in frames])
        ends = np.array([f.t_end_s for f in frames])
        true_x = np.interp(ends, t, cx) - np.interp(starts, t, cx)
        true_y = np.interp(ends, t, cy) - np.interp(starts, t, cy)
        per_interval = 2000.0 * (1 + i) / rate  # counts per report interval at full speed
        tolerance = 1.0 + 0.05 * per_interval
        err = np.hypot(counts[:, i, 0] - true_x, counts[:, i, 1] - true_y)
        steady = (starts > 0.6) & (ends < 3.4)
        assert err[steady].max() <= tolerance, (i, err[steady].max(), tolerance)
    # AND the report intervals were measured per mouse
    assert np.allclose(framer.report_intervals_s, [1 / r for r in RATES_HZ], rtol=0.1)


def test_slow_mouse_is_spread_over_fast_frames_not_stop_then_jump():
    # GIVEN a 125 Hz mouse moving steadily (8 counts per report) and 1 ms frames
    reports = [Report(0.008 * k, 1, 8, 0) for k in range(1, 200)]
    frames = list(Framer(frame_period_s=0.001, report_interval_s=[None] * 3).frames(reports))
    steady = [f.counts[0, 0] for f in frames if 0.1 < f.t_start_s < 1.5]
    # THEN every 1 ms frame reads about one count, not seven zeros and an eight
    assert np.allclose(steady, 1.0, atol=1e-9)


def test_silence_is_zero_motion_only_poll_by_poll():
    # GIVEN a 1 kHz mouse that moves, stays silent for 0.5 s, then sends one report
    reports = [Report(0.001 * k, 2, 3, 0) for k in range(1, 101)]
    reports.append(Report(0.6, 2, 5, 0))
    frames = list(Framer(frame_period_s=0.004).frames(reports))
    # THEN the late report is put in its own poll window (the last 1 ms), not spread over
    # the silent half second
    late = [f for f in frames if f.counts[1, 0] and f.t_start_s > 0.11]
    assert len(late) == 1 and late[0].t_start_s < 0.6 <= late[0].t_end_s + 1e-12
    assert math.isclose(late[0].counts[1, 0], 5.0)


def test_disconnected_sensor_is_marked_absent_and_frames_keep_coming():
    reports = [Report(0.001 * k, s, 1, 1) for k in range(1, 400) for s in (1, 2, 3)]
    items = sorted(reports, key=lambda r: r.t_s)
    items = [r for r in items if not (r.sensor == 3 and 0.1 < r.t_s < 0.3)]
    items.append(SensorStatus(0.1, 3, connected=False, reason="ENODEV"))
    items.append(SensorStatus(0.3, 3, connected=True))
    items.sort(key=lambda r: r.t_s)
    frames = list(Framer(frame_period_s=0.004).frames(items))
    gone = [f for f in frames if 0.11 < f.t_start_s < 0.29]
    assert gone and all(not f.present[2] and f.present[0] and f.present[1] for f in gone)
    back = [f for f in frames if f.t_start_s > 0.32]
    assert back and all(f.present.all() for f in back)
    times = np.array([f.t_start_s for f in frames])
    assert np.allclose(np.diff(times), 0.004)  # contiguous: no frame skipped while absent


def _unplugged_in_motion_then_rest(news_s: float = 0.384) -> list:
    """Three 125 Hz mice moving until 0.5 s, then a rest; mouse 3 unplugged at 0.3 s (its
    last report 0.299 s; the ENODEV at ``news_s``: 85 ms later by default, as measured on
    the rig) and plugged back at 1.2 s, in the rest: nothing comes between 0.5 s and then."""
    items = [Report(0.008 * k + 0.001 * s, s, 5, 0) for k in range(1, 63) for s in (1, 2, 3)]
    items = [r for r in items if not (r.sensor == 3 and r.t_s > 0.3)]
    items.append(SensorStatus(news_s, 3, connected=False, reason="ENODEV"))
    items.append(SensorStatus(1.2, 3, connected=True))
    return sorted(items, key=lambda r: r.t_s)


@pytest.mark.parametrize("news_s", [0.31, 0.384])
def test_a_lost_mouse_is_absent_from_its_last_report_on(news_s: float):
    # GIVEN mouse 3's last report at 0.299 s and the news of its loss at news_s
    framer = Framer(0.008, (0.008,) * 3)
    before_news, after_news = [], []
    for item in _unplugged_in_motion_then_rest(news_s):
        out = list(framer.push(item))
        (after_news if item.t_s >= news_s else before_news).extend(out)
    after_news += list(framer.flush(1.3, final=True))
    # THEN every frame still open at the news lacks it from its last report on: the silence
    # before the ENODEV is no stopped mouse (the others moved), and the frame of its last
    # report, whose end it did not see, is incomplete. Frames out before the news (older
    # than the framer's lag, 1.5 polls + a frame) stay as they were: there the gate sees
    # a silent mouse.
    lost = [f for f in after_news if f.t_end_s > 0.299 and f.t_start_s < 1.2]
    assert all(not f.present[2] and f.present[0] and f.present[1] for f in lost)
    first_open = max(before_news[-1].t_end_s, 0.296)  # 0.296: the last report's frame
    assert math.isclose(lost[0].t_start_s, first_open)
    seen = [f for f in before_news + after_news if f.t_end_s <= max(0.299, first_open)]
    assert seen and all(f.present.all() for f in seen)
    assert all(f.present.all() for f in after_news if f.t_start_s >= 1.2)


def test_presence_follows_the_frames_time_however_late_they_are_emitted():
    # GIVEN the same stream framed twice: as a replay does (the rest's frames come out only
    # when the reconnection arrives) and as the live pipeline does (its reader's
    # watermarks, every 10 ms, emit them as time passes)
    items = _unplugged_in_motion_then_rest()
    live = []
    for item in items:
        if live:
            t = live[-1].t_s + 0.01
            while t < item.t_s:
                live.append(Watermark(t))
                t += 0.01
        live.append(item)
    replayed = list(Framer(0.008, (0.008,) * 3).frames(items))
    timed = list(Framer(0.008, (0.008,) * 3).frames(live))
    # THEN the frames are the same, the rest before the reconnection without mouse 3 in both
    assert [f.t_end_s for f in replayed] == [f.t_end_s for f in timed]
    for a, b in zip(replayed, timed, strict=True):
        assert np.array_equal(a.present, b.present) and np.array_equal(a.counts, b.counts)
    rest = [f for f in replayed if 0.6 < f.t_start_s and f.t_end_s < 1.2]
    assert rest and all(not f.present[2] for f in rest)


def test_dropped_reports_mark_the_window_absent():
    items = [Report(0.001 * k, 1, 2, 0) for k in range(1, 100)]
    items.insert(50, SensorStatus(0.0505, 1, connected=True, dropped=3, reason="SYN_DROPPED"))
    framer = Framer(frame_period_s=0.004)
    frames = list(framer.frames(items))
    assert framer.dropped == [3, 0, 0]
    marked = [f for f in frames if not f.present[0]]
    assert len(marked) == 1 and marked[0].t_start_s < 0.0505 <= marked[0].t_end_s
