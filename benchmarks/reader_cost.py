"""Reader and recorder cost per event, on replayed evdev event streams.

Streams in the kernel's binary layout (REL_X, REL_Y, SYN_REPORT per report) for three mice
at RATE reports/s each are pushed through exactly what the live loop does per read:
``EventAccumulator.feed`` (one report per SYN_REPORT), ``TimeMerger`` (time order across
mice), and optionally ``RecordingWriter.events`` / ``tick`` (MCAP, zstd chunks flushed every
0.1 s). Reads are batched as the kernel hands them over at the loop's pace (``--batch``
reports per read). Printed: CPU per event, per report, and CPU share per 1000 reports/s
per mouse (100 % = one core). The OS part (select + read syscalls) is measured on the
rig (tests/test_hil_recorder.py writes it to its results JSON).

``--read-paths`` also pushes every read through a pipe and reads it back two ways, each
with the recorder: ``os.read`` of the bytes as the live loop does, and python-evdev's own
``read()`` (one ``InputEvent`` per event, the recorder then needing the bytes packed
again). Both include the same pipe write.

    .venv/bin/python benchmarks/reader_cost.py [--seconds 20] [--rate 1000] [--batch 1]
        [--read-paths] [--repeat 1]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from trimouse.devices.evdev_accumulator import (
    EV_REL,
    EV_SYN,
    EVENT_STRUCT,
    REL_X,
    REL_Y,
    SYN_DROPPED,
    SYN_REPORT,
    EventAccumulator,
    TimeMerger,
)
from trimouse.devices.evdev_reader import READ_BYTES
from trimouse.devices.recording import RecordingSource, RecordingWriter
from trimouse.estimator.records import Report, SourceItem


def make_reads(
    seconds: float, rate: float, batch: int
) -> list[tuple[float, list[tuple[int, bytes]]]]:
    """Rounds of (watermark, [(sensor, bytes of `batch` reports)]), three mice at `rate`."""
    pack = EVENT_STRUCT.pack
    rounds = []
    period = batch / rate
    t0 = 5000.0
    n = int(seconds / period)
    for k in range(n):
        reads = []
        for s in (1, 2, 3):
            data = b""
            for j in range(batch):
                t = t0 + k * period + j / rate + s * 1.7e-4
                sec = int(t)
                usec = int((t - sec) * 1e6)
                data += (
                    pack(sec, usec, EV_REL, REL_X, (k + j) % 5 - 2)
                    + pack(sec, usec, EV_REL, REL_Y, (k * s) % 3 - 1)
                    + pack(sec, usec, EV_SYN, SYN_REPORT, 0)
                )
            reads.append((s, data))
        rounds.append((t0 + k * period - 0.002, reads))
    return rounds


def run(rounds, writer: RecordingWriter | None) -> tuple[float, int]:
    accs = {s: EventAccumulator(s) for s in (1, 2, 3)}
    merger = TimeMerger()
    out = 0
    if writer is not None:
        writer.start({1: "a", 2: "b", 3: "c"})
    c0 = time.process_time()
    for watermark, reads in rounds:
        got: list = []
        for s, data in reads:
            if writer is not None:
                writer.events(s, data, int(watermark * 1e9), watermark)
            accs[s].feed(data, got)
        if got:
            merger.push(got)
        if writer is not None:
            writer.tick(time.monotonic())
        out += len(merger.release(watermark))
    out += len(merger.flush())
    cpu = time.process_time() - c0
    if writer is not None:
        writer.finish()
    return cpu, out


class ObjectAccumulator(EventAccumulator):
    """EventAccumulator's report rules on python-evdev ``InputEvent`` objects (these streams
    have no SYN_DROPPED to report)."""

    __slots__ = ()

    def feed_events(self, events: Iterable, out: list[SourceItem]) -> None:
        dx, dy, moved, dropping = self._dx, self._dy, self._moved, self._dropping
        sensor, stats = self.sensor, self.stats
        for e in events:
            typ = e.type
            if typ == EV_REL:
                if e.code == REL_X:
                    dx += e.value
                    moved = True
                elif e.code == REL_Y:
                    dy += e.value
                    moved = True
            elif typ == EV_SYN:
                if e.code == SYN_REPORT:
                    if dropping:
                        dropping = False
                    elif moved:
                        out.append(Report(e.sec + e.usec * 1e-6, sensor, dx, dy))
                        stats.reports += 1
                        stats.sum_dx += dx
                        stats.sum_dy += dy
                    dx = dy = 0
                    moved = False
                elif e.code == SYN_DROPPED:
                    dropping = True
        self._dx, self._dy, self._moved, self._dropping = dx, dy, moved, dropping


def run_through_pipe(rounds, writer: RecordingWriter, python_evdev: bool) -> tuple[float, int]:
    """Like :func:`run` with the recorder, each read written to a pipe and read back: with
    ``os.read`` (the live loop) or with python-evdev's ``read()``."""
    from evdev.eventio import EventIO  # what InputDevice.read() is, on any fd

    class PipeEvents(EventIO):
        def __init__(self, fd: int) -> None:
            self.fd = fd

    pack = EVENT_STRUCT.pack
    accs = {s: ObjectAccumulator(s) for s in (1, 2, 3)}
    merger = TimeMerger()
    out = 0
    r, w = os.pipe2(os.O_NONBLOCK)
    events = PipeEvents(r)
    writer.start({1: "a", 2: "b", 3: "c"})
    read = os.read
    c0 = time.process_time()
    for watermark, reads in rounds:
        got: list = []
        for s, data in reads:
            os.write(w, data)
            if python_evdev:
                evs = list(events.read())
                raw = b"".join([pack(e.sec, e.usec, e.type, e.code, e.value) for e in evs])
                writer.events(s, raw, int(watermark * 1e9), watermark)
                accs[s].feed_events(evs, got)
            else:
                raw = read(r, READ_BYTES)
                writer.events(s, raw, int(watermark * 1e9), watermark)
                accs[s].feed(raw, got)
        if got:
            merger.push(got)
        writer.tick(time.monotonic())
        out += len(merger.release(watermark))
    out += len(merger.flush())
    cpu = time.process_time() - c0
    writer.finish()
    os.close(r)
    os.close(w)
    return cpu, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (default 20)")
    ap.add_argument("--rate", type=float, default=1000.0, help="reports/s per mouse (1000)")
    ap.add_argument("--batch", type=int, default=1, help="reports per read (1: worst case)")
    ap.add_argument(
        "--read-paths",
        action="store_true",
        help="also compare os.read of the bytes with python-evdev's read(), through a pipe",
    )
    ap.add_argument("--repeat", type=int, default=1, help="runs per figure, the least CPU kept")
    args = ap.parse_args()
    rounds = make_reads(args.seconds, args.rate, args.batch)
    reports = int(args.seconds / (args.batch / args.rate)) * args.batch * 3
    events = reports * 3
    per_mouse_k = args.rate / 1000.0
    print(
        f"{args.seconds:g} s of 3 mice x {args.rate:g} reports/s, {args.batch} report(s) per "
        f"read: {reports} reports, {events} events"
    )
    with tempfile.TemporaryDirectory() as tmp:

        def best(measure: Callable[[], tuple[float, int]]) -> float:
            """The least CPU of ``--repeat`` runs (the others were slowed by other work)."""
            cpus = []
            for _ in range(args.repeat):
                cpu, out = measure()
                assert out == reports, (out, reports)
                cpus.append(cpu)
            return min(cpus)

        path = Path(tmp) / "b.mcap"
        for label, recorder in (
            ("reader (accumulate + merge)", False),
            ("reader + recorder (MCAP)", True),
        ):
            cpu = best(lambda r=recorder: run(rounds, RecordingWriter(path) if r else None))
            share = cpu / args.seconds / 3 / per_mouse_k
            print(
                f"  {label:30s} {cpu * 1e9 / events:7.0f} ns/event {cpu * 1e6 / reports:6.2f} "
                f"us/report  CPU {100 * share:5.2f} % of a core per 1000 reports/s per mouse"
            )
        size = path.stat().st_size
        c0 = time.process_time()
        n = sum(1 for _ in RecordingSource(path))
        cpu = time.process_time() - c0
        print(
            f"  replay of the recording        {cpu * 1e9 / events:7.0f} ns/event "
            f"({n} items, {size / args.seconds / 1024:.1f} KiB/s of recording)"
        )
        if args.read_paths:
            for label, python_evdev in (
                ("pipe: os.read + recorder", False),
                ("pipe: evdev read() + recorder", True),
            ):
                pipe_path = Path(tmp) / f"p{int(python_evdev)}.mcap"
                cpu = best(
                    lambda p=pipe_path, e=python_evdev: run_through_pipe(
                        rounds, RecordingWriter(p), e
                    )
                )
                print(
                    f"  {label:30s} {cpu * 1e9 / events:7.0f} ns/event "
                    f"{cpu * 1e6 / reports:6.2f} us/report"
                )


if __name__ == "__main__":
    main()
