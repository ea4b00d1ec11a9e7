"""Which mouse is which sensor: the mapping file (written by ``trimouse identify``) and its
resolution against the mice present.

A mapping ``{sensor: identity}`` assigns sensors 1-3; an identity string matches a device
when it equals its uniq, phys, by-path or by-id link (full path or name), topology, or
``eventN``/node (:meth:`devices.evdev_discovery.DeviceInfo.matches`).
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from trimouse.devices.evdev_discovery import DeviceInfo
from trimouse.estimator.errors import InputError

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
