"""Which evdev nodes are mice, found through sysfs before anything is opened.

A device is a mouse when its ``capabilities/ev`` has ``EV_REL`` and ``capabilities/rel`` has
``REL_X`` and ``REL_Y``. A device whose ``capabilities/key`` holds keys of a keyboard
(letters, digits, Enter, Space) is left out and its node is **never opened** (a keystroke
recorder is a security hole): python-evdev learns capabilities only by opening the node, so
this pre-screen reads sysfs itself. Every device left out gets its reason
(:func:`list_input_devices`).

Identity is stable: ``uniq`` (the USB serial), ``phys`` (the port path, stable across a
replug), the ``/dev/input/by-path`` / ``by-id`` links where udev made them, and the sysfs
topology; never the ``eventN`` number (it changes).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from evdev import ecodes

#: Keys that only a keyboard has: the digits, the letters, Enter and Space. A device with any
#: of them is never opened.
KEYBOARD_KEYS: frozenset[int] = frozenset(
    ecodes.ecodes[f"KEY_{name}"]
    for name in [*"1234567890ABCDEFGHIJKLMNOPQRSTUVWXYZ", "ENTER", "SPACE"]
)

_HID_ID = re.compile(r"^[0-9A-Fa-f]{4}:[0-9A-Fa-f]{4}:[0-9A-Fa-f]{4}\.[0-9A-Fa-f]{4}$")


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


def classify(ev: int, key: int, rel: int) -> tuple[bool, str]:
    """(is a mouse, why not) from the capability bitmaps of event types, keys and relative
    axes (bit ``n`` set: code ``n`` supported)."""
    keyboard = sorted(k for k in KEYBOARD_KEYS if key >> k & 1)
    if keyboard:
        return False, f"has keyboard keys (codes {keyboard[:4]}...): never opened"
    if not ev >> ecodes.EV_REL & 1:
        return False, "no relative axes (EV_REL): not a mouse"
    if not (rel >> ecodes.REL_X & 1 and rel >> ecodes.REL_Y & 1):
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
            ok, reason = classify(ev, key, rel)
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
    """The mice among :func:`list_input_devices`."""
    return [d for d in list_input_devices(sys_root, dev_root) if d.is_mouse]
