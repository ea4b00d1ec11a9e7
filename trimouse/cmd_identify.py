"""``trimouse identify --out mapping.toml``: move each mouse in turn to assign sensors 1-3.

All mice are grabbed (the cursor stays still); for sensor 1, 2, 3 in turn you are asked to
move that sensor's mouse (push the robot so that only it moves, or lift the others): the
first mouse to move ``--counts`` (default 200) while moving at least five times more than
any other unassigned mouse gets the sensor. The mapping TOML (:func:`load_mapping`)::

    [sensors]
    1 = "usb-0000:00:14.0-1/input0"   # the most stable identity no other mouse shares:
    2 = "M2"                            # uniq (USB serial), else by-path, phys, topology
    3 = "usb-0000:00:14.0-3/input0"

is used by ``trimouse record --mapping`` and ``trimouse live``.
"""

from __future__ import annotations

import argparse
import sys
import threading

from trimouse import options
from trimouse.devices.evdev_discovery import list_mice
from trimouse.devices.evdev_mapping import best_identity, format_mapping
from trimouse.devices.evdev_reader import EvdevReader
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.errors import InputError
from trimouse.estimator.records import Report
from trimouse.output import check_outputs

NAME = "identify"
HELP = "move each mouse in turn to assign sensors 1-3; writes a mapping TOML"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="FILE.toml", help="the mapping file")
    parser.add_argument(
        "--sensors",
        type=options.integer(1, 3),
        default=3,
        help="how many sensors to assign (default 3)",
    )
    parser.add_argument(
        "--counts",
        type=options.integer(1, 1_000_000, "counts"),
        default=200,
        metavar="N",
        help="motion (|dx|+|dy| counts) that picks a mouse (default 200)",
    )
    parser.add_argument(
        "--timeout",
        type=options.number(0.1, 3600.0, "s"),
        default=60.0,
        metavar="S",
        help="give up after S seconds per sensor (default 60)",
    )


def run(args: argparse.Namespace) -> int:
    check_outputs([("--out", args.out)])
    mice = list_mice()
    if len(mice) < args.sensors:
        raise InputError(
            None, f"{len(mice)} mice found, {args.sensors} needed (see `trimouse devices`)"
        )
    ident = {i + 1: best_identity(d, mice) for i, d in enumerate(mice)}
    chosen: dict[int, int] = {}  # sensor -> index into mice
    reader = EvdevReader(ident)
    with reader:
        items = iter(reader)  # one loop for all sensors (leaving it would release the mice)
        for sensor in range(1, args.sensors + 1):
            print(
                f"trimouse identify: move the mouse of sensor {sensor} now",
                file=sys.stderr,
                flush=True,
            )
            timer = threading.Timer(args.timeout, reader.stop)
            timer.start()
            moved = {k: 0 for k in ident if k not in chosen.values()}
            for item in items:
                if not isinstance(item, Report) or item.sensor not in moved:
                    continue
                moved[item.sensor] += abs(item.dx) + abs(item.dy)
                best = max(moved, key=moved.__getitem__)
                rest = max((v for k, v in moved.items() if k != best), default=0)
                if moved[best] >= args.counts and moved[best] >= 5 * rest:
                    chosen[sensor] = best
                    break
            timer.cancel()
            if sensor not in chosen:
                print(
                    f"trimouse identify: no mouse moved for sensor {sensor} within "
                    f"{args.timeout:g} s",
                    file=sys.stderr,
                )
                return 1
            d = mice[chosen[sensor] - 1]
            print(
                f"trimouse identify: sensor {sensor} = {ident[chosen[sensor]]} ({d.name}, "
                f"{d.node})",
                file=sys.stderr,
                flush=True,
            )
    mapping = {s: ident[k] for s, k in chosen.items()}
    infos = {s: mice[k - 1] for s, k in chosen.items()}
    with atomic_write(args.out) as handle:
        handle.write(format_mapping(mapping, infos))
    print(f"trimouse identify: wrote {args.out}", file=sys.stderr)
    return 0
