"""A minimal client of QEMU's machine protocol (QMP) over its unix socket, without
dependencies: commands, pipelined batches of them, human-monitor lines, events."""

from __future__ import annotations

import json
import time
from pathlib import Path

from .unix_socket import connect_unix


class QMP:
    """One QMP session: the greeting and ``qmp_capabilities`` on connect; events that arrive
    between replies are kept for :meth:`wait_event`."""

    def __init__(self, path: Path, timeout_s: float = 60.0) -> None:
        self.sock = connect_unix(path, timeout_s)
        self.file = self.sock.makefile("rwb", buffering=0)
        self.events: list[dict] = []
        self.reply_times: list[float] = []  # host monotonic arrival of each pipelined reply
        self.greeting = self._read()
        self.cmd("qmp_capabilities")

    def _read(self) -> dict:
        line = self.file.readline()
        if not line:
            raise ConnectionError("QMP closed")
        return json.loads(line)

    def cmd(self, name: str, **args: object) -> object:
        msg: dict = {"execute": name}
        if args:
            msg["arguments"] = args
        self.file.write(json.dumps(msg).encode() + b"\n")
        while True:
            r = self._read()
            if "event" in r:
                self.events.append(r)
                continue
            if "error" in r:
                raise RuntimeError(f"QMP {name}: {r['error']}")
            return r.get("return")

    def pipeline(self, commands: list[tuple[str, dict]]) -> list[object]:
        """Send several commands in one write, then read their replies (in order): one round
        trip instead of one per command (QMP answers in order without OOB; QEMU throttles
        reading the socket past its queue, which is plain flow control). Each reply's
        arrival time is in :attr:`reply_times`."""
        data = b"".join(
            json.dumps({"execute": n, "arguments": a} if a else {"execute": n}).encode() + b"\n"
            for n, a in commands
        )
        self.file.write(data)
        out: list[object] = []
        errors = []
        self.reply_times = []
        while len(out) < len(commands):
            r = self._read()
            if "event" in r:
                self.events.append(r)
                continue
            if "error" in r:
                errors.append(f"{commands[len(out)][0]}: {r['error']}")
            out.append(r.get("return"))
            self.reply_times.append(time.monotonic())
        if errors:
            raise RuntimeError("QMP " + "; ".join(errors))
        return out

    def hmp(self, line: str) -> object:
        return self.cmd("human-monitor-command", **{"command-line": line})

    def wait_event(self, name: str, timeout_s: float = 20.0, **data: object) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for e in self.events:
                if e.get("event") == name and all(
                    e.get("data", {}).get(k) == v for k, v in data.items()
                ):
                    self.events.remove(e)
                    return e
            self.cmd("query-status")
            time.sleep(0.05)
        raise TimeoutError(f"no QMP event {name} {data}")

    def close(self) -> None:
        self.sock.close()
