"""Live multi-mouse reader over Linux evdev (``/dev/input/eventN``).

What it does, and the walls it avoids:

- **Discovery by capability, through sysfs, before anything is opened**
  (:mod:`devices.evdev_discovery`): a device with keyboard keys is never opened.
- **Which mouse is which sensor** by stable identity, never ``eventN``
  (:mod:`devices.evdev_mapping`).
- **Opened read-only with python-evdev**, capabilities checked again on the fd, clock set to
  ``CLOCK_MONOTONIC`` with ``EVIOCSCLOCKID``, then **grabbed** so the cursor does not move
  (:mod:`devices.evdev_device`). :meth:`EvdevReader.close` ungrabs and closes every device;
  the reader is a context manager and its loop runs in ``try/finally``. Signal handlers
  belong to the application: they call :meth:`EvdevReader.stop`.
- **One report per SYN_REPORT**, ``SYN_DROPPED`` counted and reported, reports of several
  mice merged in time order (:mod:`devices.evdev_accumulator`).
- **One selector loop** with a timeout and a self-pipe, so :meth:`EvdevReader.stop` works
  from a signal handler or another thread.
- **Unplug**: a read that fails (ENODEV, EIO, any OSError) unregisters and closes that device
  at once (no dead fd spinning the loop at 100 % CPU), yields
  ``SensorStatus(connected=False)``, and the identity is looked for every ``poll_s`` (0.2 s)
  until the mouse is back; it is then reopened, re-clocked, re-grabbed and announced with
  ``SensorStatus(connected=True)``.
- **Time order across mice**: each mouse's reports are in kernel-timestamp order, but mice
  are read one after another. Items are released once the loop has read every fd that could
  hold an earlier event: the watermark is the monotonic time taken just before ``select()``
  minus ``reorder_s`` (2 ms by default, against the tiny window between the kernel's
  timestamp and its queueing of the event).
- **Permission denied** gives one line naming the node, its owner group and mode, whether
  you are in that group, and the udev rule to install (:mod:`devices.evdev_permissions`).
- **Lean hot loop**: one ``os.read`` of all queued events per ready fd, parsed with
  ``struct.iter_unpack``; no per-event I/O (under emulation, per-event I/O overflows the
  kernel buffer). A tap (the recorder, :class:`devices.recording.RecordingWriter`) gets the
  raw bytes of each read.
"""

from __future__ import annotations

import errno
import os
import selectors
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

from evdev import InputDevice
from trimouse.devices.evdev_accumulator import (
    CLOCK_MONOTONIC,
    EVENT_SIZE,
    EventAccumulator,
    SensorStats,
    TimeMerger,
)
from trimouse.devices.evdev_device import open_mouse, release
from trimouse.devices.evdev_discovery import DeviceInfo, list_input_devices, list_mice
from trimouse.devices.evdev_mapping import resolve_mapping
from trimouse.devices.evdev_tap import ReaderTap
from trimouse.devices.source import SourceBase
from trimouse.estimator.errors import InputError
from trimouse.estimator.records import SensorStatus, SourceItem, Watermark

READ_BYTES = EVENT_SIZE * 1024  # larger than any evdev client buffer: one read empties it


# --- the live reader ------------------------------------------------------------------------


class _Open:
    __slots__ = ("sensor", "info", "device", "fd", "acc", "grabbed")

    def __init__(
        self,
        sensor: int,
        info: DeviceInfo,
        device: InputDevice,
        acc: EventAccumulator,
        grabbed: bool,
    ) -> None:
        self.sensor = sensor
        self.info = info
        self.device = device
        self.fd = device.fd  # the hot loop reads it directly (see EvdevReader.__iter__)
        self.acc = acc
        self.grabbed = grabbed


class EvdevReader(SourceBase):
    """Three (or fewer) evdev mice as one :class:`devices.source.ReportSource`.

    Besides reports and status changes it yields a :class:`estimator.records.Watermark`
    after each round of its loop (at least every ``timeout_s``): every event stamped up to
    that time has been read.

    Parameters
    ----------
    mapping : {sensor: identity}, optional
        Which mouse is which sensor (see :func:`devices.evdev_mapping.load_mapping`).
        Default: ``devices`` in order, else the first three mice by stable name.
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
        device = open_mouse(info, self.grab)
        self._accs[sensor].reset()
        dev = _Open(sensor, info, device, self._accs[sensor], self.grab)
        self._open[sensor] = dev
        self.attached[sensor] = info
        assert self._sel is not None
        self._sel.register(dev.fd, selectors.EVENT_READ, dev)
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
        release(dev.device, dev.grabbed)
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
            release(dev.device, dev.grabbed)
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
                got: list[SourceItem] = []
                self._read_ready(sel.select(timeout), watermark, got)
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

    def _read_ready(self, ready: list[tuple[selectors.SelectorKey, int]], watermark: float,
                    got: list[SourceItem]) -> None:
        """One read of each ready fd: its reports into ``got``, its raw bytes to the tap; a
        failed or empty read detaches that mouse, a byte on the self-pipe is drained."""
        tap = self.tap
        read = os.read
        read_ns = 0
        for key, _ in ready:
            dev = key.data
            if dev is None:
                try:
                    read(self._wake_r, 64)
                except BlockingIOError:
                    pass
                continue
            # One os.read of the fd python-evdev opened, not InputDevice.read(): the
            # recorder stores these bytes as they are, while read() makes an object
            # per event that the recorder must pack again (1.5-2 us more per report:
            # benchmarks/reader_cost.py --read-paths) and takes 64 events per call.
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
