"""The host's client of the guest agent (tests/hil/guest_agent.py): JSON-lines RPC over the
guest's second serial port, which QEMU exposes as a unix socket."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

from .unix_socket import connect_unix


class Agent:
    """Requests carry an id; a reader thread files each reply under its id, so that several
    requests may be outstanding at once (a ``probe_wait`` while the host injects)."""

    def __init__(self, path: Path, timeout_s: float = 60.0) -> None:
        self.sock = connect_unix(path, timeout_s)
        self._next = 1
        self._replies: dict[int, dict] = {}
        self._cv = threading.Condition()
        self._closed = False
        threading.Thread(target=self._reader, daemon=True).start()

    @property
    def closed(self) -> bool:
        """The guest closed its end (the agent stopped)."""
        return self._closed

    def _reader(self) -> None:
        buf = b""
        while True:
            try:
                chunk = self.sock.recv(65536)
            except OSError:
                chunk = b""
            if not chunk:
                with self._cv:
                    self._closed = True
                    self._cv.notify_all()
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                try:
                    msg = json.loads(line)
                except ValueError:
                    continue  # boot noise on the port
                with self._cv:
                    self._replies[msg.get("id", -1)] = msg
                    self._cv.notify_all()

    def wait_reply(self, ident: int, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while ident not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self._closed:
                    raise TimeoutError(f"agent: no reply to request {ident}")
                self._cv.wait(left)
            return self._replies.pop(ident)

    def send(self, op: str, **args: object) -> int:
        with self._cv:
            ident = self._next
            self._next += 1
        self.sock.sendall((json.dumps({"op": op, "id": ident, **args}) + "\n").encode())
        return ident

    def call(self, op: str, timeout_s: float = 60.0, **args: object) -> dict:
        reply = self.wait_reply(self.send(op, **args), timeout_s)
        if "error" in reply:
            raise RuntimeError(f"guest {op}: {reply['error']}")
        return reply
