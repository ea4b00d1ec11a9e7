"""Guest helper: the reader raises inside its loop (as an estimator bug would) after the
first report; the mice must come back ungrabbed. Prints "ready" once the mice are grabbed."""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from trimouse.devices.evdev_mapping import load_mapping
from trimouse.devices.evdev_reader import EvdevReader
from trimouse.estimator.records import Report


def main() -> None:
    with EvdevReader(load_mapping(sys.argv[1])) as reader:
        print("ready", sorted(reader.attached), flush=True)
        for item in reader:
            if isinstance(item, Report):
                raise RuntimeError(f"estimator failed on {item}")


if __name__ == "__main__":
    main()
