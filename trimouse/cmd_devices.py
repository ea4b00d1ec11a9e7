"""``trimouse devices``: the mice found (with stable names) and every other input device
with the reason it is left out. Nothing is opened: everything comes from sysfs."""

from __future__ import annotations

import argparse
import json

from trimouse.devices.evdev_discovery import list_input_devices

NAME = "devices"
HELP = "list the mice (stable names) and why other input devices are left out"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="one JSON object per device")


def run(args: argparse.Namespace) -> int:
    devices = list_input_devices()
    if args.json:
        for d in devices:
            print(
                json.dumps(dict(d.describe(), event=d.event, is_mouse=d.is_mouse, reason=d.reason))
            )
        return 0
    mice = [d for d in devices if d.is_mouse]
    print(f"mice: {len(mice)}")
    for d in mice:
        print(
            f"  {d.stable_name}  {d.node}  {d.name!r}  phys={d.phys or '-'} "
            f"uniq={d.uniq or '-'} id={d.vendor}:{d.product}"
            + (f" by-path={d.by_path}" if d.by_path else "")
        )
    others = [d for d in devices if not d.is_mouse]
    print(f"left out: {len(others)}")
    for d in others:
        print(f"  {d.node}  {d.name!r}: {d.reason}")
    if not devices:
        print("  (no evdev devices in /sys/class/input: is this a container without input?)")
    return 0
