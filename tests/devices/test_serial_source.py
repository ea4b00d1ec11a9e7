"""The serial source over a real pseudo-terminal pair (os.openpty) read by pyserial."""

from __future__ import annotations

import os
import threading
import time

import pytest
from trimouse.devices.serial_source import SerialSource, checksum, format_line
from trimouse.estimator.errors import InputError
from trimouse.estimator.records import Report, SensorStatus


@pytest.fixture()
def pty_pair():
    master, slave = os.openpty()
    port = os.ttyname(slave)
    yield master, port
    os.close(master)
    os.close(slave)


def _feed(master: int, lines: list[bytes], delay_s: float = 0.0) -> threading.Thread:
    def run() -> None:
        for line in lines:
            os.write(master, line)
            if delay_s:
                time.sleep(delay_s)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def _read_all(
    port: str, master: int, lines: list[bytes], n_items: int, delay_s: float = 0.0
) -> tuple[list, SerialSource]:
    """Open the port (pyserial flushes its input on open), then the board starts talking."""
    items = []
    with SerialSource(port, hello_timeout_s=2.0, duration_s=5.0) as source:
        _feed(master, lines, delay_s)
        for item in source:
            items.append(item)
            if len(items) >= n_items:
                break
    return items, source


def test_reports_and_status_come_through_a_real_pty(pty_pair):
    # GIVEN a board that says hello, then streams reports (one with a checksum) and a status
    master, port = pty_pair
    lines = [
        b"boot noise before the hello\n",
        format_line("H", 1, "fw-0.3", 1_000_000, 1000),
        format_line("R", 1_001_000, 1, 3, -2, 112),
        format_line("R", 1_001_012, 2, 0, 1, 98, with_checksum=True),
        b"# a log line\r\n",
        format_line("S", 1_002_000, 3, "down", "lift-off"),
        format_line("R", 1_003_000, 3, -7, 4, 40),
    ]
    # WHEN it is read through pyserial
    items, source = _read_all(port, master, lines, 4, delay_s=0.01)
    # THEN every report and status is there with the board's time in seconds
    assert items == [
        Report(1.001, 1, 3, -2),
        Report(1.001012, 2, 0, 1),
        SensorStatus(1.002, 3, False, 0, "lift-off"),
        Report(1.003, 3, -7, 4),
    ]
    assert source.hello is not None and source.hello.firmware == "fw-0.3"
    assert source.report_interval_s == (0.001, 0.001, 0.001)
    assert source.stats.squal_last == {1: 112, 2: 98, 3: 40}
    assert source.stats.bad_lines == 0


def test_a_bad_checksum_is_dropped_counted_and_reported(pty_pair):
    master, port = pty_pair
    good = "R 2000 2 5 5 100"
    items, source = _read_all(
        port,
        master,
        [
            format_line("H", 1, "fw", 1000),
            f"{good}*{'00' if checksum(good) != '00' else '01'}\n".encode(),
            format_line("R", 3000, 1, 1, 1, 100),
        ],
        1,
    )
    # the bad line names sensor 2, but no time has been seen yet: counted, not reported
    assert items[0] == Report(3.0, 1, 1, 1)
    assert source.stats.bad_checksum == 1 and source.stats.bad_lines == 1


def test_the_clock_unwraps_at_2_32(pty_pair):
    master, port = pty_pair
    items, _ = _read_all(
        port,
        master,
        [
            format_line("H", 1, "fw", 1_000_000),
            format_line("R", 2**32 - 500, 1, 1, 0, 90),
            format_line("R", 500, 1, 1, 0, 90),
        ],
        2,
    )
    assert [i.t_s for i in items] == [
        pytest.approx((2**32 - 500) / 1e6),
        pytest.approx((2**32 + 500) / 1e6),
    ]


def test_time_going_backwards_is_refused_with_the_line(pty_pair):
    master, port = pty_pair
    lines = [
        format_line("H", 1, "fw", 1000),
        format_line("R", 5000, 1, 1, 0, 90),
        format_line("R", 4000, 1, 1, 0, 90),
    ]
    with pytest.raises(InputError, match=r":3: t: time goes backwards"):
        _read_all(port, master, lines, 3)


def test_no_hello_is_a_clear_error(pty_pair):
    master, port = pty_pair
    with pytest.raises(InputError, match="no hello line"):
        with SerialSource(port, hello_timeout_s=0.3) as source:
            _feed(master, [format_line("R", 1, 1, 0, 0, 0)])
            list(source)


def test_a_wrong_protocol_version_is_refused(pty_pair):
    master, port = pty_pair
    with pytest.raises(InputError, match="protocol version 2"):
        _read_all(port, master, [format_line("H", 2, "fw", 1000)], 1)


def test_stop_ends_the_loop_from_another_thread(pty_pair):
    master, port = pty_pair
    source = SerialSource(port)
    timer = threading.Timer(0.3, source.stop)
    t0 = time.monotonic()
    with source:
        _feed(master, [format_line("H", 1, "fw", 1000)])
        timer.start()
        assert list(source) == []
    assert time.monotonic() - t0 < 2.0


def test_a_missing_port_is_input_error():
    with pytest.raises(InputError, match="cannot open serial port"):
        with SerialSource("/dev/does-not-exist-trimouse") as source:
            list(source)
