"""Host side of the HIL rig: boots a QEMU (TCG) guest with three USB mice and a USB
keyboard, talks QMP to drive the mice, and RPC (:mod:`tests.hil.guest_agent`) to run things
in the guest.

The guest is the Debian 12 kernel with a busybox initramfs (``tests/hil/setup.sh`` builds
both into ``tests/hil/cache``); it mounts the host's ``/`` read-only over virtio-9p and
``workdir`` writable, so it runs this very checkout with the project's venv.

Mice are ``usb-mouse`` on an xHCI controller (the real usbhid path; 8 ms polling, motion
coalesced, totals exact), ``serial=M1..M3`` (evdev ``uniq``), qdev ids ``mouse1..3``; the
keyboard is ``usb-kbd`` (id ``kbd``), which trimouse must never open. QEMU 7.2's usb-mouse
has no display binding, so motion goes to one mouse by HMP ``mouse_set INDEX`` and then QMP
``input-send-event``; the index of each mouse is found by sending one count and asking the
guest which device saw it (:meth:`Rig.map_mouse_indexes`).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
CACHE = Path(os.environ.get("TRIMOUSE_HIL_CACHE", HERE / "cache"))


def missing_prerequisite() -> str | None:
    """Why the rig cannot run here (None when it can)."""
    if shutil.which("qemu-system-x86_64") is None:
        return "qemu-system-x86_64 not installed (run tests/hil/setup.sh)"
    for f in ("vmlinuz", "initrd.gz"):
        if not (CACHE / f).is_file():
            return f"kernel cache missing: {CACHE / f} (run tests/hil/setup.sh)"
    return None


class QMP:
    """Minimal QMP client over a unix socket (no dependencies)."""

    def __init__(self, path: Path, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.socket(socket.AF_UNIX)
                self.sock.connect(str(path))
                break
            except OSError:
                self.sock.close()
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.file = self.sock.makefile("rwb", buffering=0)
        self.events: list[dict] = []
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


class Agent:
    """JSON-lines RPC to the guest agent over the guest's second serial port."""

    def __init__(self, path: Path, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.socket(socket.AF_UNIX)
                self.sock.connect(str(path))
                break
            except OSError:
                self.sock.close()
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self._next = 1
        self._replies: dict[int, dict] = {}
        self._cv = threading.Condition()
        self._closed = False
        threading.Thread(target=self._reader, daemon=True).start()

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


class Rig:
    """One guest boot. Use as a context manager; ``workdir`` is writable from the guest."""

    MICE = ("mouse1", "mouse2", "mouse3")

    def __init__(self, workdir: Path, *, smp: int = 2, kernel_args: str = "") -> None:
        self.workdir = Path(workdir).resolve()
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.smp = smp
        self.kernel_args = kernel_args
        self.proc: subprocess.Popen | None = None
        self.qmp: QMP | None = None
        self.agent: Agent | None = None
        self.index: dict[str, int] = {}  # qdev id -> QEMU mouse index
        self._current: str | None = None
        self.boot_s = 0.0

    @staticmethod
    def mouse_device(i: int) -> str:
        return f"usb-mouse,id=mouse{i},bus=xhci.0,port={i},serial=M{i}"

    def command(self) -> list[str]:
        w = self.workdir
        cmd = [
            "qemu-system-x86_64",
            "-machine",
            "q35,accel=tcg",
            "-cpu",
            "max",
            "-m",
            "1024",
            "-smp",
            str(self.smp),
            "-nodefaults",
            "-no-user-config",
            "-display",
            "none",
            "-kernel",
            str(CACHE / "vmlinuz"),
            "-initrd",
            str(CACHE / "initrd.gz"),
            "-append",
            f"console=ttyS0 quiet loglevel=4 hilcmd={HERE / 'guest_boot.sh'} "
            f"hilout={w} {self.kernel_args}",
            "-serial",
            f"file:{w / 'console.log'}",
            "-chardev",
            f"socket,id=agent,path={w / 'agent.sock'},server=on,wait=off",
            "-device",
            "isa-serial,chardev=agent",
            "-virtfs",
            "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap",
            "-virtfs",
            f"local,path={w},mount_tag=hilout,security_model=none",
            "-device",
            "qemu-xhci,id=xhci",
        ]
        for i in (1, 2, 3):
            cmd += ["-device", self.mouse_device(i)]
        cmd += ["-device", "usb-kbd,id=kbd,bus=xhci.0,port=4"]
        cmd += ["-qmp", f"unix:{w / 'qmp.sock'},server=on,wait=off"]
        return cmd

    def __enter__(self) -> Rig:
        for s in ("agent.sock", "qmp.sock"):
            (self.workdir / s).unlink(missing_ok=True)
        t0 = time.monotonic()
        self.proc = subprocess.Popen(
            self.command(), stdout=open(self.workdir / "qemu.log", "w"), stderr=subprocess.STDOUT
        )
        try:
            self.qmp = QMP(self.workdir / "qmp.sock")
            self.agent = Agent(self.workdir / "agent.sock")
            self.agent.wait_reply(0, 180)  # the agent's hello
        except BaseException:
            self.__exit__()
            raise
        self.boot_s = time.monotonic() - t0
        return self

    def __exit__(self, *exc: object) -> None:
        if self.agent is not None:
            try:
                self.agent.send("shutdown")
            except OSError:
                pass
        if self.proc is not None:
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for c in (self.qmp, self.agent):
            if c is not None:
                try:
                    c.sock.close()
                except OSError:
                    pass

    def console(self) -> str:
        try:
            return (self.workdir / "console.log").read_text(errors="replace")
        except OSError:
            return ""

    # -- mice -----------------------------------------------------------------------------
    def map_mouse_indexes(self) -> dict[str, int]:
        """Find which QEMU mouse index drives which mouse: arm the guest's probe, send one
        count to the index, see which uniq (M1..M3 -> mouse1..3) reported it."""
        assert self.qmp is not None and self.agent is not None
        self.index = {}
        for m in self.qmp.cmd("query-mice"):  # type: ignore[union-attr]
            if "PS/2" in m["name"] or "Mouse" not in m["name"]:
                continue
            self.agent.call("probe_arm")
            wait = self.agent.send("probe_wait", timeout=3)
            self.qmp.hmp(f"mouse_set {m['index']}")
            self.qmp.cmd(
                "input-send-event", events=[{"type": "rel", "data": {"axis": "x", "value": 1}}]
            )
            hit = self.agent.wait_reply(wait, 10).get("hit")
            if hit and hit.startswith("M"):
                self.index[f"mouse{hit[1:]}"] = m["index"]
        self._current = None
        return dict(self.index)

    def inject(self, mouse: str, dx: int, dy: int) -> None:
        """Relative motion into one mouse (qdev id)."""
        assert self.qmp is not None
        if self._current != mouse:
            self.qmp.hmp(f"mouse_set {self.index[mouse]}")
            self._current = mouse
        self.qmp.cmd(
            "input-send-event",
            events=[
                {"type": "rel", "data": {"axis": "x", "value": dx}},
                {"type": "rel", "data": {"axis": "y", "value": dy}},
            ],
        )

    def unplug(self, mouse: str) -> None:
        assert self.qmp is not None
        before = {m["index"] for m in self.qmp.cmd("query-mice")}  # type: ignore[union-attr]
        self.qmp.cmd("device_del", id=mouse)
        self.qmp.wait_event("DEVICE_DELETED", device=mouse)
        self._before_replug = before
        self.index.pop(mouse, None)
        self._current = None

    def replug(self, mouse: str) -> None:
        """Plug the mouse back (same port and serial). Its new QEMU index is the one that was
        not there before (the guest's mice are grabbed by then, so it cannot be probed)."""
        assert self.qmp is not None
        i = int(mouse[-1])
        known = {m["index"] for m in self.qmp.cmd("query-mice")}  # type: ignore[union-attr]
        self.qmp.cmd(
            "device_add", driver="usb-mouse", id=mouse, bus="xhci.0", port=str(i), serial=f"M{i}"
        )
        now = {m["index"] for m in self.qmp.cmd("query-mice")}  # type: ignore[union-attr]
        new = sorted(now - known)
        if len(new) != 1:
            raise RuntimeError(f"replug {mouse}: cannot tell its index ({known} -> {now})")
        self.index[mouse] = new[0]
        self._current = None
