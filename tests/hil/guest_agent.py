"""Runs INSIDE the QEMU guest (chrooted into the host's / over 9p): a tiny RPC agent.

It reads JSON requests, one per line, from the second serial port (``/dev/ttyS1``, a unix
socket on the host) and answers each with one JSON line ``{"id": N, ...}``. Requests run in
threads, so a slow one (``wait``, ``probe``) does not block the others. Ops:

- ``ping``: ``{"monotonic", "uptime"}``
- ``run {argv, timeout}``: run to completion, ``{"rc", "out", "err"}``
- ``spawn {name, argv, stamp}``: start in the background, stdout/stderr to
  ``OUT/<name>.out|.err``; ``stamp`` true prefixes each stdout line with the guest's
  CLOCK_MONOTONIC time of its arrival (event-to-pose latency)
- ``wait {name, timeout}``: ``{"rc"}`` (None on timeout)
- ``signal {name, sig}``: send a signal, ``{"t_mono"}`` (guest monotonic time just before it)
- ``fds {name}``: targets of the process's ``/proc/PID/fd``
- ``cpu {name}``: CPU seconds the process has used (``/proc/PID/stat``)
- ``devices``: the evdev nodes as trimouse classifies them (from sysfs)
- ``grabcheck``: try to grab every mouse, ``{node: "ok" | errno}``
- ``probe_arm`` / ``probe_wait {timeout}``: open every mouse (no grab), then report which
  one (uniq) sees the next relative motion (to map QEMU's mouse indexes to devices)
- ``await_mouse {uniq, timeout}``: wait until a mouse of that uniq is listed (sysfs, as
  trimouse lists them), ``{"t_mono", "node"}`` (guest monotonic time it was first seen;
  ``t_mono`` None on timeout): the guest's side of a replug
- ``shutdown``: stop the agent (the guest powers off)
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
import tty

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from trimouse.devices.evdev_accumulator import EV_REL, EVENT_STRUCT
from trimouse.devices.evdev_device import can_grab_all, open_device_fds
from trimouse.devices.evdev_discovery import list_input_devices, list_mice

OUT = next(
    (a.split("=", 1)[1] for a in open("/proc/cmdline").read().split() if a.startswith("hilout=")),
    "/tmp",
)
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
procs: dict[str, subprocess.Popen] = {}
stampers: dict[str, threading.Thread] = {}
probe: dict[int, object] = {}
lock = threading.Lock()


def uptime() -> float:
    return float(open("/proc/uptime").read().split()[0])


def op_ping(req: dict) -> dict:
    return {"monotonic": time.monotonic(), "uptime": uptime()}


def _env() -> dict:
    env = dict(os.environ)
    env.update(PYTHONDONTWRITEBYTECODE="1", PYTHONUNBUFFERED="1")
    return env


def op_run(req: dict) -> dict:
    p = subprocess.run(
        req["argv"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=_env(),
        timeout=req.get("timeout", 60),
    )
    return {"rc": p.returncode, "out": p.stdout, "err": p.stderr}


def _stamp_lines(pipe, out) -> None:
    """Copy a child's stdout line by line, each prefixed by the guest's CLOCK_MONOTONIC time
    at which it arrived (the moment the child emitted it, to within a pipe read)."""
    lines = [b"%.6f " % time.monotonic() + line for line in iter(pipe.readline, b"")]
    out.write(b"".join(lines))  # at the end: no 9p write per line while the child runs
    out.close()


def op_spawn(req: dict) -> dict:
    name = req["name"]
    err = open(f"{OUT}/{name}.err", "w")
    if req.get("stamp"):
        out = open(f"{OUT}/{name}.out", "wb", buffering=0)
        p = subprocess.Popen(req["argv"], stdout=subprocess.PIPE, stderr=err, cwd=REPO, env=_env())
        stamper = threading.Thread(target=_stamp_lines, args=(p.stdout, out), daemon=True)
        stamper.start()
        stampers[name] = stamper
    else:
        out = open(f"{OUT}/{name}.out", "w")
        p = subprocess.Popen(req["argv"], stdout=out, stderr=err, cwd=REPO, env=_env())
    procs[name] = p
    return {"pid": p.pid}


def op_wait(req: dict) -> dict:
    try:
        rc = procs[req["name"]].wait(req.get("timeout", 30))
    except subprocess.TimeoutExpired:
        return {"rc": None}
    if req["name"] in stampers:  # its stamped stdout is written once the pipe closes
        stampers.pop(req["name"]).join(30)
    return {"rc": rc}


def op_signal(req: dict) -> dict:
    p = procs[req["name"]]
    t = time.monotonic()
    os.kill(p.pid, getattr(signal, req["sig"]))
    return {"t_mono": t}


def op_fds(req: dict) -> dict:
    return {"fds": open_device_fds(procs[req["name"]].pid)}


def op_cpu(req: dict) -> dict:
    """CPU seconds (user + system) the process has used so far."""
    fields = open(f"/proc/{procs[req['name']].pid}/stat").read().rsplit(")", 1)[1].split()
    return {
        "cpu_s": (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK"),
        "monotonic": time.monotonic(),
    }


def op_devices(req: dict) -> dict:
    return {
        "devices": [
            dict(d.describe(), event=d.event, is_mouse=d.is_mouse, reason=d.reason)
            for d in list_input_devices()
        ]
    }


def op_grabcheck(req: dict) -> dict:
    return {"grab": can_grab_all()}


def op_probe_arm(req: dict) -> dict:
    fds = {}
    for d in list_mice():
        fd = os.open(d.node, os.O_RDONLY | os.O_NONBLOCK)
        while True:  # drain what is queued
            try:
                if not os.read(fd, 4096):
                    break
            except BlockingIOError:
                break
        fds[fd] = d.uniq or d.phys
    with lock:
        probe.clear()
        probe.update(fds)
    return {"armed": sorted(fds.values())}


def op_probe_wait(req: dict) -> dict:
    with lock:
        fds = dict(probe)
        probe.clear()
    deadline = time.monotonic() + req.get("timeout", 5)
    hit = None
    try:
        while hit is None and time.monotonic() < deadline:
            r, _, _ = select.select(list(fds), [], [], 0.05)
            for fd in r:
                data = os.read(fd, 4096)
                if any(e[2] == EV_REL and e[4] for e in EVENT_STRUCT.iter_unpack(data)):
                    hit = fds[fd]
    finally:
        for fd in fds:
            os.close(fd)
    return {"hit": hit}


def op_await_mouse(req: dict) -> dict:
    deadline = time.monotonic() + req.get("timeout", 30)
    while time.monotonic() < deadline:
        hits = [d for d in list_mice() if d.uniq == req["uniq"]]
        if hits:
            return {"t_mono": time.monotonic(), "node": hits[0].node}
        time.sleep(0.05)  # a coarse poll: the guest's CPU is the live run's
    return {"t_mono": None, "node": None}


OPS = {k[3:]: v for k, v in globals().items() if k.startswith("op_")}


def main() -> None:
    fd = os.open("/dev/ttyS1", os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    wlock = threading.Lock()
    r = os.fdopen(fd, "rb", buffering=0)

    def send(obj: dict) -> None:
        data = (json.dumps(obj) + "\n").encode()
        with wlock:
            os.write(fd, data)

    def handle(req: dict) -> None:
        try:
            res = OPS[req["op"]](req)
        except Exception as err:
            res = {"error": f"{type(err).__name__}: {err}"}
        res["id"] = req.get("id")
        send(res)

    send({"id": 0, "hello": True, "uptime": uptime(), "monotonic": time.monotonic()})
    buf = b""
    while True:
        chunk = r.read(4096)
        if not chunk:
            time.sleep(0.01)
            continue
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            if not line.strip():
                continue
            req = json.loads(line)
            if req.get("op") == "shutdown":
                for p in procs.values():
                    if p.poll() is None:
                        p.kill()
                send({"id": req.get("id"), "bye": True})
                return
            threading.Thread(target=handle, args=(req,), daemon=True).start()


if __name__ == "__main__":
    main()
