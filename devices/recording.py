"""Native recordings: every raw evdev event, in MCAP, crash-safe, replayed exactly.

Why MCAP: the robotics field's log container (Foxglove, the ``mcap`` CLI, readers in many
languages), chunked and indexed, with a documented way to recover a file whose footer was
never written; the ``mcap`` Python package writes and reads it.

File layout (profile ``trimouse``, format version 1)
---------------------------------------------------
- Metadata record ``trimouse.recording``: ``format_version``, ``clock`` (``CLOCK_MONOTONIC``)
  and ``clock_id`` (1), ``reorder_s`` (the live reader's reordering margin), ``mapping``
  (JSON ``{"1": identity, ...}``), ``event_struct`` (``<qqHHi``), ``host``, ``started_unix_s``
  and ``started_monotonic_s`` (to place the monotonic times on the wall clock).
- Channel ``/trimouse/evdev/<sensor>`` per sensor, message encoding ``trimouse.evdev.v1``, no
  schema: one message per ``read()`` of that mouse; ``log_time`` = ``publish_time`` = the
  monotonic time of the read (ns); data = a little-endian double, the reader's watermark of
  that loop round (s), then the raw events, 24 bytes each, ``<qqHHi`` = kernel timestamp
  seconds, microseconds (CLOCK_MONOTONIC), type, code, value: every event the kernel gave,
  SYN_DROPPED included.
- Channel ``/trimouse/status``, JSON (schema ``trimouse.Status``, jsonschema): ``kind`` one of
  ``attached`` (with ``device``: node, name, phys, uniq, vendor, product, topology,
  by_path), ``detached`` (an unplug: the gap starts here), ``reattached`` (the gap ends),
  ``missing`` (not present at the start), ``stats`` (at the end: per sensor reports, drops,
  discarded counts, disconnects); ``t_s``, ``sensor``, ``connected``, ``reason``,
  ``watermark_s``.
- The estimate, when the recording is made by ``trimouse live``: ``/trimouse/pose``
  (``foxglove.PoseInFrame``), ``/tf`` (``foxglove.FrameTransform``), ``/trimouse/counts`` and
  ``/trimouse/gate``, JSON with JSON Schemas (:mod:`devices.recording_estimate`); replay
  ignores them and estimates anew from the raw events.

Crash safety: the chunk in progress is closed and flushed to the OS at least every
``flush_interval_s`` (0.1 s) and whenever it passes ``chunk_size`` (32 KiB), so a ``kill -9``
loses at most the last 0.1 s (the page cache survives the process); a background thread
``fdatasync``s every ``fsync_interval_s`` (0.2 s) for a power cut. A file with no footer
(killed) reads back up to its last complete record (:attr:`RecordingReader.truncated`).

Replay (:class:`RecordingSource`) feeds the raw events through the same
:class:`~devices.evdev_accumulator.EventAccumulator` and
:class:`~devices.evdev_accumulator.TimeMerger` as the live reader, with the recorded
watermarks, so it yields the same reports.
Reading streams record by record (constant memory).
"""

from __future__ import annotations

import io
import json
import os
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer
from trimouse.devices import recording_estimate
from trimouse.devices.evdev_accumulator import (
    CLOCK_MONOTONIC,
    EVENT_STRUCT,
    EventAccumulator,
    SensorStats,
    TimeMerger,
)
from trimouse.devices.source import SourceBase
from trimouse.estimator.errors import InputError
from trimouse.estimator.method_types import StepResult
from trimouse.estimator.records import Frame, Report, SensorStatus, SourceItem

if TYPE_CHECKING:  # replaying a recording needs no python-evdev (it installs on Linux only)
    from trimouse.devices.evdev_discovery import DeviceInfo

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "trimouse"
FORMAT_VERSION = "1"
EVDEV_ENCODING = "trimouse.evdev.v1"
EVDEV_TOPIC = "/trimouse/evdev/{sensor}"
STATUS_TOPIC = "/trimouse/status"
RECORDED_EVENT = struct.Struct("<qqHHi")
WATERMARK = struct.Struct("<d")
_NATIVE_IS_RECORDED = EVENT_STRUCT.size == RECORDED_EVENT.size and sys.byteorder == "little"
GAP_KINDS = ("detached", "reattached", "missing")
_OPCODES = frozenset(int(o) for o in Opcode)

STATUS_SCHEMA = json.dumps(
    {
        "title": "trimouse.Status",
        "type": "object",
        "properties": {
            "kind": {"type": "string"},
            "t_s": {"type": "number"},
            "sensor": {"type": "integer"},
            "connected": {"type": "boolean"},
            "dropped": {"type": "integer"},
            "reason": {"type": "string"},
            "watermark_s": {"type": "number"},
            "device": {"type": "object"},
            "stats": {"type": "object"},
        },
    }
).encode()


def is_recording(path: str | Path) -> bool:
    """True when the file starts with the MCAP magic (content sniff, not the suffix)."""
    try:
        with open(path, "rb") as handle:
            return handle.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


# --- writing ----------------------------------------------------------------------------------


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
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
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
        for topic, name in recording_estimate.TOPIC_SCHEMAS.items():
            schema_id = w.register_schema(
                name, "jsonschema", json.dumps(recording_estimate.SCHEMAS[name]).encode()
            )
            self._estimate_channels[topic] = w.register_channel(topic, "json", schema_id)
        self.flush()

    def estimate(self, frame: Frame, step: StepResult, twist: object = None) -> None:
        """Record one frame's estimate (its pose, transform, counts and gate): encoded here,
        written by the reader's thread at its next :meth:`tick`. (``twist``: the live
        pipeline's recorder signature; the recording leaves it to the bag.)"""
        if not self._finished:
            messages = recording_estimate.estimate_messages(frame, step)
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

    def finish(self, stats: Mapping[int, SensorStats] | None = None) -> None:
        if self._finished:
            return
        self._finished = True
        if self._writer is None:
            return  # never started: no file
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


# --- reading ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RawBatch:
    """One recorded read of one mouse: ``events`` in the ``<qqHHi`` layout."""

    sensor: int
    read_ns: int
    watermark_s: float
    events: bytes

    def iter_events(self) -> Iterator[tuple[int, int, int, int, int]]:
        return RECORDED_EVENT.iter_unpack(self.events)


@dataclass(frozen=True, slots=True)
class StatusEntry:
    body: dict[str, Any]


class RecordingReader:
    """Streams the entries of a recording (constant memory), tolerating a missing footer.

    After iteration: ``truncated`` (no footer: the writer was killed), ``end_offset`` (bytes
    read as complete records), ``metadata``, ``mapping``.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.truncated = False
        self.end_offset = 0
        self.metadata: dict[str, str] = {}
        self.mapping: dict[int, str] = {}
        self._channels: dict[int, tuple[str, int]] = {}

    def __iter__(self) -> Iterator[RawBatch | StatusEntry]:
        path = self.path
        try:
            handle = open(path, "rb")  # noqa: SIM115
        except FileNotFoundError:
            raise InputError(path, "no such file") from None
        except OSError as err:
            raise InputError(path, f"cannot read ({err.strerror})") from None
        with handle:
            size = os.fstat(handle.fileno()).st_size
            if handle.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise InputError(path, "not a trimouse recording (no MCAP magic)")
            pos = len(MCAP_MAGIC)
            self.end_offset = pos
            while True:
                head = handle.read(9)
                if len(head) < 9:
                    self.truncated = True
                    return
                opcode, length = struct.unpack("<BQ", head)
                if opcode not in _OPCODES:
                    if _zeros_from(handle, pos, size):
                        self.truncated = True  # a zero-filled tail (power cut)
                        return
                    raise InputError(path, f"corrupt record at byte {pos}: opcode {opcode:#x}")
                if pos + 9 + length > size:
                    self.truncated = True  # the last record was being written
                    return
                body = handle.read(length)
                start, pos = pos, pos + 9 + length
                try:
                    records = self._parse(opcode, body)
                except Exception as err:  # noqa: BLE001 - decide: torn tail or corruption
                    if pos >= size or _zeros_from(handle, pos, size):
                        self.truncated = True
                        return
                    raise InputError(path, f"corrupt record at byte {start}: {err}") from None
                if records is None:  # footer
                    self.end_offset = pos
                    return
                self.end_offset = pos
                for rec in records:
                    entry = self._entry(rec)
                    if entry is not None:
                        yield entry

    def _parse(self, opcode: int, body: bytes) -> list[Any] | None:
        if opcode == Opcode.FOOTER:
            return None
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.CHUNK:
            return breakup_chunk(Chunk.read(stream), validate_crc=True)
        if opcode == Opcode.MESSAGE:
            return [Message.read(stream, len(body))]
        if opcode == Opcode.CHANNEL:
            return [Channel.read(stream)]
        if opcode == Opcode.METADATA:
            return [Metadata.read(stream)]
        return []  # header, schemas, indexes, summary: not needed to replay

    def _entry(self, rec: Any) -> RawBatch | StatusEntry | None:
        if isinstance(rec, Message):
            kind = self._channels.get(rec.channel_id)
            if kind is None:
                return None
            if kind[0] == "evdev":
                (watermark_s,) = WATERMARK.unpack_from(rec.data)
                return RawBatch(
                    kind[1], rec.log_time, watermark_s, bytes(rec.data[WATERMARK.size :])
                )
            return StatusEntry(json.loads(rec.data))
        if isinstance(rec, Channel):
            if rec.message_encoding == EVDEV_ENCODING:
                self._channels[rec.id] = ("evdev", int(rec.metadata.get("sensor", "0")))
            elif rec.topic == STATUS_TOPIC:
                self._channels[rec.id] = ("status", 0)
        elif isinstance(rec, Metadata) and rec.name == "trimouse.recording":
            self.metadata = dict(rec.metadata)
            try:
                self.mapping = {int(k): v for k, v in json.loads(rec.metadata["mapping"]).items()}
            except (KeyError, ValueError):
                raise InputError(
                    self.path, "bad trimouse.recording metadata", field="mapping"
                ) from None
        return None


def _zeros_from(handle: io.BufferedReader, pos: int, size: int) -> bool:
    here = handle.tell()
    try:
        handle.seek(pos)
        while True:
            block = handle.read(1 << 16)
            if not block:
                return True
            if block.strip(b"\0"):
                return False
    finally:
        handle.seek(here)


class RecordingSource(SourceBase):
    """A recording as a :class:`devices.source.ReportSource`: the same reports and status
    items the live reader yielded, rebuilt from the raw events."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not is_recording(self.path):
            if not self.path.exists():
                raise InputError(self.path, "no such file")
            raise InputError(self.path, "not a trimouse recording (no MCAP magic)")
        self.reader = RecordingReader(self.path)
        self.stats: dict[int, SensorStats] = {}
        self.gaps: list[tuple[int, float, float | None]] = []  # (sensor, from, to)

    @property
    def truncated(self) -> bool:
        return self.reader.truncated

    @property
    def mapping(self) -> dict[int, str]:
        return self.reader.mapping

    def __iter__(self) -> Iterator[SourceItem]:
        stats = self.stats
        merger = TimeMerger(stats)
        accs: dict[int, EventAccumulator] = {}
        open_gaps: dict[int, float] = {}
        current: float | None = None

        def acc(sensor: int) -> EventAccumulator:
            if sensor not in accs:
                stats.setdefault(sensor, SensorStats())
                accs[sensor] = EventAccumulator(sensor, stats[sensor], RECORDED_EVENT)
            return accs[sensor]

        got: list[SourceItem] = []
        for entry in self.reader:
            if isinstance(entry, RawBatch):
                watermark = entry.watermark_s
            else:
                body = entry.body
                kind = body.get("kind")
                if kind == "attached":
                    acc(int(body["sensor"])).reset()
                    continue
                if kind not in GAP_KINDS:
                    continue
                watermark = float(body["watermark_s"])
            if current is not None and watermark != current:
                yield from merger.release(current)
            current = watermark
            if isinstance(entry, RawBatch):
                acc(entry.sensor).feed(entry.events, got)
                if got:
                    merger.push(got)
                    got.clear()
            else:
                sensor = int(body["sensor"])
                item = SensorStatus(
                    float(body["t_s"]),
                    sensor,
                    bool(body["connected"]),
                    int(body.get("dropped", 0)),
                    str(body.get("reason", "")),
                )
                a = acc(sensor)
                if kind == "detached":
                    a.reset()
                    a.stats.disconnects += 1
                    open_gaps[sensor] = item.t_s
                elif kind == "missing":
                    open_gaps[sensor] = item.t_s
                else:
                    a.stats.reconnects += 1
                    self.gaps.append((sensor, open_gaps.pop(sensor, float("nan")), item.t_s))
                merger.push((item,))
        yield from merger.flush()
        for sensor, since in open_gaps.items():
            self.gaps.append((sensor, since, None))


def recording_to_csv(path: str | Path, out: str | Path) -> tuple[int, RecordingSource]:
    """Convert a recording to reports CSV (INTERFACES.md section 1), written atomically;
    status changes are kept as comment lines. Returns (rows, the source with its stats)."""
    from trimouse.devices.reports_csv import write_reports_csv

    source = RecordingSource(path)
    comment = f"converted from {Path(path).name} (trimouse recording)"
    rows = write_reports_csv(out, source, comment=comment)
    return rows, source


def summarize(path: str | Path) -> dict[str, Any]:
    """Per-sensor totals of a recording (reports, sum of counts, drops, gaps)."""
    source = RecordingSource(path)
    per: dict[int, dict[str, int]] = {}
    last_t = None
    for item in source:
        if isinstance(item, Report):
            d = per.setdefault(item.sensor, {"reports": 0, "dx": 0, "dy": 0})
            d["reports"] += 1
            d["dx"] += item.dx
            d["dy"] += item.dy
            last_t = item.t_s
    return {
        "sensors": per,
        "last_report_t_s": last_t,
        "truncated": source.truncated,
        "gaps": source.gaps,
        "mapping": source.mapping,
    }
