"""Native recordings: every raw evdev event, in MCAP, crash-safe, replayed exactly.

The format and its constants (:mod:`.format`), the writer that is the live reader's tap
(:mod:`.writer`), the estimate's channels it adds for Foxglove (:mod:`.estimate`), the
record-by-record reader (:mod:`.reader`) and the replay as a report source (:mod:`.replay`).
"""

from trimouse.devices.recording.format import (
    EVDEV_ENCODING,
    EVDEV_TOPIC,
    FORMAT_VERSION,
    GAP_KINDS,
    MCAP_MAGIC,
    PROFILE,
    RECORDED_EVENT,
    STATUS_SCHEMA,
    STATUS_TOPIC,
    WATERMARK,
    is_recording,
)
from trimouse.devices.recording.reader import RawBatch, RecordingReader, StatusEntry
from trimouse.devices.recording.replay import RecordingSource
from trimouse.devices.recording.writer import RecordingWriter

__all__ = [
    "EVDEV_ENCODING",
    "EVDEV_TOPIC",
    "FORMAT_VERSION",
    "GAP_KINDS",
    "MCAP_MAGIC",
    "PROFILE",
    "RECORDED_EVENT",
    "STATUS_SCHEMA",
    "STATUS_TOPIC",
    "WATERMARK",
    "RawBatch",
    "RecordingReader",
    "RecordingSource",
    "RecordingWriter",
    "StatusEntry",
    "is_recording",
]
