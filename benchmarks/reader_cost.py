"""Reader and recorder cost per event, on replayed evdev event streams.

Streams in the kernel's binary layout (REL_X, REL_Y, SYN_REPORT per report) for three mice
at RATE reports/s each are pushed through exactly what the live loop does per read:
``EventAccumulator.feed`` (one report per SYN_REPORT), ``TimeMerger`` (time order across
mice), and optionally ``RecordingWriter.events`` / ``tick`` (MCAP, zstd chunks flushed every
0.1 s). Reads are batched as the kernel hands them over at the loop's pace (``--batch``
reports per read). Printed: CPU per event, per report, and CPU share per 1000 reports/s
per mouse (100 % = one core). The OS part (select + read syscalls) is measured on the
rig (tests/test_hil.py writes it to its results JSON).

    .venv/bin/python benchmarks/reader_cost.py [--seconds 20] [--rate 1000] [--batch 1]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from trimouse.devices.evdev_reader import (
    EV_REL,
    EV_SYN,
    EVENT_STRUCT,
    REL_X,
    REL_Y,
    SYN_REPORT,
    EventAccumulator,
    TimeMerger,
)
from trimouse.devices.recording import RecordingSource, RecordingWriter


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (default 20)")
    ap.add_argument("--rate", type=float, default=1000.0, help="reports/s per mouse (1000)")
    ap.add_argument("--batch", type=int, default=1, help="reports per read (1: worst case)")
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
        for label, writer in (
            ("reader (accumulate + merge)", None),
            ("reader + recorder (MCAP)", RecordingWriter(Path(tmp) / "b.mcap")),
        ):
            cpu, out = run(rounds, writer)
            assert out == reports, (out, reports)
            share = cpu / args.seconds / 3 / per_mouse_k
            print(
                f"  {label:30s} {cpu * 1e9 / events:7.0f} ns/event {cpu * 1e6 / reports:6.2f} "
                f"us/report  CPU {100 * share:5.2f} % of a core per 1000 reports/s per mouse"
            )
        path = Path(tmp) / "b.mcap"
        size = path.stat().st_size
        c0 = time.process_time()
        n = sum(1 for _ in RecordingSource(path))
        cpu = time.process_time() - c0
        print(
            f"  replay of the recording        {cpu * 1e9 / events:7.0f} ns/event "
            f"({n} items, {size / args.seconds / 1024:.1f} KiB/s of recording)"
        )


if __name__ == "__main__":
    main()
