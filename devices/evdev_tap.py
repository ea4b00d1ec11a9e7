"""What the live evdev reader tells a recorder: the tap interface.

The reader (:class:`devices.evdev_reader.EvdevReader`) calls these; the recorder
(:class:`devices.recording.RecordingWriter`) implements them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Protocol

from trimouse.devices.evdev_accumulator import SensorStats
from trimouse.estimator.records import SensorStatus

if TYPE_CHECKING:  # the interface needs no python-evdev (it installs on Linux only)
    from trimouse.devices.evdev_discovery import DeviceInfo


class ReaderTap(Protocol):
    """What the reader tells a recorder (:class:`devices.recording.RecordingWriter`)."""

    def start(self, mapping: Mapping[int, str], clock_id: int, reorder_s: float) -> None: ...

    def device_attached(
        self, sensor: int, info: DeviceInfo, t_s: float, watermark_s: float, initial: bool
    ) -> None: ...

    def events(self, sensor: int, data: bytes, read_ns: int, watermark_s: float) -> None: ...

    def status(
        self, item: SensorStatus, watermark_s: float, kind: str, info: DeviceInfo | None
    ) -> None: ...

    def tick(self, now_s: float) -> None: ...

    def finish(self, stats: Mapping[int, SensorStats]) -> None: ...
