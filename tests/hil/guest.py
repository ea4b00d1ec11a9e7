"""The QEMU guest's machine and its lifecycle: one boot, used as a context manager.

The machine: q35 under TCG; three ``usb-mouse`` on an xHCI controller (the real usbhid
path; 8 ms polling, motion coalesced, totals exact), ``serial=M1..M3`` (evdev ``uniq``),
qdev ids ``mouse1..3``; a ``usb-kbd`` (id ``kbd``), which trimouse must never open; the
console on a file, the guest agent on the second serial port, QMP on a unix socket, the
host's ``/`` read-only and the workdir writable over virtio-9p.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

from .agent_client import Agent
from .prerequisites import CACHE, HIL_DIR, REPO, RigUnavailable, guest_python
from .qmp import QMP

MICE = ("mouse1", "mouse2", "mouse3")  # qdev ids; mouse i is on xHCI port i, serial Mi
XHCI_BUS = "xhci.0"


def mouse_properties(mouse: str) -> dict[str, str]:
    """The qdev properties of ``mouse`` (``mouseN``), at boot as at a replug."""
    i = mouse[-1]
    return {"driver": "usb-mouse", "id": mouse, "bus": XHCI_BUS, "port": i, "serial": f"M{i}"}


def _device_option(properties: dict[str, str]) -> str:
    rest = ",".join(f"{k}={v}" for k, v in properties.items() if k != "driver")
    return f"{properties['driver']},{rest}"


def qemu_command(workdir: Path, *, smp: int, python: str, kernel_args: str) -> list[str]:
    """The QEMU command line of the rig's machine, its sockets and logs in ``workdir``."""
    w = workdir
    kernel_line = (
        f"console=ttyS0 quiet loglevel=4 hilcmd={HIL_DIR / 'guest_boot.sh'} hilrepo={REPO} "
        f"hilout={w} hilpy={python} {kernel_args}"
    )
    cmd = [
        "qemu-system-x86_64",
        "-machine", "q35,accel=tcg",
        "-cpu", "max",
        "-m", "1024",
        "-smp", str(smp),
        "-nodefaults",
        "-no-user-config",
        "-display", "none",
        "-kernel", str(CACHE / "vmlinuz"),
        "-initrd", str(CACHE / "initrd.gz"),
        "-append", kernel_line,
        "-serial", f"file:{w / 'console.log'}",
        "-chardev", f"socket,id=agent,path={w / 'agent.sock'},server=on,wait=off",
        "-device", "isa-serial,chardev=agent",
        "-virtfs",
        "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap",
        "-virtfs", f"local,path={w},mount_tag=hilout,security_model=none",
        "-device", "qemu-xhci,id=xhci",
    ]  # fmt: skip
    for mouse in MICE:
        cmd += ["-device", _device_option(mouse_properties(mouse))]
    cmd += ["-device", f"usb-kbd,id=kbd,bus={XHCI_BUS},port=4"]
    cmd += ["-qmp", f"unix:{w / 'qmp.sock'},server=on,wait=off"]
    return cmd


class Guest:
    """One guest boot: entering boots QEMU and waits for the guest agent's hello, leaving
    shuts the guest down. ``workdir`` is writable from the guest."""

    def __init__(
        self, workdir: Path, *, smp: int = 2, kernel_args: str = "", python: str | None = None
    ) -> None:
        self.python = python or guest_python()
        self.workdir = Path(workdir).resolve()
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.smp = smp
        self.kernel_args = kernel_args
        self.proc: subprocess.Popen | None = None
        self.qmp: QMP | None = None
        self.agent: Agent | None = None
        self.boot_s = 0.0

    def command(self) -> list[str]:
        return qemu_command(
            self.workdir, smp=self.smp, python=self.python, kernel_args=self.kernel_args
        )

    def __enter__(self) -> Guest:
        for s in ("agent.sock", "qmp.sock"):
            (self.workdir / s).unlink(missing_ok=True)
        t0 = time.monotonic()
        self.proc = subprocess.Popen(
            self.command(), stdout=open(self.workdir / "qemu.log", "w"), stderr=subprocess.STDOUT
        )
        try:
            self.qmp = QMP(self.workdir / "qmp.sock")
            self.agent = Agent(self.workdir / "agent.sock")
            self._await_hello(180)
        except BaseException:
            self.__exit__()
            raise
        self.boot_s = time.monotonic() - t0
        return self

    def _await_hello(self, timeout_s: float) -> None:
        """The agent's hello; a guest that stops before it fails at once, with the
        console's last lines (a missing prerequisite it names: RigUnavailable)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.agent.wait_reply(0, min(2.0, max(0.0, deadline - time.monotonic())))
                return
            except TimeoutError:
                if self.proc.poll() is not None or self.agent.closed:
                    break
                if time.monotonic() >= deadline:
                    raise
        self.proc.wait(15)
        console = self.console()
        for line in console.splitlines():
            if "missing prerequisite:" in line:
                raise RigUnavailable(line.split("missing prerequisite:", 1)[1].strip())
        tail = " | ".join(console.strip().splitlines()[-5:])
        raise RuntimeError(f"the guest stopped before its agent started: {tail}")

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
        for channel in (self.qmp, self.agent):
            if channel is not None:
                try:
                    channel.sock.close()
                except OSError:
                    pass

    def console(self) -> str:
        try:
            return (self.workdir / "console.log").read_text(errors="replace")
        except OSError:
            return ""
