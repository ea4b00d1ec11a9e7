"""Connecting to the unix sockets through which QEMU exposes its monitor and the guest's
serial port."""

from __future__ import annotations

import socket
import time
from pathlib import Path


def connect_unix(path: Path, timeout_s: float) -> socket.socket:
    """Connect to a unix socket that QEMU creates when it gets to it (retry until then)."""
    deadline = time.monotonic() + timeout_s
    while True:
        sock = socket.socket(socket.AF_UNIX)
        try:
            sock.connect(str(path))
            return sock
        except OSError:
            sock.close()
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
