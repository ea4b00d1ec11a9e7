"""The files host and guest share in the rig's workdir: the sensor mapping the host writes
for trimouse in the guest, and the output of the guest's processes, which the host waits
on (the agent writes ``<name>.out`` / ``<name>.err`` of every process it spawns)."""

from __future__ import annotations

import time
from pathlib import Path

# sensor -> uniq: deliberately not in port order, so only identity can get it right
MAPPING = {1: "M3", 2: "M1", 3: "M2"}
MOUSE_OF_SENSOR = {s: f"mouse{u[1]}" for s, u in MAPPING.items()}
SENSOR_OF_MOUSE = {m: s for s, m in MOUSE_OF_SENSOR.items()}


def write_mapping(path: Path) -> Path:
    """:data:`MAPPING` as trimouse's mapping TOML."""
    path.write_text("[sensors]\n" + "".join(f'{s} = "{u}"\n' for s, u in MAPPING.items()))
    return path


def wait_for_text(path: Path, text: str, timeout_s: float) -> str:
    """Wait until ``text`` appears in the file ``path`` (a guest process's output); its
    content then."""
    deadline = time.monotonic() + timeout_s
    content = ""
    while time.monotonic() < deadline:
        try:
            content = path.read_text(errors="replace")
        except OSError:
            content = ""
        if text in content:
            return content
        time.sleep(0.05)
    raise TimeoutError(f"{text!r} not in {path} after {timeout_s} s: {content[-800:]!r}")
