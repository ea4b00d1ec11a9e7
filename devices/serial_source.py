"""Serial report source: ADNS-3080 sensors read over SPI by a microcontroller.

The thesis proposes a board that reads the three optical sensors directly (ADNS-3080:
motion counts and SQUAL, the surface quality) and streams them to the computer. This is
the host side: a documented line protocol read with pyserial, behind the same
:class:`devices.source.ReportSource` interface as the evdev mice.

Line protocol, version 1
------------------------
ASCII lines ending in ``\\n`` (a ``\\r`` before it is ignored), fields separated by one
space, integers in decimal::

    H <proto> <firmware> <clock_hz> [<period_us>]   hello: protocol version (1), firmware
                                                    version (no spaces), tick rate of <t>,
                                                    and optionally the sensors' read period
    R <t> <sensor> <dx> <dy> <squal>                 one report: the counts of <sensor> (1-3)
                                                    accumulated since its previous R line
    S <t> <sensor> up|down [reason ...]              a sensor lost (SPI/product-id failure,
                                                    lift-off) or back
    # anything                                       a log line, ignored

- ``<t>`` is the microcontroller's clock in ticks of ``1/clock_hz`` s, an unsigned 32-bit
  counter that may wrap (it is unwrapped here; 2**32 us is 71 min), non-decreasing over
  the stream. Reports are yielded with ``t_s = ticks / clock_hz`` (a monotonic clock; the
  origin is the board's boot).
- ``<dx> <dy>``: counts as the sensor gives them (ADNS-3080 DELTA_X / DELTA_Y summed by the
  board), within +-32767. ``<squal>``: 0-255 (the last SQUAL read in the window).
- Optional checksum on any line: ``*HH`` at the end, HH = XOR of every byte before the
  ``*``, two hex digits (as NMEA 0183). A line whose checksum fails, or that does not parse,
  is dropped and counted (:attr:`SerialSource.bad_lines`); if its sensor field can be read,
  a ``SensorStatus(connected=True, dropped=1)`` says that a report of that sensor was lost.
- The board sends ``H`` at boot; lines before the first ``H`` are ignored (boot noise), and
  no ``H`` within ``hello_timeout_s`` is an error. A new ``H`` later (the board reset)
  restarts the clock unwrapping from the new value; its time base must stay monotonic,
  else the stream is refused.
- A time that goes backwards (other than a wrap) is refused: :class:`InputError` naming
  the port and line.

Example (1 MHz clock, sensors read every 1 ms)::

    H 1 adns3080-board-0.3 1000000 1000
    R 1001000 1 3 -2 112
    R 1001012 2 0 1 98*4C
    S 1002000 3 down lift-off
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from trimouse.devices.source import SourceBase
from trimouse.estimator.errors import InputError
from trimouse.estimator.records import Report, SensorStatus, SourceItem

PROTOCOL_VERSION = 1
MAX_COUNT = 32767
WRAP = 1 << 32


def checksum(body: str) -> str:
    """The two-hex-digit XOR checksum of a line's body (the part before ``*``)."""
    value = 0
    for byte in body.encode("ascii", "replace"):
        value ^= byte
    return f"{value:02X}"


def format_line(*fields: object, with_checksum: bool = False) -> bytes:
    """A protocol line (for firmware authors' tests and the simulator)."""
    body = " ".join(str(f) for f in fields)
    if with_checksum:
        body += "*" + checksum(body)
    return (body + "\n").encode("ascii")


@dataclass
class Hello:
    protocol: int
    firmware: str
    clock_hz: float
    period_s: float | None


@dataclass
class SerialStats:
    lines: int = 0
    bad_lines: int = 0
    bad_checksum: int = 0
    reports: dict[int, int] = field(default_factory=lambda: {1: 0, 2: 0, 3: 0})
    squal_last: dict[int, int] = field(default_factory=dict)
    squal_min: dict[int, int] = field(default_factory=dict)
    last_error: str = ""


class SerialSource(SourceBase):
    """Reports from the microcontroller board over a serial port.

    Parameters
    ----------
    port : str
        Device (``/dev/ttyACM0``) or pyserial URL (``socket://host:port``, ``loop://``).
    baudrate : int
        Ignored by USB CDC boards; 921600 by default.
    hello_timeout_s : float
        How long to wait for the board's ``H`` line (default 3 s).
    duration_s : float, optional
        Stop by itself after this long.
    serial : object, optional
        An open pyserial-like object to read from instead of opening ``port``.
    """

    def __init__(
        self,
        port: str,
        baudrate: int = 921600,
        *,
        hello_timeout_s: float = 3.0,
        read_timeout_s: float = 0.1,
        duration_s: float | None = None,
        serial: Any = None,
    ) -> None:
        self.port = port
        self.baudrate = baudrate
        self.hello_timeout_s = hello_timeout_s
        self.read_timeout_s = read_timeout_s
        self.duration_s = duration_s
        self._serial = serial
        self._own = serial is None
        self._stop = False
        self.hello: Hello | None = None
        self.stats = SerialStats()
        self.report_interval_s = (None, None, None)
        self._base = 0  # unwrapped ticks of the last wrap
        self._last_raw: int | None = None
        self._last_ticks = -1

    # -- lifecycle --------------------------------------------------------------------------
    def open(self) -> SerialSource:
        if self._serial is None:
            import serial  # pyserial

            try:
                self._serial = serial.serial_for_url(
                    self.port, baudrate=self.baudrate, timeout=self.read_timeout_s
                )
            except serial.SerialException as err:
                raise InputError(self.port, f"cannot open serial port ({err})") from None
        return self

    def stop(self) -> None:
        self._stop = True
        cancel = getattr(self._serial, "cancel_read", None)
        if cancel is not None:
            try:
                cancel()
            except Exception:
                pass

    def close(self) -> None:
        self._stop = True
        if self._serial is not None and self._own:
            try:
                self._serial.close()
            finally:
                self._serial = None

    def __enter__(self) -> SerialSource:
        return self.open()

    # -- reading ------------------------------------------------------------------------------
    def _lines(self) -> Iterator[tuple[int, str]]:
        ser = self._serial
        buf = b""
        number = 0
        start = time.monotonic()
        deadline = start + self.duration_s if self.duration_s is not None else float("inf")
        while not self._stop and time.monotonic() < deadline:
            if self.hello is None and time.monotonic() - start > self.hello_timeout_s:
                raise InputError(
                    self.port,
                    f"no hello line 'H ...' within "
                    f"{self.hello_timeout_s:g} s (is the board running?)",
                )
            try:
                chunk = ser.read(max(1, getattr(ser, "in_waiting", 0) or 0))
            except Exception as err:
                raise InputError(self.port, f"serial read failed ({err})") from None
            if not chunk:
                continue
            buf += chunk
            if b"\n" not in chunk:
                continue
            *lines, buf = buf.split(b"\n")
            for raw in lines:
                number += 1
                yield number, raw.rstrip(b"\r").decode("ascii", "replace")

    def __iter__(self) -> Iterator[SourceItem]:
        self.open()
        try:
            for number, line in self._lines():
                item = self._parse(number, line)
                if item is not None:
                    yield item
        finally:
            self.close()

    def _bad(self, line: str, why: str, sensor_text: str | None) -> SourceItem | None:
        self.stats.bad_lines += 1
        self.stats.last_error = f"{why}: {line[:60]!r}"
        if self.hello is not None and sensor_text in ("1", "2", "3") and self._last_ticks >= 0:
            assert sensor_text is not None
            return SensorStatus(
                self._last_ticks / self.hello.clock_hz,
                int(sensor_text),
                True,
                1,
                f"bad line from the board ({why})",
            )
        return None

    def _time(self, raw_text: str, number: int) -> float:
        assert self.hello is not None
        raw = int(raw_text)
        if raw < 0 or raw >= WRAP:
            raise ValueError("time outside 0..2**32-1")
        if self._last_raw is not None and raw < self._last_raw:
            if self._last_raw - raw > WRAP // 2:
                self._base += WRAP
            else:
                raise InputError(
                    self.port,
                    f"time goes backwards ({self._last_raw} -> {raw})",
                    line=number,
                    field="t",
                )
        self._last_raw = raw
        self._last_ticks = self._base + raw
        return self._last_ticks / self.hello.clock_hz

    def _parse(self, number: int, line: str) -> SourceItem | None:
        self.stats.lines += 1
        if not line or line.startswith("#"):
            return None
        fields = line.split(" ")
        if "*" in line:
            body, _, given = line.rpartition("*")
            fields = body.split(" ")
            if checksum(body) != given.strip().upper():
                self.stats.bad_checksum += 1
                return self._bad(line, "checksum", fields[2] if len(fields) > 2 else None)
            line = body
        kind = fields[0]
        if kind == "H":
            return self._hello(number, fields)
        if self.hello is None:
            return None  # boot noise before the hello
        try:
            if kind == "R":
                if len(fields) != 6:
                    raise ValueError(f"R needs 5 fields, got {len(fields) - 1}")
                sensor, dx, dy, squal = (int(f) for f in fields[2:6])
                if sensor not in (1, 2, 3):
                    raise ValueError(f"sensor {sensor} outside 1-3")
                if abs(dx) > MAX_COUNT or abs(dy) > MAX_COUNT:
                    raise ValueError(f"count beyond +-{MAX_COUNT}")
                if not 0 <= squal <= 255:
                    raise ValueError(f"squal {squal} outside 0-255")
                t_s = self._time(fields[1], number)
                self.stats.reports[sensor] += 1
                self.stats.squal_last[sensor] = squal
                self.stats.squal_min[sensor] = min(squal, self.stats.squal_min.get(sensor, 255))
                return Report(t_s, sensor, dx, dy)
            if kind == "S":
                if len(fields) < 4 or fields[3] not in ("up", "down"):
                    raise ValueError("S needs <t> <sensor> up|down")
                sensor = int(fields[2])
                if sensor not in (1, 2, 3):
                    raise ValueError(f"sensor {sensor} outside 1-3")
                t_s = self._time(fields[1], number)
                return SensorStatus(
                    t_s,
                    sensor,
                    fields[3] == "up",
                    0,
                    " ".join(fields[4:]) or f"board says {fields[3]}",
                )
            raise ValueError(f"unknown line type {kind!r}")
        except InputError:
            raise
        except ValueError as err:
            return self._bad(line, str(err), fields[2] if len(fields) > 2 else None)

    def _hello(self, number: int, fields: list[str]) -> None:
        try:
            if len(fields) not in (4, 5):
                raise ValueError("H needs <proto> <firmware> <clock_hz> [<period_us>]")
            proto = int(fields[1])
            clock_hz = float(fields[3])
            if not clock_hz > 0:
                raise ValueError("clock_hz must be positive")
            period = int(fields[4]) * 1e-6 if len(fields) == 5 else None
        except ValueError as err:
            raise InputError(self.port, f"bad hello: {err}", line=number) from None
        if proto != PROTOCOL_VERSION:
            raise InputError(
                self.port,
                f"protocol version {proto}, this reader speaks {PROTOCOL_VERSION}",
                line=number,
                field="H",
            )
        previous = self.hello
        self.hello = Hello(proto, fields[2], clock_hz, period)
        if period is not None:
            self.report_interval_s = (period, period, period)
        if previous is not None:  # the board restarted: its clock starts again
            last_s = self._last_ticks / previous.clock_hz if self._last_ticks >= 0 else 0.0
            self._base = int(round(last_s * clock_hz))
            self._last_raw = None
        return None
