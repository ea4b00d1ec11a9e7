"""Live multi-mouse reader over Linux evdev (``/dev/input/eventN``).

What it does, and the walls it avoids:

- **Discovery by capability, through sysfs, before anything is opened.** A device is a
  mouse when its ``capabilities/ev`` has ``EV_REL`` and ``capabilities/rel`` has ``REL_X``
  and ``REL_Y``. A device whose ``capabilities/key`` holds keys of a keyboard (letters,
  digits, Enter, Space) is left out and its node is **never opened** (a keystroke recorder
  is a security hole). Every device left out gets its reason (:func:`list_input_devices`).
- **Stable identity**: ``uniq`` (the USB serial), ``phys`` (the port path, stable across a
  replug), the ``/dev/input/by-path`` / ``by-id`` links where udev made them, and the
  sysfs topology; never the ``eventN`` number (it changes). A mapping ``{sensor: identity}``
  assigns sensors 1-3; an identity string matches a device when it equals its uniq, phys,
  by-path or by-id link (full path or name), topology, or ``eventN``/node.
- **Opened read-only** (``O_RDONLY | O_NONBLOCK``), capabilities checked again on the fd
  (closing at once on a mismatch, against a node swapped between scan and open), clock set
  to ``CLOCK_MONOTONIC`` with ``EVIOCSCLOCKID`` (python-evdev does not wrap it) so the
  kernel's event timestamps share :func:`time.monotonic`'s clock, then **grabbed**
  (``EVIOCGRAB``) so the cursor does not move. :meth:`EvdevReader.close` ungrabs and closes
  every fd; the reader is a context manager and its loop runs in ``try/finally``. Signal
  handlers belong to the application: they call :meth:`EvdevReader.stop`.
- **One report per SYN_REPORT**: REL_X / REL_Y are summed until ``SYN_REPORT``; on
  ``SYN_DROPPED`` (the kernel's client buffer overflowed) everything up to the next
  ``SYN_REPORT`` is discarded and the loss is counted and reported as a
  :class:`~estimator.records.SensorStatus` with ``dropped=1`` (:class:`EventAccumulator`).
- **One selector loop** with a timeout and a self-pipe, so :meth:`EvdevReader.stop` works
  from a signal handler or another thread.
- **Unplug**: a read that fails (ENODEV, EIO, any OSError) unregisters and closes that fd at
  once (no dead fd spinning the loop at 100 % CPU), yields ``SensorStatus(connected=False)``,
  and the identity is looked for every ``poll_s`` (0.2 s) until the mouse is back; it is then
  reopened, re-clocked, re-grabbed and announced with ``SensorStatus(connected=True)``.
- **Time order across mice**: each mouse's reports are in kernel-timestamp order, but mice
  are read one after another. Items are held in a small heap and released once the loop
  has read every fd that could hold an earlier event: the watermark is the monotonic time
  taken just before ``select()`` minus ``reorder_s`` (2 ms by default, against the tiny
  window between the kernel's timestamp and its queueing of the event). An item older than
  one already released (not seen in practice) is released with the last released time and
  counted in ``stats[sensor].late``.
- **Permission denied** gives one line naming the node, its owner group and mode, whether
  you are in that group, and the udev rule to install (``devices/udev/70-trimouse.rules``).
- **Lean hot loop**: one ``os.read`` of all queued events per ready fd, parsed with
  ``struct.iter_unpack``; no per-event I/O (under emulation, per-event I/O overflows the
  kernel buffer). A tap (the recorder, :class:`devices.recording.RecordingWriter`) gets the
  raw bytes of each read.

Counts are raw, as the mouse gives them (REL_Y grows towards the user); nothing is flipped.
"""

from __future__ import annotations

import errno
import fcntl
import grp
import heapq
import os
import pwd
import re
import selectors
import stat
import struct
import sys
import time
import tomllib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from trimouse.devices.source import SourceBase
from trimouse.estimator.errors import InputError
from trimouse.estimator.records import Report, SensorStatus, SourceItem, Watermark

# --- linux/input.h, linux/input-event-codes.h -------------------------------------------
EV_SYN = 0x00
EV_KEY = 0x01
EV_REL = 0x02
SYN_REPORT = 0
SYN_DROPPED = 3
REL_X = 0x00
REL_Y = 0x01
CLOCK_MONOTONIC = 1

_IOC_WRITE = 1
_IOC_READ = 2


def _ioc(direction: int, kind: str, nr: int, size: int) -> int:
    return (direction << 30) | (size << 16) | (ord(kind) << 8) | nr


EVIOCGRAB = _ioc(_IOC_WRITE, "E", 0x90, 4)  # 0x40044590
EVIOCSCLOCKID = _ioc(_IOC_WRITE, "E", 0xA0, 4)  # 0x400445a0
KEY_BITMAP_BYTES = 96  # KEY_MAX 0x2ff -> 768 bits


def eviocgbit(ev_type: int, length: int) -> int:
    """``EVIOCGBIT(ev, len)``: read the capability bitmap of one event type."""
    return _ioc(_IOC_READ, "E", 0x20 + ev_type, length)


#: Keys that only a keyboard has: digits 1-0 (2-11), Q-P (16-25), Enter (28), A-L (30-38),
#: Z-M (44-50), Space (57). A device with any of them is never opened.
KEYBOARD_KEYS: frozenset[int] = frozenset(
    [*range(2, 12), *range(16, 26), 28, *range(30, 39), *range(44, 51), 57]
)

#: struct input_event as the kernel writes it on 64-bit Linux: timeval (sec, usec) + u16 type
#: + u16 code + s32 value. On a 32-bit userland the native layout is used instead.
EVENT_STRUCT = struct.Struct("@llHHi")
EVENT_SIZE = EVENT_STRUCT.size
READ_BYTES = EVENT_SIZE * 1024  # larger than any evdev client buffer: one read empties it

UDEV_RULE_PATH = Path(__file__).resolve().parent / "udev" / "70-trimouse.rules"

_HID_ID = re.compile(r"^[0-9A-Fa-f]{4}:[0-9A-Fa-f]{4}:[0-9A-Fa-f]{4}\.[0-9A-Fa-f]{4}$")


# --- discovery ------------------------------------------------------------------------------


def _parse_bitmap(text: str, word_bits: int) -> int:
    value = 0
    for word in text.split():
        value = (value << word_bits) | int(word, 16)
    return value


def _kernel_word_bits() -> int:
    return 64 if os.uname().machine in ("x86_64", "aarch64", "ppc64le", "s390x", "riscv64") else 32


def _read_text(path: Path) -> str:
    try:
        return path.read_text(errors="replace").strip()
    except OSError:
        return ""


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """One evdev node as found in sysfs (nothing opened), and whether it is a usable mouse.

    ``reason`` says why a device was left out ("" for a mouse). ``topology`` is the sysfs
    device path up to the USB interface (stable across a replug, unlike ``eventN``).
    """

    node: str
    event: str
    name: str
    phys: str
    uniq: str
    vendor: str
    product: str
    bustype: str
    topology: str
    links: tuple[str, ...] = ()
    is_mouse: bool = False
    reason: str = ""

    @property
    def by_path(self) -> str:
        return next((link for link in self.links if "/by-path/" in link), "")

    @property
    def stable_name(self) -> str:
        """The best stable name: uniq (USB serial), else by-path link, else phys, else topology."""
        return self.uniq or self.by_path or self.phys or self.topology or self.node

    def identities(self) -> tuple[str, ...]:
        names = [self.uniq, self.phys, self.topology, self.node, self.event]
        for link in self.links:
            names += [link, os.path.basename(link)]
        return tuple(n for n in names if n)

    def matches(self, identity: str) -> bool:
        return identity in self.identities()

    def describe(self) -> dict[str, str]:
        return {
            "node": self.node,
            "name": self.name,
            "phys": self.phys,
            "uniq": self.uniq,
            "vendor": self.vendor,
            "product": self.product,
            "bustype": self.bustype,
            "topology": self.topology,
            "by_path": self.by_path,
            "stable_name": self.stable_name,
        }


def _links(dev_root: Path) -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for sub in ("by-path", "by-id"):
        folder = dev_root / "input" / sub
        try:
            entries = sorted(os.listdir(folder))
        except OSError:
            continue
        for entry in entries:
            link = folder / entry
            try:
                target = os.path.realpath(link)
            except OSError:
                continue
            found.setdefault(os.path.basename(target), []).append(str(link))
    return found


def _topology(sys_input: Path) -> str:
    try:
        real = os.path.realpath(sys_input)
    except OSError:
        return ""
    parts = real.split("/")
    if "input" in parts:
        parts = parts[: len(parts) - 1 - parts[::-1].index("input")]
    if parts and _HID_ID.match(parts[-1]):
        parts = parts[:-1]
    text = "/".join(parts)
    return text.split("/devices/", 1)[-1] if "/devices/" in text else text


def _classify(ev: int, key: int, rel: int) -> tuple[bool, str]:
    keyboard = sorted(k for k in KEYBOARD_KEYS if key >> k & 1)
    if keyboard:
        return False, f"has keyboard keys (codes {keyboard[:4]}...): never opened"
    if not ev >> EV_REL & 1:
        return False, "no relative axes (EV_REL): not a mouse"
    if not (rel >> REL_X & 1 and rel >> REL_Y & 1):
        return False, "EV_REL without both REL_X and REL_Y (a wheel or knob): not a mouse"
    return True, ""


def list_input_devices(
    sys_root: str | Path = "/sys", dev_root: str | Path = "/dev"
) -> list[DeviceInfo]:
    """Every evdev node, classified from sysfs alone (no device is opened).

    ``sys_root`` / ``dev_root`` may point at a copy of those trees (tests).
    """
    sys_root, dev_root = Path(sys_root), Path(dev_root)
    base = sys_root / "class" / "input"
    try:
        entries = os.listdir(base)
    except OSError:
        return []
    events = sorted((e for e in entries if e.startswith("event")), key=lambda e: int(e[5:] or 0))
    links = _links(dev_root)
    word_bits = _kernel_word_bits()
    out: list[DeviceInfo] = []
    for event in events:
        dev = base / event / "device"
        caps = dev / "capabilities"
        try:
            ev = _parse_bitmap(_read_text(caps / "ev"), word_bits)
            key = _parse_bitmap(_read_text(caps / "key"), word_bits)
            rel = _parse_bitmap(_read_text(caps / "rel"), word_bits)
            ok, reason = _classify(ev, key, rel)
        except ValueError as err:
            ok, reason = False, f"unreadable capabilities ({err}): not opened"
        out.append(
            DeviceInfo(
                node=str(dev_root / "input" / event),
                event=event,
                name=_read_text(dev / "name"),
                phys=_read_text(dev / "phys"),
                uniq=_read_text(dev / "uniq"),
                vendor=_read_text(dev / "id" / "vendor"),
                product=_read_text(dev / "id" / "product"),
                bustype=_read_text(dev / "id" / "bustype"),
                topology=_topology(dev),
                links=tuple(links.get(event, ())),
                is_mouse=ok,
                reason=reason,
            )
        )
    return out


def list_mice(sys_root: str | Path = "/sys", dev_root: str | Path = "/dev") -> list[DeviceInfo]:
    return [d for d in list_input_devices(sys_root, dev_root) if d.is_mouse]


# --- mapping ----------------------------------------------------------------------------------

SensorMapping = dict[int, str]


def load_mapping(path: str | Path) -> SensorMapping:
    """Read a sensor mapping TOML (written by ``trimouse identify``)::

        # sensor = identity (uniq, phys, by-path link, or topology of the mouse)
        [sensors]
        1 = "usb-0000:00:14.0-1/input0"
        2 = "M2"
        3 = "pci-0000:00:14.0-usb-0:3:1.0-event-mouse"

    Sensors 1-3, each at most once, identity strings non-empty and distinct; any other key
    is an error.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror})") from None
    except tomllib.TOMLDecodeError as err:
        raise InputError(path, f"not valid TOML ({err})") from None
    unknown = sorted(set(data) - {"sensors"})
    if unknown:
        raise InputError(path, "unknown key (expected only [sensors])", field=unknown[0])
    table = data.get("sensors")
    if not isinstance(table, dict) or not table:
        raise InputError(path, 'missing table [sensors] with 1 = "identity" ...', field="sensors")
    mapping: SensorMapping = {}
    for key, value in table.items():
        if key not in ("1", "2", "3"):
            raise InputError(path, "sensor must be 1, 2 or 3", field=f"sensors.{key}")
        if not isinstance(value, str) or not value.strip():
            raise InputError(path, "identity must be a non-empty string", field=f"sensors.{key}")
        mapping[int(key)] = value.strip()
    if len(set(mapping.values())) != len(mapping):
        raise InputError(path, "the same identity is given to two sensors", field="sensors")
    return dict(sorted(mapping.items()))


def format_mapping(
    mapping: Mapping[int, str], infos: Mapping[int, DeviceInfo] | None = None
) -> str:
    """The TOML text of a mapping (with the device names as comments)."""
    lines = [
        "# trimouse sensor mapping: sensor number = identity of its mouse",
        "# (an identity is matched against uniq, phys, /dev/input/by-path or by-id, topology)",
        "[sensors]",
    ]
    for sensor, identity in sorted(mapping.items()):
        escaped = identity.replace("\\", "\\\\").replace('"', '\\"')
        note = ""
        if infos and sensor in infos:
            d = infos[sensor]
            note = f"  # {d.name}, phys {d.phys or '-'}, now {d.node}"
        lines.append(f'{sensor} = "{escaped}"{note}')
    return "\n".join(lines) + "\n"


def best_identity(info: DeviceInfo, others: Iterable[DeviceInfo]) -> str:
    """The most stable identity of ``info`` that no other device shares."""
    others = [o for o in others if o.node != info.node]
    for candidate in (info.uniq, info.by_path, info.phys, info.topology):
        if candidate and not any(o.matches(candidate) for o in others):
            return candidate
    return info.node


def resolve_mapping(
    mapping: Mapping[int, str] | None,
    mice: Sequence[DeviceInfo],
    *,
    devices: Sequence[str] | None = None,
) -> tuple[dict[int, DeviceInfo], dict[int, str]]:
    """Assign mice to sensors: by ``mapping``, else by ``devices`` (in order: sensors 1, 2, 3),
    else the first three mice in stable-name order. Returns (present, wanted identities).

    Raises :class:`InputError` when an identity matches two mice.
    """
    if mapping is None:
        if devices:
            if len(devices) > 3:
                raise InputError(None, f"at most 3 devices, got {len(devices)}", field="--device")
            mapping = {i + 1: name for i, name in enumerate(devices)}
        else:
            ordered = sorted(mice, key=lambda d: d.stable_name)[:3]
            mapping = {i + 1: best_identity(d, mice) for i, d in enumerate(ordered)}
    present: dict[int, DeviceInfo] = {}
    for sensor, identity in mapping.items():
        hits = [d for d in mice if d.matches(identity)]
        if len(hits) > 1:
            raise InputError(
                None,
                f"sensor {sensor}: identity {identity!r} matches {len(hits)} mice "
                f"({', '.join(d.node for d in hits)}); use phys or by-path instead",
            )
        if hits:
            present[sensor] = hits[0]
    return present, dict(mapping)


# --- permission message ----------------------------------------------------------------------


def permission_message(node: str) -> str:
    """One line: the node, its owner group and mode, whether we are in it, the rule to install."""
    try:
        st = os.stat(node)
        mode = stat.S_IMODE(st.st_mode)
        try:
            group = grp.getgrgid(st.st_gid).gr_name
        except KeyError:
            group = str(st.st_gid)
        try:
            owner = pwd.getpwuid(st.st_uid).pw_name
        except KeyError:
            owner = str(st.st_uid)
        member = st.st_gid in os.getgroups() or st.st_gid == os.getegid()
        not_ = "" if member else "NOT "
        who = f"owner {owner}:{group} mode {mode:04o}; you are {not_}in group {group}"
        if member:
            who += " (log in again if you were added recently)"
    except OSError:
        who = "cannot stat it"
    return (
        f"permission denied ({who}); install the udev rule: sudo install -m 644 "
        f"{UDEV_RULE_PATH} /etc/udev/rules.d/ && sudo groupadd -f trimouse && sudo usermod -aG "
        f"trimouse $USER && sudo udevadm control --reload && sudo udevadm trigger "
        f"--subsystem-match=input, then log in again"
    )


# --- the per-device event accumulator (shared with the recording's replay) ------------------


@dataclass(slots=True)
class SensorStats:
    reports: int = 0
    syn_dropped: int = 0
    discarded_dx: int = 0  # counts thrown away after SYN_DROPPED or at an unplug
    discarded_dy: int = 0
    disconnects: int = 0
    reconnects: int = 0
    late: int = 0
    sum_dx: int = 0
    sum_dy: int = 0


class EventAccumulator:
    """Turns one device's raw evdev events into reports: one :class:`Report` per SYN_REPORT
    with REL_X / REL_Y summed (a SYN_REPORT without relative motion gives none); after a
    SYN_DROPPED everything up to and including the next SYN_REPORT is discarded and one
    ``SensorStatus(connected=True, dropped=1)`` is emitted. Pure: no I/O.
    """

    __slots__ = ("sensor", "stats", "_dx", "_dy", "_moved", "_dropping", "_unpack")

    def __init__(
        self,
        sensor: int,
        stats: SensorStats | None = None,
        event_struct: struct.Struct = EVENT_STRUCT,
    ) -> None:
        self.sensor = sensor
        self.stats = stats if stats is not None else SensorStats()
        self._dx = 0
        self._dy = 0
        self._moved = False
        self._dropping = False
        self._unpack = event_struct.iter_unpack

    def feed(self, data: bytes, out: list[SourceItem]) -> None:
        """Parse ``data`` (whole input_event structs) and append the items to ``out``."""
        dx, dy, moved, dropping = self._dx, self._dy, self._moved, self._dropping
        sensor = self.sensor
        stats = self.stats
        for sec, usec, typ, code, value in self._unpack(data):
            if typ == EV_REL:
                if code == REL_X:
                    dx += value
                    moved = True
                elif code == REL_Y:
                    dy += value
                    moved = True
            elif typ == EV_SYN:
                if code == SYN_REPORT:
                    if dropping:
                        stats.discarded_dx += dx
                        stats.discarded_dy += dy
                        dropping = False
                    elif moved:
                        out.append(Report(sec + usec * 1e-6, sensor, dx, dy))
                        stats.reports += 1
                        stats.sum_dx += dx
                        stats.sum_dy += dy
                    dx = dy = 0
                    moved = False
                elif code == SYN_DROPPED:
                    stats.syn_dropped += 1
                    stats.discarded_dx += dx
                    stats.discarded_dy += dy
                    dx = dy = 0
                    moved = False
                    dropping = True
                    out.append(
                        SensorStatus(
                            sec + usec * 1e-6,
                            sensor,
                            True,
                            1,
                            "SYN_DROPPED: kernel buffer overflowed, counts lost",
                        )
                    )
        self._dx, self._dy, self._moved, self._dropping = dx, dy, moved, dropping

    def reset(self) -> None:
        """Forget a partial report (the device went away mid-report)."""
        self.stats.discarded_dx += self._dx
        self.stats.discarded_dy += self._dy
        self._dx = self._dy = 0
        self._moved = False
        self._dropping = False


class TimeMerger:
    """Releases items of several mice in time order (see the module docstring).

    ``push`` items in any order; ``release(watermark_s)`` returns, sorted by (t, sensor,
    arrival), those at or before the watermark; ``flush()`` the rest.
    """

    __slots__ = ("_heap", "_seq", "last_t", "stats")

    def __init__(self, stats: Mapping[int, SensorStats] | None = None) -> None:
        self._heap: list[tuple[float, int, int, SourceItem]] = []
        self._seq = 0
        self.last_t = float("-inf")
        self.stats = stats

    def push(self, items: Iterable[SourceItem]) -> None:
        heap = self._heap
        for item in items:
            self._seq += 1
            heapq.heappush(heap, (item.t_s, item.sensor, self._seq, item))

    def __len__(self) -> int:
        return len(self._heap)

    def earliest(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    def release(self, watermark_s: float) -> list[SourceItem]:
        heap = self._heap
        out: list[SourceItem] = []
        while heap and heap[0][0] <= watermark_s:
            out.append(self._emit(heapq.heappop(heap)[3]))
        return out

    def flush(self) -> list[SourceItem]:
        return self.release(float("inf"))

    def _emit(self, item: SourceItem) -> SourceItem:
        if item.t_s < self.last_t:  # arrived after a later item had been released
            if self.stats is not None and item.sensor in self.stats:
                self.stats[item.sensor].late += 1
            if isinstance(item, Report):
                item = Report(self.last_t, item.sensor, item.dx, item.dy)
            else:
                item = SensorStatus(
                    self.last_t, item.sensor, item.connected, item.dropped, item.reason
                )
        self.last_t = item.t_s
        return item


# --- the live reader ------------------------------------------------------------------------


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


class _Open:
    __slots__ = ("sensor", "info", "fd", "acc", "grabbed")

    def __init__(
        self, sensor: int, info: DeviceInfo, fd: int, acc: EventAccumulator, grabbed: bool
    ) -> None:
        self.sensor = sensor
        self.info = info
        self.fd = fd
        self.acc = acc
        self.grabbed = grabbed


def _open_mouse(info: DeviceInfo, grab: bool) -> int:
    """Open a mouse read-only, verify on the fd it has no keyboard keys, set the monotonic
    clock, grab it. Raises InputError (permission) or OSError."""
    try:
        fd = os.open(info.node, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except PermissionError:
        raise InputError(info.node, permission_message(info.node)) from None
    try:
        buf = bytearray(KEY_BITMAP_BYTES)
        fcntl.ioctl(fd, eviocgbit(EV_KEY, KEY_BITMAP_BYTES), buf, True)
        keys = int.from_bytes(buf, "little")
        if any(keys >> k & 1 for k in KEYBOARD_KEYS):
            raise InputError(
                info.node, "has keyboard keys on open (node changed?): closed, not read"
            )
        fcntl.ioctl(fd, EVIOCSCLOCKID, struct.pack("@i", CLOCK_MONOTONIC))
        if grab:
            try:
                fcntl.ioctl(fd, EVIOCGRAB, 1)
            except OSError as err:
                if err.errno == errno.EBUSY:
                    raise InputError(
                        info.node,
                        "already grabbed by another process (is another trimouse running?)",
                    ) from None
                raise
        return fd
    except BaseException:
        os.close(fd)
        raise


def _release_fd(fd: int, grabbed: bool) -> None:
    if grabbed:
        try:
            fcntl.ioctl(fd, EVIOCGRAB, 0)
        except OSError:
            pass  # the device is gone; closing releases the grab anyway
    try:
        os.close(fd)
    except OSError:
        pass


class EvdevReader(SourceBase):
    """Three (or fewer) evdev mice as one :class:`devices.source.ReportSource`.

    Besides reports and status changes it yields a :class:`estimator.records.Watermark`
    after each round of its loop (at least every ``timeout_s``): every event stamped up to
    that time has been read.

    Parameters
    ----------
    mapping : {sensor: identity}, optional
        Which mouse is which sensor (see :func:`load_mapping`). Default: ``devices`` in
        order, else the first three mice by stable name.
    devices : identities, optional
        Sensors 1, 2, 3 in order, when no mapping is given (``--device NAME``).
    grab : bool
        Grab the mice while running (default True: the cursor does not move).
    tap : ReaderTap, optional
        Receives every raw read and every status (the recorder).
    require_all : bool
        Refuse to start when a mapped mouse is missing (default); else start without it,
        yield ``SensorStatus(connected=False)`` and take it when it appears.
    duration_s : float, optional
        Stop by itself after this long.
    poll_s, timeout_s, reorder_s : float
        Identity polling period while a mouse is missing (0.2 s), select timeout (0.05 s),
        reordering margin (0.002 s).
    """

    def __init__(
        self,
        mapping: Mapping[int, str] | None = None,
        *,
        devices: Sequence[str] | None = None,
        grab: bool = True,
        tap: ReaderTap | None = None,
        require_all: bool = True,
        duration_s: float | None = None,
        poll_s: float = 0.2,
        timeout_s: float = 0.05,
        reorder_s: float = 0.002,
        sys_root: str | Path = "/sys",
        dev_root: str | Path = "/dev",
    ) -> None:
        self._mapping_in = dict(mapping) if mapping is not None else None
        self._devices_in = list(devices) if devices else None
        self.grab = grab
        self.tap = tap
        self.require_all = require_all
        self.duration_s = duration_s
        self.poll_s = poll_s
        self.timeout_s = timeout_s
        self.reorder_s = reorder_s
        self.sys_root = sys_root
        self.dev_root = dev_root
        self.mapping: dict[int, str] = {}
        self.attached: dict[int, DeviceInfo] = {}
        self.stats: dict[int, SensorStats] = {}
        self.report_interval_s = (None, None, None)
        self.provides_watermarks = True
        self._open: dict[int, _Open] = {}  # sensor -> open device
        self._sel: selectors.BaseSelector | None = None
        self._wake_r = self._wake_w = -1
        self._stop = False
        self._closed = False
        self._pending: list[SourceItem] = []
        self._merger = TimeMerger()
        self._accs: dict[int, EventAccumulator] = {}

    # -- lifecycle --------------------------------------------------------------------------
    def open(self) -> EvdevReader:
        """Find, open, clock and grab the mice. Idempotent."""
        if self._sel is not None:
            return self
        mice = list_mice(self.sys_root, self.dev_root)
        present, self.mapping = resolve_mapping(self._mapping_in, mice, devices=self._devices_in)
        if not self.mapping:
            raise InputError(None, "no mice found: " + self._explain_none())
        missing = {s: i for s, i in self.mapping.items() if s not in present}
        if missing and self.require_all:
            found = ", ".join(f"{d.node} ({d.stable_name})" for d in mice) or "none"
            wanted = ", ".join(f"sensor {s} = {i!r}" for s, i in missing.items())
            raise InputError(None, f"mouse not found: {wanted}; mice present: {found}")
        self.stats = {s: SensorStats() for s in self.mapping}
        self._merger = TimeMerger(self.stats)
        self._accs = {s: EventAccumulator(s, self.stats[s]) for s in self.mapping}
        self._sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        try:
            now = time.monotonic()
            for sensor, info in sorted(present.items()):
                self._attach(sensor, info, now, now, initial=True)
            if self.tap is not None:  # only once every mouse is open: a refusal writes nothing
                self.tap.start(self.mapping, CLOCK_MONOTONIC, self.reorder_s)
                for sensor, info in sorted(self.attached.items()):
                    self.tap.device_attached(sensor, info, now, now, True)
            for sensor in sorted(missing):
                item = SensorStatus(now, sensor, False, 0, f"not found: {self.mapping[sensor]!r}")
                self._status(item, now, "missing", None)
        except BaseException:
            self.close()
            raise
        return self

    def _explain_none(self) -> str:
        devices = list_input_devices(self.sys_root, self.dev_root)
        if not devices:
            return f"no evdev devices under {Path(self.sys_root) / 'class' / 'input'}"
        return "; ".join(f"{d.event} {d.name!r}: {d.reason}" for d in devices)

    def _attach(
        self, sensor: int, info: DeviceInfo, now: float, watermark: float, initial: bool
    ) -> None:
        fd = _open_mouse(info, self.grab)
        self._accs[sensor].reset()
        dev = _Open(sensor, info, fd, self._accs[sensor], self.grab)
        self._open[sensor] = dev
        self.attached[sensor] = info
        assert self._sel is not None
        self._sel.register(fd, selectors.EVENT_READ, dev)
        if self.tap is not None and not initial:
            self.tap.device_attached(sensor, info, now, watermark, initial)
        if not initial:
            self.stats[sensor].reconnects += 1
            self._status(
                SensorStatus(now, sensor, True, 0, f"re-attached {info.node}"),
                watermark,
                "reattached",
                info,
            )

    def _status(
        self, item: SensorStatus, watermark: float, kind: str, info: DeviceInfo | None
    ) -> None:
        self._merger.push((item,))
        if self.tap is not None:
            self.tap.status(item, watermark, kind, info)

    def _detach(self, dev: _Open, err: OSError | None, watermark: float) -> None:
        assert self._sel is not None
        try:
            self._sel.unregister(dev.fd)
        except (KeyError, ValueError):
            pass
        _release_fd(dev.fd, dev.grabbed)
        self._open.pop(dev.sensor, None)
        self.attached.pop(dev.sensor, None)
        dev.acc.reset()
        self.stats[dev.sensor].disconnects += 1
        why = errno.errorcode.get(err.errno, str(err.errno)) if err and err.errno else "EOF"
        item = SensorStatus(time.monotonic(), dev.sensor, False, 0, f"{why} on {dev.info.node}")
        self._status(item, watermark, "detached", dev.info)

    def _reattach(self, watermark: float) -> None:
        wanted = {s: i for s, i in self.mapping.items() if s not in self._open}
        if not wanted:
            return
        mice = list_mice(self.sys_root, self.dev_root)
        for sensor, identity in wanted.items():
            hits = [d for d in mice if d.matches(identity)]
            if len(hits) != 1:
                continue
            try:
                self._attach(sensor, hits[0], time.monotonic(), watermark, initial=False)
            except (OSError, InputError):
                continue  # not ready yet (permissions being set, or gone again): next poll

    def stop(self) -> None:
        """Make the loop end (safe from a signal handler or another thread)."""
        self._stop = True
        if self._wake_w >= 0:
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                pass

    def close(self) -> None:
        """Ungrab and close every device, finish the tap. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stop = True
        errors: list[BaseException] = []
        for dev in list(self._open.values()):
            _release_fd(dev.fd, dev.grabbed)
        self._open.clear()
        self.attached.clear()
        if self._sel is not None:
            self._sel.close()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                os.close(fd)
        self._wake_r = self._wake_w = -1
        if self.tap is not None:
            try:
                self.tap.finish(self.stats)
            except BaseException as err:  # the devices are released already
                errors.append(err)
        if errors:
            raise errors[0]

    def __enter__(self) -> EvdevReader:
        return self.open()

    # -- the loop -----------------------------------------------------------------------------
    def __iter__(self) -> Iterator[SourceItem]:
        self.open()
        sel = self._sel
        assert sel is not None
        merger = self._merger
        tap = self.tap
        reorder = self.reorder_s
        monotonic = time.monotonic
        read = os.read
        start = monotonic()
        deadline = start + self.duration_s if self.duration_s is not None else float("inf")
        next_poll = start + self.poll_s
        last_watermark = float("-inf")
        try:
            while not self._stop:
                before = monotonic()
                watermark = before - reorder
                timeout = self.timeout_s
                earliest = merger.earliest()
                if earliest is not None:
                    timeout = min(timeout, max(0.0, earliest + reorder - before + 1e-4))
                timeout = min(timeout, max(0.0, deadline - before))
                ready = sel.select(timeout)
                got: list[SourceItem] = []
                read_ns = 0
                for key, _ in ready:
                    dev = key.data
                    if dev is None:
                        try:
                            read(self._wake_r, 64)
                        except BlockingIOError:
                            pass
                        continue
                    try:
                        data = read(dev.fd, READ_BYTES)
                    except BlockingIOError:
                        continue
                    except OSError as err:
                        self._detach(dev, err, watermark)
                        continue
                    if not data:
                        self._detach(dev, None, watermark)
                        continue
                    if tap is not None:
                        read_ns = read_ns or time.monotonic_ns()
                        tap.events(dev.sensor, data, read_ns, watermark)
                    dev.acc.feed(data, got)
                if got:
                    merger.push(got)
                now = monotonic()
                if now >= next_poll:
                    next_poll = now + self.poll_s
                    if len(self._open) < len(self.mapping):
                        self._reattach(watermark)
                if tap is not None:
                    tap.tick(now)
                if len(merger):
                    yield from merger.release(watermark)
                if watermark > last_watermark:  # everything up to here has been read
                    last_watermark = watermark
                    merger.last_t = max(merger.last_t, watermark)  # a late item keeps order
                    yield Watermark(watermark)
                if now >= deadline:
                    break
            yield from merger.flush()
        finally:
            self.close()


def open_device_fds(pid: int | str = "self") -> list[str]:
    """The targets of a process's open fds (``/proc/PID/fd``): for checks that no keyboard
    node is open."""
    folder = f"/proc/{pid}/fd"
    out = []
    for entry in os.listdir(folder):
        try:
            out.append(os.readlink(f"{folder}/{entry}"))
        except OSError:
            continue
    return out


def can_grab_all(mice: Sequence[DeviceInfo] | None = None) -> dict[str, str]:
    """Try to grab every mouse (then release it): ``{node: "ok" | error name}``. A mouse
    still grabbed by another process gives ``EBUSY``."""
    result: dict[str, str] = {}
    for info in mice if mice is not None else list_mice():
        try:
            fd = os.open(info.node, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        except OSError as err:
            result[info.node] = errno.errorcode.get(err.errno or 0, str(err))
            continue
        try:
            fcntl.ioctl(fd, EVIOCGRAB, 1)
            fcntl.ioctl(fd, EVIOCGRAB, 0)
            result[info.node] = "ok"
        except OSError as err:
            result[info.node] = errno.errorcode.get(err.errno or 0, str(err))
        finally:
            os.close(fd)
    return result


if __name__ == "__main__":  # pragma: no cover - a quick look: python -m devices.evdev_reader
    for d in list_input_devices():
        print(
            d.event,
            "MOUSE" if d.is_mouse else "left out",
            d.stable_name,
            d.name,
            d.reason,
            file=sys.stdout,
        )
