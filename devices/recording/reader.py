"""Reading a native recording record by record (constant memory), tolerating a missing
footer: a file whose writer was killed reads back up to its last complete record."""

from __future__ import annotations

import io
import json
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata
from mcap.stream_reader import breakup_chunk
from trimouse.devices.recording.format import (
    EVDEV_ENCODING,
    MCAP_MAGIC,
    RECORDED_EVENT,
    STATUS_TOPIC,
    WATERMARK,
)
from trimouse.estimator.errors import InputError, open_input

_OPCODES = frozenset(int(o) for o in Opcode)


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
        handle = open_input(path)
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
                except Exception as err:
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
