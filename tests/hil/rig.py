"""Host side of the HIL rig: boots a QEMU (TCG) guest with three USB mice and a USB
keyboard, talks QMP to drive the mice, and RPC (:mod:`tests.hil.guest_agent`) to run things
in the guest.

The guest is the Debian 12 kernel with a busybox initramfs (``tests/hil/setup.sh`` builds
both into ``tests/hil/cache``); it mounts the host's ``/`` read-only over virtio-9p and
``workdir`` writable, so it runs this very checkout with the interpreter that runs the
tests (:func:`guest_python`), which must therefore lie where the guest sees the host.

Mice are ``usb-mouse`` on an xHCI controller (the real usbhid path; 8 ms polling, motion
coalesced, totals exact), ``serial=M1..M3`` (evdev ``uniq``), qdev ids ``mouse1..3``; the
keyboard is ``usb-kbd`` (id ``kbd``), which trimouse must never open. QEMU 7.2's usb-mouse
has no display binding, so motion goes to one mouse by HMP ``mouse_set INDEX`` and then QMP
``input-send-event``; the index of each mouse is found by sending one count and asking the
guest which device saw it (:meth:`Rig.map_mouse_indexes`).
"""

from __future__ import annotations

import gc
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
CACHE = Path(os.environ.get("TRIMOUSE_HIL_CACHE", HERE / "cache"))


# The guest mounts its own tmpfs over these host folders (tests/hil/init): what lies below
# them is not the host's, except the checkout itself, which init binds back.
GUEST_OWN_FOLDERS = (Path("/tmp"), Path("/run"))


class RigUnavailable(RuntimeError):
    """The guest booted but lacks a prerequisite (its console says which): a skip."""


def guest_python() -> str:
    """The interpreter the guest runs trimouse with: the one running the tests, or
    ``TRIMOUSE_HIL_PYTHON``. Not resolved: a venv's ``bin/python`` link finds its venv."""
    return os.environ.get("TRIMOUSE_HIL_PYTHON") or sys.executable


def _hidden_in_guest(path: Path) -> bool:
    path = Path(os.path.abspath(path))
    if path.is_relative_to(REPO):
        return False
    return any(path.is_relative_to(folder) for folder in GUEST_OWN_FOLDERS)


def unreachable_interpreter(python: str) -> str | None:
    """Why the guest cannot run ``python`` with this checkout (None when it can): the
    interpreter, its target, its prefixes must lie where the guest sees the host."""
    if not os.path.isabs(python) or any(c.isspace() for c in python):
        return f"guest interpreter {python!r}: needs an absolute path without spaces"
    folders = " or ".join(map(str, GUEST_OWN_FOLDERS))
    for path in (python, os.path.realpath(python)):
        if _hidden_in_guest(Path(path)):
            return (f"guest interpreter {python}: {path} is below {folders}, which the "
                    "guest replaces by its own tmpfs (set TRIMOUSE_HIL_PYTHON)")
    if not os.access(python, os.X_OK):
        return f"guest interpreter {python} is not an executable file"
    probe = "import sys, numpy, trimouse; print(sys.prefix); print(sys.base_prefix)"
    try:
        proc = subprocess.run([python, "-c", probe], cwd=REPO, capture_output=True,
                              text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"guest interpreter {python} does not run: {err}"
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return f"guest interpreter {python} cannot import the project: {last}"
    for prefix in proc.stdout.splitlines():
        if _hidden_in_guest(Path(prefix)):
            return (f"guest interpreter {python}: its prefix {prefix} is below {folders}, "
                    "which the guest replaces by its own tmpfs (set TRIMOUSE_HIL_PYTHON)")
    return None


def missing_prerequisite(python: str | None = None) -> str | None:
    """Why the rig cannot run here (None when it can); ``python`` is the guest's
    interpreter (default :func:`guest_python`)."""
    why = unreachable_interpreter(python or guest_python())
    if why:
        return why
    if shutil.which("qemu-system-x86_64") is None:
        return "qemu-system-x86_64 not installed (run tests/hil/setup.sh)"
    for f in ("vmlinuz", "initrd.gz"):
        if not (CACHE / f).is_file():
            return f"kernel cache missing: {CACHE / f} (run tests/hil/setup.sh)"
    return None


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


class QMP:
    """Minimal QMP client over a unix socket (no dependencies)."""

    def __init__(self, path: Path, timeout_s: float = 60.0) -> None:
        self.sock = connect_unix(path, timeout_s)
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

    def pipeline(self, commands: list[tuple[str, dict]]) -> list[object]:
        """Send several commands in one write, then read their replies (in order): one round
        trip instead of one per command (QMP answers in order without OOB; QEMU throttles
        reading the socket past its queue, which is plain flow control)."""
        data = b"".join(
            json.dumps({"execute": n, "arguments": a} if a else {"execute": n}).encode() + b"\n"
            for n, a in commands
        )
        self.file.write(data)
        out: list[object] = []
        errors = []
        self.reply_times: list[float] = []  # host monotonic arrival of each reply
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


class Agent:
    """JSON-lines RPC to the guest agent over the guest's second serial port."""

    def __init__(self, path: Path, timeout_s: float = 60.0) -> None:
        self.sock = connect_unix(path, timeout_s)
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
            f"console=ttyS0 quiet loglevel=4 hilcmd={HERE / 'guest_boot.sh'} hilrepo={REPO} "
            f"hilout={w} hilpy={self.python} {self.kernel_args}",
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
                if self.proc.poll() is not None or self.agent._closed:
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

    def replug(self, mouse: str) -> float:
        """Plug the mouse back (same port and serial). Its new QEMU index is the one that was
        not there before (the guest's mice are grabbed by then, so it cannot be probed).
        Returns once QEMU's input focus has moved to it (:meth:`await_focus`; the seconds
        that took): only then may anything be injected again."""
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
        return self.await_focus(mouse)

    def await_focus(self, mouse: str, timeout_s: float = 15.0) -> float:
        """Wait until QEMU's input focus has moved to the just plugged ``mouse``; returns how
        long that took (s).

        QEMU's usb-hid makes a mouse the target of ``input-send-event`` by itself, as a
        ``mouse_set`` to it would, the first time the guest polls it (hw/input/hid.c,
        ``hid_pointer_activate``): about 0.5 s after ``device_add``, during the guest's
        enumeration, whatever ``mouse_set`` said before and with nobody in the guest reading
        it yet. An injection meant for another mouse that goes out after that moment, before
        the next ``mouse_set``, lands in the new mouse, whose queued reports the guest's
        usbhid then throws away when the node is first opened: counts of a mouse that was
        never unplugged, lost (measured: query-mice ``current`` flips to the new index
        0.43-0.50 s after ``device_add``, and a count sent after it without a new
        ``mouse_set`` reaches the new mouse, or nobody). So nothing is injected until the
        flip has been seen (``query-mice``); ``mouse_set`` is sent afresh after it."""
        assert self.qmp is not None
        index = self.index[mouse]
        t = time.monotonic()
        while True:
            mice = self.qmp.cmd("query-mice")
            if any(m["index"] == index and m["current"] for m in mice):  # type: ignore[union-attr]
                self._current = None
                return time.monotonic() - t
            if time.monotonic() - t > timeout_s:
                raise RuntimeError(f"{mouse} (index {index}) never took QEMU's input focus: {mice}")
            time.sleep(0.005)

    # -- a simulated rigid motion ---------------------------------------------------------
    def play(
        self,
        reports: list[tuple[float, str, int, int]],
        *,
        unplug: tuple[str, float, float] | None = None,
        back: Callable[[str], bool] | None = None,
        batch_s: float = 0.004,
        stall_s: float = 0.006,
        skew_s: float = 0.025,
    ) -> PlayLog:
        """Inject ``reports`` (t_s from 0, qdev id, dx, dy), each at its time, as one HID
        motion into its mouse; counts beyond the HID report's +-127 are split into several
        injections (QEMU's usb-mouse would split them at its polls anyway; totals stay
        exact). Reports due within ``batch_s`` of each other go out as one pipelined QMP
        write (``mouse_set`` + ``input-send-event`` each). Time is elastic: when the
        injector falls more than ``stall_s`` behind (a busy host, QEMU's main loop busy with
        the guest's 9p I/O), the rest of the run is shifted by that much, so the motion
        pauses for every mouse at once rather than arriving in a burst (which the guest's
        polls would coalesce differently per mouse: an inconsistency no real robot makes).

        ``unplug`` (mouse, t_del, t_add): ``device_del`` at t_del (after a quiet 20 ms for
        that mouse, so its last injection has been polled), ``device_add`` at t_add; the
        mouse's reports in between are not injected (the mouse is not there to see them),
        nor those after t_add until ``back(mouse)`` says the guest has it again. Nothing
        is injected from ``device_add`` until QEMU's input focus has moved to the new mouse
        (:meth:`await_focus`; an injection in that window could land in the wrong mouse).
        If reports fall due in that window, the whole motion pauses, every mouse at once: a
        stop-and-go no robot makes (each mouse stops at its own last report, up to a report
        interval apart), so a replug is best timed in a rest. Python's garbage collector is
        off while playing (a full collection of a test process's heap is a long stall).
        Returns what was sent per mouse and when (host monotonic) things happened."""
        collecting = gc.isenabled()
        gc.disable()
        try:
            return self._play(reports, unplug, back, batch_s, stall_s, skew_s)
        finally:
            if collecting:
                gc.enable()

    def _play(
        self,
        reports: list[tuple[float, str, int, int]],
        unplug: tuple[str, float, float] | None,
        back: Callable[[str], bool] | None,
        batch_s: float,
        stall_s: float,
        skew_s: float,
    ) -> PlayLog:
        assert self.qmp is not None
        log = PlayLog(sent={m: [0, 0] for m in self.MICE}, injected_at={m: [] for m in self.MICE})
        pending = sorted(reports, key=lambda r: r[0])
        state = "plugged"  # -> "quiet" -> "gone" -> "added" -> "plugged"
        gone = unplug[0] if unplug else None
        t0 = time.monotonic()
        log.t0 = t0
        i = 0
        late: list[float] = []
        while i < len(pending):
            now = time.monotonic() - t0
            if unplug is not None:
                if state == "plugged" and log.t_add is None and now >= unplug[1] - 0.02:
                    state = "quiet"
                if state == "quiet" and now >= unplug[1]:
                    self.qmp.cmd("device_del", id=gone)
                    log.t_del = time.monotonic()
                    self.index.pop(gone, None)
                    self._current = None
                    state = "gone"
                if state == "gone" and now >= unplug[2]:
                    self.qmp.wait_event("DEVICE_DELETED", device=gone)
                    log.focus_s = self.replug(gone)  # waits for QEMU's focus to move to it
                    log.t_add = time.monotonic()
                    # nothing may be injected while the focus was moving (see await_focus):
                    # the motion pauses (every mouse at once) only if a report fell due
                    # meanwhile; a replug during a rest costs no pause
                    due = pending[i][0]
                    pause = max(0.0, log.t_add - t0 - max(due, now))
                    if pause > 0.0:
                        t0 += pause
                        log.shifts.append((due, pause))
                    log.replug_pause_s = pause
                    state = "added"
                    continue
                if state == "added" and (back is None or back(gone)):
                    log.t_back = time.monotonic()
                    state = "plugged"
            due = pending[i][0]
            if due > now:
                time.sleep(min(due - now, 0.05))
                continue
            if now - due > stall_s:
                # The injector stalled (host or QEMU's main loop busy): pause the motion
                # instead of bursting to catch up, so that all mice stay on one time line.
                t0 += now - due
                log.shifts.append((due, now - due))
                log.stalls += 1
                log.stalled_s += now - due
                now = due
            commands: list[tuple[str, dict]] = []
            owners: list[str] = []  # the mouse of each command
            while i < len(pending) and pending[i][0] <= now + batch_s:
                _, mouse, dx, dy = pending[i]
                i += 1
                if mouse == gone and state != "plugged":
                    log.skipped[mouse] = log.skipped.get(mouse, 0) + 1
                    continue
                motion = self._motion_commands(mouse, dx, dy)
                commands += motion
                owners += [mouse] * len(motion)
                log.sent[mouse][0] += dx
                log.sent[mouse][1] += dy
                log.injected += 1
            if commands:
                self.qmp.pipeline(commands)
                replies = self.qmp.reply_times
                for (name, _), mouse, t in zip(commands, owners, replies, strict=True):
                    if name == "input-send-event":  # one guest report each (8 ms polls)
                        log.injected_at[mouse].append(t)
                # when each mouse's motion was in: the reply to its last command
                done = {m: t for m, t in zip(owners, replies, strict=True)}
                skew = max(done.values()) - min(done.values())
                if skew > skew_s:
                    # QEMU stalled inside the batch, between two mice: the first one's
                    # motion went in that much before the last one's, a skew between the
                    # mice that the time-line shifts cannot express (no robot makes it; the
                    # gate sees it). A stall before the batch delays every mouse alike (a
                    # time-line shift). Below skew_s (three of the guest's 8 ms polls) it is
                    # the rig's own timing.
                    log.skewed_batches += 1
                    log.skew_max_s = max(log.skew_max_s, skew)
                went_in = max(replies) - t0 - due
                if went_in > stall_s:
                    # QEMU took the batch that late (this VM pauses as a whole: the replies
                    # and the injections alike): the motion resumes from this batch on, so
                    # that the next one does not follow it at once, bunched
                    t0 += went_in
                    log.shifts.append((due, went_in))
                    log.stalls += 1
                    log.stalled_s += went_in
                late.append(time.monotonic() - t0 - due)
        log.wall_s = time.monotonic() - t0
        late.sort()
        log.late_ms_median = 1e3 * late[len(late) // 2] if late else 0.0
        log.late_ms_max = 1e3 * late[-1] if late else 0.0
        return log

    def _motion_commands(self, mouse: str, dx: int, dy: int) -> list[tuple[str, dict]]:
        out: list[tuple[str, dict]] = []
        if self._current != mouse:
            select = f"mouse_set {self.index[mouse]}"
            out.append(("human-monitor-command", {"command-line": select}))
            self._current = mouse
        while True:
            sx = max(-HID_LIMIT, min(HID_LIMIT, dx))
            sy = max(-HID_LIMIT, min(HID_LIMIT, dy))
            out.append(
                (
                    "input-send-event",
                    {
                        "events": [
                            {"type": "rel", "data": {"axis": "x", "value": sx}},
                            {"type": "rel", "data": {"axis": "y", "value": sy}},
                        ]
                    },
                )
            )
            dx, dy = dx - sx, dy - sy
            if dx == 0 and dy == 0:
                return out


HID_LIMIT = 127  # one HID boot-protocol mouse report: int8 per axis


@dataclass
class PlayLog:
    """What :meth:`Rig.play` did: counts sent per mouse, host monotonic times of the
    unplug, replug and the guest having the mouse back, and how late injections went out."""

    sent: dict[str, list[int]]
    skipped: dict[str, int] = field(default_factory=dict)
    injected: int = 0
    t0: float = 0.0
    t_del: float | None = None
    t_add: float | None = None
    t_back: float | None = None
    stalls: int = 0
    stalled_s: float = 0.0
    focus_s: float = 0.0  # device_add -> QEMU's input focus on the new mouse
    replug_pause_s: float = 0.0  # how long the motion was paused for the replug
    # every shift of the time line: (play time at which it happened, shift s), so that a
    # play time t is reached at wall t + the shifts before it (stalls and the replug pause):
    # every report of play time >= at went out that much later (shift_reports in
    # tests/test_hil_motion.py applies them to the reports)
    shifts: list[tuple[float, float]] = field(default_factory=list)
    skewed_batches: int = 0  # batches whose mice's motions went in > skew_s apart
    skew_max_s: float = 0.0
    # per mouse, host monotonic time each HID motion went in (its QMP reply): one guest
    # report each, for :func:`late_deliveries`
    injected_at: dict[str, list[float]] = field(default_factory=dict)
    wall_s: float = 0.0
    late_ms_median: float = 0.0
    late_ms_max: float = 0.0


def late_deliveries(
    log: PlayLog, kernel_times: dict[str, list[float]], limit_s: float = 0.025
) -> tuple[int, float] | None:
    """How many of the guest's reports were stamped more than ``limit_s`` later than their
    motion went in, beyond the common delay (host and guest monotonic clocks differ by a
    constant; the guest stamps at its next 8 ms poll), and the worst lateness (s).

    ``kernel_times``: per mouse, the kernel timestamps of its recorded reports, in order.
    A report injected just before a pause of the whole machine (this VM pauses every
    0.5 s, up to 0.13 s) is stamped after it while the other mice's next motions are held
    back with the time line: a skew between the mice that the injector cannot see, since
    its own clock jumps alike. None when the reports do not pair off one to one with the
    injections (the guest merged some): then it cannot be told."""
    lateness = []
    for mouse, injected in log.injected_at.items():
        stamped = kernel_times.get(mouse, [])
        if len(stamped) != len(injected):
            return None
        lateness += [k - h for k, h in zip(stamped, injected, strict=True)]
    if not lateness:
        return 0, 0.0
    import numpy as np  # the rig needs numpy only here

    late = np.asarray(lateness) - np.percentile(lateness, 5)
    return int(np.count_nonzero(late > limit_s)), float(late.max())
