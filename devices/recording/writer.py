"""Writing a native recording, crash-safe, as the live reader's tap.

Crash safety: the chunk in progress is closed and flushed to the OS at least every
``flush_interval_s`` (0.1 s) and whenever it passes ``chunk_size`` (32 KiB), so a ``kill -9``
loses at most the last 0.1 s (the page cache survives the process); a background thread
``fdatasync``s every ``fsync_interval_s`` (0.2 s) for a power cut. A file with no footer
(killed) reads back up to its last complete record
(:attr:`~devices.recording.reader.RecordingReader.truncated`).
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mcap.writer import CompressionType, Writer
from trimouse.devices.evdev_accumulator import CLOCK_MONOTONIC, EVENT_STRUCT, SensorStats
from trimouse.devices.recording.estimate import SCHEMAS, TOPIC_SCHEMAS, estimate_messages
from trimouse.devices.recording.format import (
    EVDEV_ENCODING,
    EVDEV_TOPIC,
    FORMAT_VERSION,
    PROFILE,
    RECORDED_EVENT,
    STATUS_SCHEMA,
    STATUS_TOPIC,
    WATERMARK,
)
from trimouse.estimator.errors import InputError
from trimouse.estimator.method_types import StepResult
from trimouse.estimator.records import Frame, SensorStatus

if TYPE_CHECKING:  # recording needs no python-evdev to be imported (it installs on Linux only)
    from trimouse.devices.evdev_discovery import DeviceInfo

_NATIVE_IS_RECORDED = EVENT_STRUCT.size == RECORDED_EVENT.size and sys.byteorder == "little"


class RecordingWriter:
    """Writes a recording; plugs into :class:`devices.evdev_reader.EvdevReader` as its tap.

    The file is created by :meth:`start` (the reader calls it once every mouse is open, so a
    refused start leaves no file). It is written in place, not through a temporary file: it
    is readable at every moment.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        flush_interval_s: float = 0.1,
        chunk_size: int = 32 * 1024,
        fsync_interval_s: float | None = 0.2,
        compression: CompressionType = CompressionType.ZSTD,
    ) -> None:
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self._chunk_size = chunk_size
        self._compression = compression
        self._fsync_interval_s = fsync_interval_s
        self._file: Any = None
        self._writer: Any = None
        self._last_flush = time.monotonic()
        self._dirty = False
        self._channels: dict[int, int] = {}
        self._status_channel = -1
        self._finished = False
        self._holds = 0  # estimators still recording into the file (hold / release)
        self._source_done = False
        self._stats: Mapping[int, SensorStats] | None = None
        self.messages = 0
        self._sync_stop = threading.Event()
        self._sync_thread: threading.Thread | None = None
        self._estimate_channels: dict[str, int] = {}
        # The estimate comes from the estimator's thread, the raw events from the reader's:
        # the estimate waits here (a deque: thread-safe appends) for the reader's thread to
        # write it at its next tick, so only that thread writes and its reads take no lock.
        self._pending: deque[tuple[int, dict[str, bytes]]] = deque()

    def _create(self) -> None:
        """Create the file (at :meth:`start`, once the devices are open)."""
        try:
            self._file = open(self.path, "wb")
        except OSError as err:
            raise InputError(self.path, f"cannot write ({err.strerror})") from None
        self._writer = Writer(
            self._file, chunk_size=self._chunk_size, compression=self._compression
        )
        self._writer.start(profile=PROFILE, library=f"trimouse recording {FORMAT_VERSION}")
        if self._fsync_interval_s:
            self._sync_thread = threading.Thread(
                target=self._sync_loop,
                args=(self._fsync_interval_s,),
                name="trimouse-fsync",
                daemon=True,
            )
            self._sync_thread.start()

    def _sync_loop(self, interval: float) -> None:
        fd = self._file.fileno()
        while not self._sync_stop.wait(interval):
            try:
                os.fdatasync(fd)
            except OSError:
                return

    # -- the tap interface ------------------------------------------------------------------
    def start(
        self,
        mapping: Mapping[int, str],
        clock_id: int = CLOCK_MONOTONIC,
        reorder_s: float = 0.002,
        *,
        clock_name: str | None = None,
    ) -> None:
        """Create the file and its channels; ``clock_name`` names a clock that is no
        clock_id's (the simulated robot's)."""
        self._create()
        w = self._writer
        if clock_name is None:
            clock_name = "CLOCK_MONOTONIC" if clock_id == CLOCK_MONOTONIC else f"clockid {clock_id}"
        w.add_metadata(
            "trimouse.recording",
            {
                "format_version": FORMAT_VERSION,
                "clock": clock_name,
                "clock_id": str(clock_id),
                "reorder_s": repr(reorder_s),
                "mapping": json.dumps({str(k): v for k, v in sorted(mapping.items())}),
                "event_struct": "<qqHHi",
                "host": " ".join(os.uname()),
                "started_unix_s": repr(time.time()),
                "started_monotonic_s": repr(time.monotonic()),
            },
        )
        schema = w.register_schema("trimouse.Status", "jsonschema", STATUS_SCHEMA)
        self._status_channel = w.register_channel(STATUS_TOPIC, "json", schema)
        for sensor, identity in sorted(mapping.items()):
            self._channels[sensor] = w.register_channel(
                EVDEV_TOPIC.format(sensor=sensor),
                EVDEV_ENCODING,
                0,
                {
                    "sensor": str(sensor),
                    "identity": identity,
                    "event_struct": "<qqHHi",
                    "header": "<d watermark_s",
                },
            )
        for topic, name in TOPIC_SCHEMAS.items():
            schema_id = w.register_schema(
                name, "jsonschema", json.dumps(SCHEMAS[name]).encode()
            )
            self._estimate_channels[topic] = w.register_channel(topic, "json", schema_id)
        self.flush()

    def estimate(self, frame: Frame, step: StepResult, twist: object = None) -> None:
        """Record one frame's estimate (its pose, transform, counts and gate): encoded here,
        written by the reader's thread at its next :meth:`tick`. (``twist``: the live
        pipeline's recorder signature; the recording leaves it to the bag.)"""
        if not self._finished:
            messages = estimate_messages(frame, step)
            if messages is not None:
                self._pending.append(messages)

    def _write_estimates(self) -> None:
        pending, add, channels = self._pending, self._writer.add_message, self._estimate_channels
        while pending:
            t_ns, messages = pending.popleft()
            for topic, data in messages.items():
                add(channels[topic], t_ns, data, t_ns)
                self.messages += 1
            self._dirty = True

    def device_attached(
        self, sensor: int, info: DeviceInfo, t_s: float, watermark_s: float, initial: bool
    ) -> None:
        self._json(
            t_s,
            {
                "kind": "attached",
                "t_s": t_s,
                "sensor": sensor,
                "connected": True,
                "reason": "start" if initial else "replug",
                "watermark_s": watermark_s,
                "device": info.describe(),
            },
        )

    def events(self, sensor: int, data: bytes, read_ns: int, watermark_s: float) -> None:
        """Record one read of one mouse (raw ``input_event`` bytes) with its loop watermark."""
        if not _NATIVE_IS_RECORDED:
            data = b"".join(RECORDED_EVENT.pack(*e) for e in EVENT_STRUCT.iter_unpack(data))
        self._writer.add_message(
            self._channels[sensor], read_ns, WATERMARK.pack(watermark_s) + data, read_ns
        )
        self._dirty = True
        self.messages += 1

    def status(
        self, item: SensorStatus, watermark_s: float, kind: str, info: DeviceInfo | None
    ) -> None:
        body: dict[str, Any] = {
            "kind": kind,
            "t_s": item.t_s,
            "sensor": item.sensor,
            "connected": item.connected,
            "dropped": item.dropped,
            "reason": item.reason,
            "watermark_s": watermark_s,
        }
        if info is not None:
            body["device"] = info.describe()
        self._json(item.t_s, body)
        self.flush()  # a gap is worth a flush of its own

    def tick(self, now_s: float) -> None:
        if self._pending:
            self._write_estimates()
        if self._dirty and now_s - self._last_flush >= self.flush_interval_s:
            self.flush()

    def hold(self) -> None:
        """Keep the file open past the source's :meth:`finish` until :meth:`release`: a
        live pipeline that is stopped estimates what the source had read after the source
        has ended, and those estimates belong in the recording."""
        self._holds += 1

    def release(self) -> None:
        """The end of a :meth:`hold`; the file is finished once the source's is too."""
        self._holds -= 1
        if self._holds <= 0 and self._source_done:
            self._close()

    def finish(self, stats: Mapping[int, SensorStats] | None = None) -> None:
        """The source's end, with its statistics: the file is finished (its estimates
        still pending written first), or at the last :meth:`release` if held."""
        if stats:
            self._stats = stats
        self._source_done = True
        if self._holds <= 0:
            self._close()

    def _close(self) -> None:
        if self._finished:
            return
        self._finished = True
        if self._writer is None:
            return  # never started: no file
        stats = self._stats
        try:
            self._write_estimates()
            if stats:
                summary = {
                    str(s): {k: getattr(v, k) for k in v.__slots__} for s, v in stats.items()
                }
                self._json(
                    time.monotonic(),
                    {"kind": "stats", "t_s": time.monotonic(), "sensor": 0, "stats": summary},
                )
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._sync_stop.set()
            if self._sync_thread is not None:
                self._sync_thread.join()
            self._file.close()

    close = finish

    # -- internals --------------------------------------------------------------------------
    def _json(self, t_s: float, body: dict[str, Any]) -> None:
        t_ns = max(0, int(t_s * 1e9))
        self._writer.add_message(self._status_channel, t_ns, json.dumps(body).encode(), t_ns)
        self._dirty = True
        self.messages += 1

    def flush(self) -> None:
        self._writer.flush()
        self._last_flush = time.monotonic()
        self._dirty = False

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()
