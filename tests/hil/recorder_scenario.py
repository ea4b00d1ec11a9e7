"""The recorder's guest boot: trimouse's device listing, ``identify``, ``record`` and the
reader's clean-up on a real Linux input stack, in one boot (a boot costs 10-30 s under
TCG). :func:`run_recorder_scenario` runs every action and returns what the tests in
tests/test_hil_devices.py and tests/test_hil_recorder.py assert on.
"""

from __future__ import annotations

import random
import threading
import time
from pathlib import Path

import numpy as np

from .agent_client import Agent
from .guest import MICE, Guest
from .guest_files import SENSOR_OF_MOUSE, wait_for_text, write_mapping
from .injection import Mice
from .prerequisites import guest_python

PY = guest_python()  # the interpreter running these tests, in the guest too
UNPLUGGED = "mouse2"  # sensor 3
IDENTIFY_ORDER = {1: "mouse2", 2: "mouse3", 3: "mouse1"}  # sensor -> the mouse moved for it


def run_recorder_scenario(work: Path) -> dict:
    """Boot once, run every check's action, return what the tests assert on."""
    r: dict = {}
    rng = random.Random(20240605)
    write_mapping(work / "mapping.toml")
    t0 = time.monotonic()
    with Guest(work) as guest:
        agent = guest.agent
        mice = Mice(guest.qmp, agent)
        r["boot_s"] = guest.boot_s
        r["devices"] = agent.call("devices")["devices"]
        r["devices_cli"] = agent.call("run", argv=[PY, "-m", "trimouse", "devices"])
        r["index"] = mice.map_indexes()
        r |= _identify(agent, mice, work)
        r |= _record_with_unplug(agent, mice, work, rng)
        r |= _exception_in_the_loop(agent, mice, work)
        r |= _kill_9_while_streaming(agent, mice, work)
    r["total_s"] = time.monotonic() - t0
    return r


def _identify(agent: Agent, mice: Mice, work: Path) -> dict:
    """``trimouse identify``, each mouse moved in turn when it asks for its sensor."""
    out = work / "identified.toml"
    argv = [PY, "-m", "trimouse", "identify", "--out", str(out), "--counts", "40"]
    agent.call("spawn", name="identify", argv=[*argv, "--timeout", "30"])
    for sensor, mouse in IDENTIFY_ORDER.items():
        wait_for_text(work / "identify.err", f"sensor {sensor} now", 60)
        for _ in range(6):
            mice.inject(mouse, 5, 5)
            time.sleep(0.01)
    return {
        "identify_rc": agent.call("wait", name="identify", timeout=30)["rc"],
        "identify_order": IDENTIFY_ORDER,
        "identified": out.read_text() if out.exists() else "",
    }


def _start_recorder(agent: Agent, work: Path, name: str) -> None:
    """``trimouse record`` to ``<name>.mcap``, returned once it has its mice."""
    argv = [PY, "-m", "trimouse", "record", "--out", str(work / f"{name}.mcap")]
    agent.call("spawn", name=name, argv=[*argv, "--mapping", str(work / "mapping.toml")])
    wait_for_text(work / f"{name}.err", "Ctrl-C to stop", 60)


def _drive(
    mice: Mice, rng: random.Random, sent: dict, moved: tuple[str, ...], n: int
) -> None:
    """``n`` rounds of random counts into each of the ``moved`` mice, added to ``sent``
    (per sensor)."""
    for _ in range(n):
        for m in moved:
            dx, dy = rng.randint(-40, 40), rng.randint(-40, 40)
            mice.inject(m, dx, dy)
            sent[SENSOR_OF_MOUSE[m]][0] += dx
            sent[SENSOR_OF_MOUSE[m]][1] += dy


def _record_with_unplug(agent: Agent, mice: Mice, work: Path, rng: random.Random) -> dict:
    """A recording of injected motion, one mouse unplugged and replugged, then SIGTERM."""
    r: dict = {}
    sent = {s: [0, 0] for s in (1, 2, 3)}
    _start_recorder(agent, work, "rec")
    r["rec_fds"] = agent.call("fds", name="rec")["fds"]
    r["grab_while_recording"] = agent.call("grabcheck")["grab"]
    cpu0 = agent.call("cpu", name="rec")
    _drive(mice, rng, sent, MICE, 60)
    time.sleep(0.3)
    cpu1 = agent.call("cpu", name="rec")
    r["rec_cpu"] = {
        "cpu_s": cpu1["cpu_s"] - cpu0["cpu_s"],
        "wall_s": cpu1["monotonic"] - cpu0["monotonic"],
        "t0": cpu0["monotonic"],
        "t1": cpu1["monotonic"],
    }
    mice.unplug(UNPLUGGED)
    wait_for_text(work / "rec.err", "LOST", 20)
    _drive(mice, rng, sent, ("mouse1", "mouse3"), 40)
    time.sleep(0.3)
    mice.replug(UNPLUGGED)
    wait_for_text(work / "rec.err", "back", 20)
    time.sleep(0.2)
    _drive(mice, rng, sent, MICE, 40)
    time.sleep(0.5)
    r["sent"] = sent
    agent.call("signal", name="rec", sig="SIGTERM")
    r["rec_rc"] = agent.call("wait", name="rec", timeout=30)["rc"]
    r["rec_err"] = (work / "rec.err").read_text()
    r["grab_after_sigterm"] = agent.call("grabcheck")["grab"]
    return r


def _exception_in_the_loop(agent: Agent, mice: Mice, work: Path) -> dict:
    """tests/hil/guest_crash.py: the reader raises inside its loop at the first report."""
    argv = [PY, "tests/hil/guest_crash.py", str(work / "mapping.toml")]
    agent.call("spawn", name="crash", argv=argv)
    wait_for_text(work / "crash.out", "ready", 60)
    mice.inject("mouse1", 3, 0)
    return {
        "crash_rc": agent.call("wait", name="crash", timeout=30)["rc"],
        "crash_err": (work / "crash.err").read_text(),
        "grab_after_exception": agent.call("grabcheck")["grab"],
    }


def _kill_9_while_streaming(agent: Agent, mice: Mice, work: Path) -> dict:
    """A recorder killed with SIGKILL while one mouse streams a report every 5 ms."""
    r: dict = {}
    _start_recorder(agent, work, "rec9")
    stop = threading.Event()
    sent_at: list[float] = []  # host monotonic time of each injection

    def stream() -> None:
        while not stop.is_set():
            mice.inject("mouse3", 1, 1)
            sent_at.append(time.monotonic())
            time.sleep(0.005)

    pump = threading.Thread(target=stream)
    pump.start()
    try:
        time.sleep(1.5)
        host_kill = time.monotonic()
        r["t_kill"] = agent.call("signal", name="rec9", sig="SIGKILL")["t_mono"]
        time.sleep(0.3)
    finally:
        stop.set()
        pump.join()
    # the longest stretch without an injection in the 0.3 s before the kill: this VM
    # pauses for up to 0.13 s, and a stretch with no report is no report to lose
    before = [t for t in sent_at if host_kill - 0.3 <= t <= host_kill] + [host_kill]
    r["quiet_before_kill_s"] = max(np.diff(before)) if len(before) > 1 else 0.3
    r["rec9_rc"] = agent.call("wait", name="rec9", timeout=30)["rc"]
    r["grab_after_kill"] = agent.call("grabcheck")["grab"]
    return r
