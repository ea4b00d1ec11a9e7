"""Native recordings (MCAP): round trip, replay = live, crash safety, conversion.

Everything runs on real files; the kill -9 test kills a real recording process.
"""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
import tracemalloc
from pathlib import Path

import pytest
from conftest import run_trimouse
from trimouse.devices.evdev_accumulator import (
    EV_REL,
    EV_SYN,
    REL_X,
    REL_Y,
    SYN_DROPPED,
    SYN_REPORT,
    EventAccumulator,
    TimeMerger,
)
from trimouse.devices.evdev_discovery import DeviceInfo
from trimouse.devices.recording import (
    RECORDED_EVENT,
    RecordingReader,
    RecordingSource,
    RecordingWriter,
    is_recording,
)
from trimouse.devices.reports_csv import ReportsCsvSource
from trimouse.estimator.errors import InputError
from trimouse.estimator.records import Report, SensorStatus

MAPPING = {1: "M3", 2: "M1", 3: "usb-0000:00:14.0-2/input0"}


def info(sensor: int) -> DeviceInfo:
    return DeviceInfo(
        node=f"/dev/input/event{sensor}",
        event=f"event{sensor}",
        name="Mouse",
        phys=f"usb-0000:00:14.0-{sensor}/input0",
        uniq=MAPPING[sensor],
        vendor="0627",
        product="0001",
        bustype="0003",
        topology="x",
        is_mouse=True,
    )


def ev(t: float, typ: int, code: int, value: int) -> bytes:
    sec = int(t)
    return RECORDED_EVENT.pack(sec, round((t - sec) * 1e6), typ, code, value)


def rep(t: float, dx: int, dy: int) -> bytes:
    return ev(t, EV_REL, REL_X, dx) + ev(t, EV_REL, REL_Y, dy) + ev(t, EV_SYN, SYN_REPORT, 0)


def scripted_session(path: Path, rounds: int = 400, **writer_kw) -> list:
    """Drive a RecordingWriter the way EvdevReader's loop does (same calls, same order) and
    return what that loop would have yielded (same accumulator and merger code)."""
    w = RecordingWriter(path, **writer_kw)
    w.start(MAPPING, reorder_s=0.002)
    t0 = 1000.0
    for s in MAPPING:
        w.device_attached(s, info(s), t0, t0, True)
    accs = {s: EventAccumulator(s) for s in MAPPING}
    merger = TimeMerger()
    live: list = []
    gone = False
    for k in range(rounds):
        watermark = t0 + k * 0.004 + 0.0001 * (k % 7)
        got: list = []
        for s in MAPPING:
            if s == 2 and gone:
                continue
            # each mouse: one report per round at its own phase, read after the watermark
            t = watermark + 0.0005 * s + 0.0013
            data = rep(t, (k * s) % 11 - 5, (k + s) % 7 - 3)
            if s == 3 and k == 50:  # an overflow in the middle of a report
                data = (
                    ev(t, EV_REL, REL_X, 9)
                    + ev(t, EV_SYN, SYN_DROPPED, 0)
                    + ev(t, EV_SYN, SYN_REPORT, 0)
                )
            w.events(s, data, int((watermark + 0.003) * 1e9), watermark)
            accs[s].feed(data, got)
        if got:
            merger.push(got)
        if k == 100:  # unplug sensor 2
            gone = True
            accs[2].reset()
            item = SensorStatus(watermark + 0.0031, 2, False, 0, "ENODEV on /dev/input/event2")
            merger.push([item])
            w.status(item, watermark, "detached", info(2))
        if k == 200:  # replug
            gone = False
            accs[2].reset()
            w.device_attached(2, info(2), watermark + 0.0032, watermark, False)
            item = SensorStatus(watermark + 0.0032, 2, True, 0, "re-attached /dev/input/event2")
            merger.push([item])
            w.status(item, watermark, "reattached", info(2))
        w.tick(time.monotonic())
        live += merger.release(watermark)
    live += merger.flush()
    w.finish()
    return live


def test_replay_yields_exactly_what_the_live_loop_yielded(tmp_path: Path):
    # GIVEN a recording made through the reader's tap calls, with an unplug and a SYN_DROPPED
    path = tmp_path / "run.mcap"
    live = scripted_session(path)
    # WHEN it is replayed
    source = RecordingSource(path)
    replay = list(source)
    # THEN the items are the same, in the same order, with the gap and the drop
    assert replay == live
    assert not source.truncated
    assert source.mapping == MAPPING
    assert len(source.gaps) == 1
    sensor, gap_from, gap_to = source.gaps[0]
    assert sensor == 2 and gap_to is not None and gap_to - gap_from == pytest.approx(0.4, abs=0.01)
    drops = [i for i in replay if isinstance(i, SensorStatus) and i.dropped]
    assert [(d.sensor, d.dropped) for d in drops] == [(3, 1)]
    assert source.stats[3].discarded_dx == 9
    assert all(a.t_s <= b.t_s for a, b in zip(replay, replay[1:], strict=False))


def test_raw_events_are_kept_with_device_metadata(tmp_path: Path):
    path = tmp_path / "run.mcap"
    scripted_session(path, rounds=20)
    reader = RecordingReader(path)
    entries = list(reader)
    assert reader.metadata["clock"] == "CLOCK_MONOTONIC" and reader.metadata["clock_id"] == "1"
    batches = [e for e in entries if hasattr(e, "events")]
    assert len(batches) == 60
    first = list(batches[0].iter_events())
    assert [(e[2], e[3]) for e in first] == [(EV_REL, REL_X), (EV_REL, REL_Y), (EV_SYN, SYN_REPORT)]
    attached = [e.body for e in entries if hasattr(e, "body") and e.body["kind"] == "attached"]
    assert {a["sensor"] for a in attached} == {1, 2, 3}
    assert attached[0]["device"]["uniq"] == MAPPING[attached[0]["sensor"]]
    stats = [e.body for e in entries if hasattr(e, "body") and e.body["kind"] == "stats"]
    assert stats == []  # the scripted session passes no stats to finish()


def test_a_file_cut_anywhere_reads_back_a_prefix(tmp_path: Path):
    # GIVEN a recording flushed in many small chunks
    full = tmp_path / "full.mcap"
    live = scripted_session(full, rounds=300, chunk_size=2048)
    data = full.read_bytes()
    reports = [i for i in live if isinstance(i, Report)]
    cut = tmp_path / "cut.mcap"
    previous = 0
    # WHEN it is cut at many points (a kill or a power cut at any byte)
    for size in list(range(8, len(data), max(1, len(data) // 97))) + [len(data) - 1]:
        cut.write_bytes(data[:size])
        source = RecordingSource(cut)
        got = [i for i in source if isinstance(i, Report)]
        # THEN it reads without error, as a prefix of the full run, growing with the size
        assert source.truncated or got == reports  # (a cut in the trailing magic loses nothing)
        assert got == reports[: len(got)]
        assert len(got) >= previous
        previous = len(got)
    assert previous > 0.9 * len(reports)


def test_a_zero_filled_tail_reads_as_truncated(tmp_path: Path):
    path = tmp_path / "z.mcap"
    scripted_session(path, rounds=50)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] + b"\0" * 4096)
    source = RecordingSource(path)
    list(source)
    assert source.truncated


def test_kill_9_of_a_writer_loses_at_most_0_2_s(tmp_path: Path):
    # GIVEN a real process recording a mouse that reports every 2 ms (kernel-like times)
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import struct, sys, time
        from trimouse.devices.recording import RecordingWriter, RECORDED_EVENT
        w = RecordingWriter({str(path)!r})
        w.start({{1: "M1"}})
        print("ready", flush=True)
        while True:
            t = time.monotonic()
            sec = int(t); usec = int((t - sec) * 1e6)
            data = RECORDED_EVENT.pack(sec, usec, 2, 0, 1) + RECORDED_EVENT.pack(sec, usec, 0, 0, 0)
            w.events(1, data, time.monotonic_ns(), t - 0.002)
            w.tick(time.monotonic())
            time.sleep(0.002)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    time.sleep(1.0)
    # WHEN it is killed with SIGKILL
    t_kill = time.monotonic()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    # THEN the file reads back to within 0.2 s of the kill
    source = RecordingSource(path)
    reports = [i for i in source if isinstance(i, Report)]
    assert source.truncated
    assert len(reports) > 100
    assert t_kill - reports[-1].t_s < 0.2


def test_convert_writes_reports_csv_that_reads_back(tmp_path: Path):
    path = tmp_path / "run.mcap"
    live = scripted_session(path, rounds=120)
    out = tmp_path / "reports.csv"
    done = run_trimouse("convert", path, "--out", out)
    assert done.returncode == 0, done.stderr
    text = out.read_text()
    assert "t,sensor,dx,dy" in text and "sensor=2 connected=0" in text
    back = list(ReportsCsvSource(out))
    assert [i for i in back if isinstance(i, Report)] == [i for i in live if isinstance(i, Report)]
    assert [(i.sensor, i.connected) for i in back if isinstance(i, SensorStatus)] == [
        (i.sensor, i.connected) for i in live if isinstance(i, SensorStatus)
    ]


def test_convert_refuses_a_file_that_is_not_a_recording(tmp_path: Path):
    bad = tmp_path / "reports.csv"
    bad.write_text("t,sensor,dx,dy\n")
    done = run_trimouse("convert", bad, "--out", tmp_path / "o.csv")
    assert done.returncode == 2
    assert "not a trimouse recording" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "o.csv").exists()


def test_is_recording_sniffs_content_not_suffix(tmp_path: Path):
    rec = tmp_path / "looks_like.csv"
    scripted_session(rec, rounds=3)
    csv = tmp_path / "x.mcap"
    csv.write_text("t,sensor,dx,dy\n")
    assert is_recording(rec) and not is_recording(csv) and not is_recording(tmp_path / "none")
    with pytest.raises(InputError, match="no MCAP magic"):
        RecordingSource(csv)


def test_corruption_in_the_middle_is_refused_not_skipped(tmp_path: Path):
    path = tmp_path / "c.mcap"
    scripted_session(path, rounds=200, chunk_size=2048)
    data = bytearray(path.read_bytes())
    pos, chunks = 8, []
    while pos < len(data) - 8:  # find the chunks (opcode 0x06), up to the closing magic
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x06:
            chunks.append((pos, length))
        pos += 9 + length
    pos, length = chunks[len(chunks) // 2]
    data[pos + length - 20 : pos + length - 4] = b"\xff" * 16  # inside its compressed records
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="corrupt record"):
        list(RecordingSource(path))


def test_reading_streams_in_constant_memory(tmp_path: Path):
    path = tmp_path / "long.mcap"
    scripted_session(path, rounds=4000)
    tracemalloc.start()
    n = sum(1 for _ in RecordingSource(path))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert n > 10000
    assert peak < 2_000_000  # bytes: the replay holds a chunk, not the file
