"""The native recording's file format: MCAP with a ``trimouse`` profile, and its constants.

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
  ``/trimouse/gate``, JSON with JSON Schemas (:mod:`devices.recording.estimate`); replay
  ignores them and estimates anew from the raw events.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "trimouse"
FORMAT_VERSION = "1"
EVDEV_ENCODING = "trimouse.evdev.v1"
EVDEV_TOPIC = "/trimouse/evdev/{sensor}"
STATUS_TOPIC = "/trimouse/status"
RECORDED_EVENT = struct.Struct("<qqHHi")
WATERMARK = struct.Struct("<d")
GAP_KINDS = ("detached", "reattached", "missing")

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
