"""``trimouse record --out FILE``: record the mice losslessly (every raw evdev event).

The mice are chosen by ``--mapping FILE`` (from ``trimouse identify``), else by
``--device NAME`` (sensors 1, 2, 3 in the order given; NAME is a uniq, phys, by-path link
or topology as ``trimouse devices`` shows), else the first three mice by stable name.
They are grabbed while recording and released on every exit: normal end (``--duration``),
SIGINT (Ctrl-C), SIGTERM, or an error. The recording (MCAP, see
:mod:`devices.recording`) is readable at every moment; a kill loses at most the last 0.1 s.
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType

from trimouse import options
from trimouse.devices.evdev_mapping import load_mapping
from trimouse.devices.evdev_reader import EvdevReader
from trimouse.devices.recording import RecordingWriter
from trimouse.estimator.errors import InputError
from trimouse.estimator.records import Report, SensorStatus
from trimouse.heap_freeze import freeze_startup_heap
from trimouse.output import check_outputs

NAME = "record"
HELP = "record the mice to a native recording (MCAP), every raw event"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="FILE.mcap", help="the recording")
    parser.add_argument("--mapping", metavar="FILE.toml", help="sensor mapping (trimouse identify)")
    parser.add_argument(
        "--device",
        action="append",
        metavar="NAME",
        help="a mouse by stable name, once per sensor in order 1, 2, 3 (without --mapping)",
    )
    parser.add_argument("--duration", type=options.number(*options.DURATION_S), metavar="S",
                        help="stop after S seconds")
    parser.add_argument(
        "--allow-missing",
        action="store_true",
        help="start even if a mapped mouse is absent (it is taken when it appears)",
    )
    parser.add_argument("--no-grab", action="store_true", help="do not grab (the cursor moves)")


def _stop_on_signals(reader: EvdevReader) -> dict[int, object]:
    def handler(signum: int, frame: FrameType | None) -> None:
        reader.stop()

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        old[sig] = signal.signal(sig, handler)
    return old


def run(args: argparse.Namespace) -> int:
    check_outputs([("--out", args.out)], [("--mapping", args.mapping)])
    mapping = load_mapping(args.mapping) if args.mapping else None
    if mapping is not None and args.device:
        raise InputError(None, "give either --mapping or --device, not both", field="--device")
    writer = RecordingWriter(args.out)
    reader = EvdevReader(
        mapping,
        devices=args.device,
        grab=not args.no_grab,
        tap=writer,
        require_all=not args.allow_missing,
        duration_s=args.duration,
    )
    freeze_startup_heap()  # no collection walks the start-up heap while the mice are read
    old = _stop_on_signals(reader)
    try:
        with reader:  # opens and grabs every mouse before the file is created
            names = ", ".join(
                f"sensor {s} = {i.stable_name} ({i.node})"
                for s, i in sorted(reader.attached.items())
            )
            print(
                f"trimouse record: recording {len(reader.attached)} mice to {args.out}: "
                f"{names}; Ctrl-C to stop",
                file=sys.stderr,
                flush=True,
            )
            reports = 0
            for item in reader:
                if isinstance(item, Report):
                    reports += 1
                elif isinstance(item, SensorStatus):
                    state = "back" if item.connected else "LOST"
                    if item.dropped:
                        state = f"dropped {item.dropped}"
                    print(
                        f"trimouse record: t={item.t_s:.3f} sensor {item.sensor} {state}: "
                        f"{item.reason}",
                        file=sys.stderr,
                        flush=True,
                    )
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
    parts = [
        f"sensor {s}: {st.reports} reports, sum ({st.sum_dx}, {st.sum_dy}), "
        f"{st.syn_dropped} drops, {st.disconnects} unplugs"
        for s, st in reader.stats.items()
    ]
    print(
        f"trimouse record: {reports} reports written to {args.out}; " + "; ".join(parts),
        file=sys.stderr,
    )
    return 0
