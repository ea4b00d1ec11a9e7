"""The evdev reader's logic on real files and recorded-form event streams.

The parts that need a kernel (open, EVIOCSCLOCKID, EVIOCGRAB, unplug) run in the QEMU rig
(tests/test_hil_recorder.py); here: SYN_REPORT accumulation and SYN_DROPPED on event streams in the
kernel's own binary layout, discovery and classification over a sysfs tree made of real
files, the mapping file, time ordering across mice, the permission message, and our codes,
event layout and ioctl number against python-evdev and the kernel's headers.
"""

from __future__ import annotations

import ctypes
import errno
import os
import time
from pathlib import Path

import pytest
from evdev import ecodes
from evdev.ecodes import EV_KEY
from evdev.eventio import EventIO
from trimouse.devices import evdev_accumulator
from trimouse.devices.evdev_accumulator import (
    CLOCK_MONOTONIC,
    EV_REL,
    EV_SYN,
    EVENT_STRUCT,
    REL_X,
    REL_Y,
    SYN_DROPPED,
    SYN_REPORT,
    EventAccumulator,
    TimeMerger,
)
from trimouse.devices.evdev_device import (
    EVIOCSCLOCKID,
    classify_capabilities,
    open_device_fds,
    open_mouse,
)
from trimouse.devices.evdev_discovery import KEYBOARD_KEYS, DeviceInfo, list_input_devices
from trimouse.devices.evdev_mapping import format_mapping, load_mapping, resolve_mapping
from trimouse.devices.evdev_permissions import permission_message
from trimouse.estimator.errors import InputError
from trimouse.estimator.records import Report, SensorStatus

REL_WHEEL = 0x08
BTN_LEFT = 0x110


def ev(t: float, typ: int, code: int, value: int) -> bytes:
    sec = int(t)
    return EVENT_STRUCT.pack(sec, round((t - sec) * 1e6), typ, code, value)


def report(t: float, dx: int | None, dy: int | None) -> bytes:
    out = b""
    if dx is not None:
        out += ev(t, EV_REL, REL_X, dx)
    if dy is not None:
        out += ev(t, EV_REL, REL_Y, dy)
    return out + ev(t, EV_SYN, SYN_REPORT, 0)


def feed(acc: EventAccumulator, data: bytes) -> list:
    out: list = []
    acc.feed(data, out)
    return out


def test_one_report_per_syn_report_with_counts_summed():
    # GIVEN a stream as the kernel writes it: X and Y, X only, a button alone, Y twice
    stream = (
        report(10.000125, 3, -2)
        + report(10.008125, 5, None)
        + ev(10.016, EV_KEY, BTN_LEFT, 1)
        + ev(10.016, EV_SYN, SYN_REPORT, 0)
        + ev(10.024, EV_REL, REL_Y, 1)
        + ev(10.024, EV_REL, REL_Y, 2)
        + ev(10.024, EV_REL, REL_WHEEL, 1)
        + ev(10.024, EV_SYN, SYN_REPORT, 0)
    )
    acc = EventAccumulator(2)
    # WHEN it is fed in pieces cut at arbitrary event boundaries
    size = EVENT_STRUCT.size
    items = feed(acc, stream[: 3 * size]) + feed(acc, stream[3 * size :])
    # THEN each SYN_REPORT with motion is one report on the kernel's timestamp
    assert items == [
        Report(10.000125, 2, 3, -2),
        Report(10.008125, 2, 5, 0),
        Report(10.024, 2, 0, 3),
    ]
    assert acc.stats.reports == 3 and (acc.stats.sum_dx, acc.stats.sum_dy) == (8, 1)


def test_syn_dropped_discards_to_the_next_syn_report_and_counts_the_loss():
    # GIVEN a report cut by SYN_DROPPED (the kernel buffer overflowed)
    stream = (
        report(1.0, 1, 1)
        + ev(1.001, EV_REL, REL_X, 50)
        + ev(1.002, EV_SYN, SYN_DROPPED, 0)
        + ev(1.003, EV_REL, REL_X, 7)  # the tail of a broken report
        + ev(1.003, EV_SYN, SYN_REPORT, 0)
        + report(1.004, 2, 2)
    )
    acc = EventAccumulator(1)
    items = feed(acc, stream)
    # THEN the broken report is discarded whole, the loss is said, later reports are kept
    assert items[0] == Report(1.0, 1, 1, 1)
    assert isinstance(items[1], SensorStatus)
    assert (items[1].sensor, items[1].connected, items[1].dropped) == (1, True, 1)
    assert items[2] == Report(1.004, 1, 2, 2)
    assert len(items) == 3
    assert acc.stats.syn_dropped == 1
    assert (acc.stats.discarded_dx, acc.stats.discarded_dy) == (57, 0)


def test_a_partial_report_at_an_unplug_is_discarded():
    acc = EventAccumulator(3)
    assert feed(acc, ev(2.0, EV_REL, REL_X, 9)) == []
    acc.reset()
    assert feed(acc, ev(2.1, EV_SYN, SYN_REPORT, 0)) == []
    assert acc.stats.discarded_dx == 9


def test_merger_releases_in_time_order_up_to_the_watermark():
    m = TimeMerger()
    m.push([Report(1.0, 1, 1, 0), Report(1.3, 1, 1, 0)])
    m.push([Report(1.1, 2, 2, 0)])
    assert [r.t_s for r in m.release(1.2)] == [1.0, 1.1]
    m.push([Report(1.25, 3, 3, 0)])
    assert [r.t_s for r in m.release(2.0)] == [1.25, 1.3]


def test_an_item_older_than_one_released_keeps_order_and_is_counted():
    from trimouse.devices.evdev_accumulator import SensorStats

    stats = {1: SensorStats(), 2: SensorStats()}
    m = TimeMerger(stats)
    m.push([Report(1.0, 1, 1, 0)])
    m.release(1.0)
    m.push([Report(0.9, 2, 5, 0)])
    assert m.flush() == [Report(1.0, 2, 5, 0)]
    assert stats[2].late == 1


# --- discovery over a sysfs tree of real files -------------------------------------------


def _bitmap(bits: list[int]) -> str:
    value = 0
    for b in bits:
        value |= 1 << b
    words = []
    while value:
        words.append(f"{value & (2**64 - 1):x}")
        value >>= 64
    return " ".join(reversed(words)) or "0"


def _device(
    root: Path,
    event: str,
    name: str,
    *,
    ev: list[int],
    key: list[int],
    rel: list[int],
    phys: str,
    uniq: str = "",
    topo: str = "usb1/1-1/1-1:1.0",
) -> None:
    real = root / "sys/devices/pci0000:00/0000:00:14.0" / topo / "0003:046D:C077.0001/input"
    inp = real / f"input{event[5:]}"
    (inp / "capabilities").mkdir(parents=True)
    (inp / "id").mkdir()
    (inp / "name").write_text(name + "\n")
    (inp / "phys").write_text(phys + "\n")
    (inp / "uniq").write_text(uniq + "\n")
    for f, v in (("vendor", "046d"), ("product", "c077"), ("bustype", "0003")):
        (inp / "id" / f).write_text(v + "\n")
    (inp / "capabilities" / "ev").write_text(_bitmap(ev) + "\n")
    (inp / "capabilities" / "key").write_text(_bitmap(key) + "\n")
    (inp / "capabilities" / "rel").write_text(_bitmap(rel) + "\n")
    cls = root / "sys/class/input" / event
    cls.mkdir(parents=True)
    os.symlink(inp, cls / "device")


@pytest.fixture()
def tree(tmp_path: Path) -> Path:
    mouse = dict(
        ev=[EV_SYN, EV_KEY, EV_REL],
        key=[BTN_LEFT, BTN_LEFT + 1, BTN_LEFT + 2],
        rel=[REL_X, REL_Y, REL_WHEEL],
    )
    _device(
        tmp_path,
        "event3",
        "Logitech USB Optical Mouse",
        phys="usb-0000:00:14.0-1/input0",
        topo="usb1/1-1/1-1:1.0",
        **mouse,
    )
    _device(
        tmp_path,
        "event5",
        "Logitech USB Optical Mouse",
        phys="usb-0000:00:14.0-2/input0",
        uniq="SER2",
        topo="usb1/1-2/1-2:1.0",
        **mouse,
    )
    _device(
        tmp_path,
        "event4",
        "Some Keyboard",
        ev=[EV_SYN, EV_KEY, EV_REL],
        key=list(range(1, 60)),
        rel=[REL_X, REL_Y],
        phys="usb-0000:00:14.0-3/input0",
        topo="usb1/1-3/1-3:1.0",
    )
    _device(
        tmp_path,
        "event6",
        "Volume Knob",
        ev=[EV_SYN, EV_REL],
        key=[],
        rel=[REL_WHEEL],
        phys="usb-0000:00:14.0-4/input0",
        topo="usb1/1-4/1-4:1.0",
    )
    _device(
        tmp_path,
        "event10",
        "Power Button",
        ev=[EV_SYN, EV_KEY],
        key=[116],
        rel=[],
        phys="PNP0C0C/button/input0",
        topo="usb1/1-5/1-5:1.0",
    )
    by_path = tmp_path / "dev/input/by-path"
    by_path.mkdir(parents=True)
    os.symlink("../event3", by_path / "pci-0000:00:14.0-usb-0:1:1.0-event-mouse")
    return tmp_path


def test_mice_are_found_by_capability_and_every_other_device_has_a_reason(tree: Path):
    devices = list_input_devices(tree / "sys", tree / "dev")
    by_event = {d.event: d for d in devices}
    assert [d.event for d in devices] == ["event3", "event4", "event5", "event6", "event10"]
    assert [d.event for d in devices if d.is_mouse] == ["event3", "event5"]
    assert "keyboard keys" in by_event["event4"].reason  # a keyboard with REL axes too
    assert "never opened" in by_event["event4"].reason
    assert "REL_X" in by_event["event6"].reason
    assert "EV_REL" in by_event["event10"].reason
    m3, m5 = by_event["event3"], by_event["event5"]
    assert m3.by_path.endswith("pci-0000:00:14.0-usb-0:1:1.0-event-mouse")
    assert m3.stable_name == m3.by_path  # no uniq: the by-path link
    assert m5.stable_name == "SER2"
    assert m3.topology.endswith("usb1/1-1/1-1:1.0")  # not the changing HID / input ids


def test_mapping_by_identity_and_ambiguity(tree: Path):
    mice = [d for d in list_input_devices(tree / "sys", tree / "dev") if d.is_mouse]
    present, wanted = resolve_mapping({1: "SER2", 2: "usb-0000:00:14.0-1/input0", 3: "gone"}, mice)
    assert {s: d.event for s, d in present.items()} == {1: "event5", 2: "event3"}
    assert wanted[3] == "gone"
    twin = mice[1].__class__(
        **{
            **{f: getattr(mice[1], f) for f in mice[1].__slots__},
            "node": "/dev/input/event9",
            "event": "event9",
        }
    )
    with pytest.raises(InputError, match="matches 2 mice"):
        resolve_mapping({1: "SER2"}, [*mice, twin])  # two mice with the same serial


def test_mapping_file_round_trip_and_refusals(tmp_path: Path):
    path = tmp_path / "m.toml"
    path.write_text(format_mapping({1: "M3", 2: 'we"ird\\id', 3: "usb-0000:00:14.0-1/input0"}))
    assert load_mapping(path) == {1: "M3", 2: 'we"ird\\id', 3: "usb-0000:00:14.0-1/input0"}
    for text, match in [
        ('[sensors]\n4 = "x"\n', "sensors.4: sensor must be 1, 2 or 3"),
        ('[sensors]\n1 = "x"\n2 = "x"\n', "same identity"),
        ('[sensor]\n1 = "x"\n', "unknown key"),
        ("[sensors]\n1 = 5\n", "non-empty string"),
        ("[sensors\n", "not valid TOML"),
    ]:
        path.write_text(text)
        with pytest.raises(InputError, match=match):
            load_mapping(path)


def test_permission_message_names_node_group_mode_membership_and_rule(tmp_path: Path):
    node = tmp_path / "event7"
    node.write_bytes(b"")
    os.chmod(node, 0o640)
    msg = permission_message(str(node))
    assert "mode 0640" in msg and "in group" in msg
    assert "70-trimouse.rules" in msg and "udevadm" in msg
    assert "\n" not in msg
    rule = Path(__file__).resolve().parents[2] / "devices/udev/70-trimouse.rules"
    assert 'ENV{ID_INPUT_KEYBOARD}!="1"' in rule.read_text()


# --- our codes, layout and ioctl against python-evdev and the kernel -----------------------


def test_the_codes_the_accumulator_filters_on_are_python_evdevs():
    for name in ("EV_SYN", "EV_REL", "SYN_REPORT", "SYN_DROPPED", "REL_X", "REL_Y"):
        assert getattr(evdev_accumulator, name) == getattr(ecodes, name), name
    assert EV_KEY == ecodes.EV_KEY
    assert CLOCK_MONOTONIC == time.CLOCK_MONOTONIC == 1  # linux/time.h


def test_keyboard_keys_are_the_digits_letters_enter_and_space_of_the_kernel():
    # linux/input-event-codes.h: KEY_1..KEY_0 2-11, KEY_Q..KEY_P 16-25, KEY_ENTER 28,
    # KEY_A..KEY_L 30-38, KEY_Z..KEY_M 44-50, KEY_SPACE 57
    rows = [*range(2, 12), *range(16, 26), 28, *range(30, 39), *range(44, 51), 57]
    assert KEYBOARD_KEYS == frozenset(rows)


def test_eviocsclockid_is_iow_e_0xa0_int():
    # linux/ioctl.h (asm-generic): dir << 30 | size << 16 | type << 8 | nr, _IOC_WRITE = 1
    iow = 1 << 30 | ctypes.sizeof(ctypes.c_int) << 16 | ord("E") << 8 | 0xA0
    assert EVIOCSCLOCKID == iow == 0x400445A0


def test_python_evdev_reads_our_event_layout_back_event_for_event():
    # GIVEN a stream packed with our layout, written to a pipe
    stream = report(10.000125, 3, -2) + ev(10.5, EV_KEY, 0x110, 1) + report(4096.25, -7, 1 << 20)
    read_fd, write_fd = os.pipe()
    try:
        os.write(write_fd, stream)

        class PipeEvents(EventIO):  # python-evdev's reader (InputDevice.read) on any fd
            def __init__(self, fd: int) -> None:
                self.fd = fd

        # WHEN python-evdev's C reader (struct input_event of the kernel headers) reads it
        events = list(PipeEvents(read_fd).read())
    finally:
        os.close(read_fd)
        os.close(write_fd)
    # THEN every field is what we packed, and the accumulator reads the same counts
    theirs = [(e.sec, e.usec, e.type, e.code, e.value) for e in events]
    assert theirs == list(EVENT_STRUCT.iter_unpack(stream))
    assert len(theirs) == len(stream) // EVENT_STRUCT.size == 7
    assert feed(EventAccumulator(1), stream) == [
        Report(10.000125, 1, 3, -2),
        Report(4096.25, 1, -7, 1 << 20),
    ]


def test_capabilities_on_the_fd_are_judged_by_the_sysfs_rule():
    mouse = {ecodes.EV_SYN: [0], ecodes.EV_KEY: [0x110, 0x111], ecodes.EV_REL: [0, 1, 8]}
    assert classify_capabilities(mouse) == (True, "")
    keyboard_with_axes = {**mouse, ecodes.EV_KEY: [0x110, ecodes.KEY_A]}
    ok, reason = classify_capabilities(keyboard_with_axes)
    assert not ok and "keyboard keys" in reason
    knob = {ecodes.EV_SYN: [0], ecodes.EV_REL: [ecodes.REL_WHEEL]}
    assert classify_capabilities(knob)[0] is False


def test_a_node_that_is_not_an_input_device_is_refused_and_left_closed(tmp_path: Path):
    node = tmp_path / "event9"
    node.write_bytes(b"")
    info = DeviceInfo(str(node), "event9", "x", "", "", "", "", "", "", is_mouse=True)
    with pytest.raises(OSError) as refused:
        open_mouse(info, grab=True)
    assert refused.value.errno == errno.ENOTTY  # python-evdev's first ioctl on a plain file
    del refused  # its traceback holds the half-made device
    assert str(node) not in open_device_fds()
