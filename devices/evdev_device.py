"""One mouse's evdev node: opened, checked, clocked and grabbed with python-evdev, released.

:func:`open_mouse` opens a node that the sysfs pre-screen
(:mod:`devices.evdev_discovery`) has classified as a mouse, read-only
(``evdev.InputDevice(node, readonly=True)``), checks its capabilities again on the fd
(closing at once on a mismatch, against a node swapped between scan and open), sets its
clock to ``CLOCK_MONOTONIC`` with ``EVIOCSCLOCKID`` (python-evdev does not wrap it) so the
kernel's event timestamps share :func:`time.monotonic`'s clock, then grabs it (the cursor
does not move). :func:`release` ungrabs and closes it on every path.
"""

from __future__ import annotations

import errno
import fcntl
import os
import struct
from collections.abc import Iterable, Mapping, Sequence

from evdev import InputDevice, ecodes
from trimouse.devices.evdev_accumulator import CLOCK_MONOTONIC
from trimouse.devices.evdev_discovery import DeviceInfo, classify, list_mice
from trimouse.devices.evdev_permissions import permission_message
from trimouse.estimator.errors import InputError


def _iow(kind: str, nr: int, size: int) -> int:
    """``_IOW(kind, nr, size)`` in the asm-generic ioctl layout (x86, arm, riscv; powerpc,
    mips and sparc lay the bits out otherwise)."""
    write = 1
    return (write << 30) | (size << 16) | (ord(kind) << 8) | nr


#: ``EVIOCSCLOCKID``: ``_IOW('E', 0xa0, int)`` from linux/input.h.
EVIOCSCLOCKID = _iow("E", 0xA0, struct.calcsize("@i"))


def _bits(codes: Iterable[int]) -> int:
    value = 0
    for code in codes:
        value |= 1 << code
    return value


def classify_capabilities(caps: Mapping[int, Sequence[int]]) -> tuple[bool, str]:
    """(is a mouse, why not) from ``InputDevice.capabilities(absinfo=False)``, by the same
    rule as the sysfs pre-screen."""
    return classify(
        _bits(caps), _bits(caps.get(ecodes.EV_KEY, ())), _bits(caps.get(ecodes.EV_REL, ()))
    )


def open_mouse(info: DeviceInfo, grab: bool) -> InputDevice:
    """Open a mouse read-only, verify on the fd that it is a mouse without keyboard keys, set
    the monotonic clock, grab it. Raises InputError (permission, wrong device, grabbed by
    another process) or OSError (gone)."""
    try:
        device = InputDevice(info.node, readonly=True)
    except PermissionError:
        raise InputError(info.node, permission_message(info.node)) from None
    try:
        ok, reason = classify_capabilities(device.capabilities(absinfo=False))
        if not ok:
            raise InputError(info.node, f"on open (node changed?): {reason}; closed, not read")
        fcntl.ioctl(device.fd, EVIOCSCLOCKID, struct.pack("@i", CLOCK_MONOTONIC))
        if grab:
            try:
                device.grab()
            except OSError as err:
                if err.errno == errno.EBUSY:
                    raise InputError(
                        info.node,
                        "already grabbed by another process (is another trimouse running?)",
                    ) from None
                raise
        return device
    except BaseException:
        device.close()
        raise


def release(device: InputDevice, grabbed: bool) -> None:
    """Ungrab (when grabbed) and close; a device already gone is closed all the same."""
    if grabbed:
        try:
            device.ungrab()
        except OSError:
            pass  # the device is gone; closing releases the grab anyway
    try:
        device.close()
    except OSError:
        pass


def can_grab_all(mice: Sequence[DeviceInfo] | None = None) -> dict[str, str]:
    """Try to grab every mouse (then release it): ``{node: "ok" | error name}``. A mouse
    still grabbed by another process gives ``EBUSY``."""
    result: dict[str, str] = {}
    for info in mice if mice is not None else list_mice():
        try:
            device = InputDevice(info.node, readonly=True)
        except OSError as err:
            result[info.node] = errno.errorcode.get(err.errno or 0, str(err))
            continue
        try:
            device.grab()
            device.ungrab()
            result[info.node] = "ok"
        except OSError as err:
            result[info.node] = errno.errorcode.get(err.errno or 0, str(err))
        finally:
            device.close()
    return result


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
