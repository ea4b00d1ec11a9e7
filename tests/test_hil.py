"""Hardware in the loop: the trimouse reader and recorder in a QEMU guest with a real Linux
input stack (xHCI + usbhid + evdev), three USB mice and a USB keyboard (tests/hil/rig.py).

One guest boot runs the whole scenario (a boot costs 10-30 s under TCG); each test then
checks one outcome of it. Skipped with the reason when QEMU or the kernel cache is missing
(``tests/hil/setup.sh`` installs them).
"""

from __future__ import annotations

import json
import random
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from trimouse.devices.recording import RawBatch, RecordingReader, RecordingSource
from trimouse.estimator.records import Report, SensorStatus

sys.path.insert(0, str(Path(__file__).resolve().parent / "hil"))
from rig import Rig, RigUnavailable, guest_python, missing_prerequisite  # noqa: E402

pytestmark = pytest.mark.hil

PY = guest_python()  # the interpreter running these tests, in the guest too
# sensor -> uniq: deliberately not in port order, so only identity can get it right
MAPPING = {1: "M3", 2: "M1", 3: "M2"}
SENSOR_OF_MOUSE = {f"mouse{u[1]}": s for s, u in MAPPING.items()}
UNPLUGGED = "mouse2"  # sensor 3


def _wait_text(path: Path, text: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            content = path.read_text(errors="replace")
        except OSError:
            content = ""
        if text in content:
            return content
        time.sleep(0.05)
    raise TimeoutError(f"{text!r} not in {path} after {timeout_s} s: {content[-500:]!r}")


def _scenario(work: Path) -> dict:
    """Boot once, run every check's action, return what the tests assert on."""
    r: dict = {"errors": {}}
    rng = random.Random(20240605)
    (work / "mapping.toml").write_text(
        "[sensors]\n" + "".join(f'{s} = "{u}"\n' for s, u in MAPPING.items())
    )
    t0 = time.monotonic()
    with Rig(work) as rig:
        agent = rig.agent
        r["boot_s"] = rig.boot_s
        r["devices"] = agent.call("devices")["devices"]
        r["devices_cli"] = agent.call("run", argv=[PY, "-m", "trimouse", "devices"])
        r["index"] = rig.map_mouse_indexes()

        # -- identify: move each mouse in turn --------------------------------------------
        order = {1: "mouse2", 2: "mouse3", 3: "mouse1"}
        agent.call(
            "spawn",
            name="identify",
            argv=[
                PY,
                "-m",
                "trimouse",
                "identify",
                "--out",
                str(work / "identified.toml"),
                "--counts",
                "40",
                "--timeout",
                "30",
            ],
        )
        for sensor, mouse in order.items():
            _wait_text(work / "identify.err", f"sensor {sensor} now", 60)
            for _ in range(6):
                rig.inject(mouse, 5, 5)
                time.sleep(0.01)
        r["identify_rc"] = agent.call("wait", name="identify", timeout=30)["rc"]
        r["identify_order"] = order
        r["identified"] = (
            (work / "identified.toml").read_text() if (work / "identified.toml").exists() else ""
        )

        # -- record: injected motion, unplug + replug, SIGTERM -----------------------------
        sent = {s: [0, 0] for s in (1, 2, 3)}
        agent.call(
            "spawn",
            name="rec",
            argv=[
                PY,
                "-m",
                "trimouse",
                "record",
                "--out",
                str(work / "rec.mcap"),
                "--mapping",
                str(work / "mapping.toml"),
            ],
        )
        _wait_text(work / "rec.err", "Ctrl-C to stop", 60)
        r["rec_fds"] = agent.call("fds", name="rec")["fds"]
        r["grab_while_recording"] = agent.call("grabcheck")["grab"]

        def drive(mice: tuple[str, ...], n: int) -> None:
            for _ in range(n):
                for m in mice:
                    dx, dy = rng.randint(-40, 40), rng.randint(-40, 40)
                    rig.inject(m, dx, dy)
                    sent[SENSOR_OF_MOUSE[m]][0] += dx
                    sent[SENSOR_OF_MOUSE[m]][1] += dy

        cpu0 = agent.call("cpu", name="rec")
        drive(rig.MICE, 60)
        time.sleep(0.3)
        cpu1 = agent.call("cpu", name="rec")
        r["rec_cpu"] = {
            "cpu_s": cpu1["cpu_s"] - cpu0["cpu_s"],
            "wall_s": cpu1["monotonic"] - cpu0["monotonic"],
            "t0": cpu0["monotonic"],
            "t1": cpu1["monotonic"],
        }
        rig.unplug(UNPLUGGED)
        _wait_text(work / "rec.err", "LOST", 20)
        drive(("mouse1", "mouse3"), 40)
        time.sleep(0.3)
        rig.replug(UNPLUGGED)
        _wait_text(work / "rec.err", "back", 20)
        time.sleep(0.2)
        drive(rig.MICE, 40)
        time.sleep(0.5)
        r["sent"] = sent
        agent.call("signal", name="rec", sig="SIGTERM")
        r["rec_rc"] = agent.call("wait", name="rec", timeout=30)["rc"]
        r["rec_err"] = (work / "rec.err").read_text()
        r["grab_after_sigterm"] = agent.call("grabcheck")["grab"]

        # -- an exception inside the loop ---------------------------------------------------
        agent.call(
            "spawn", name="crash", argv=[PY, "tests/hil/guest_crash.py", str(work / "mapping.toml")]
        )
        _wait_text(work / "crash.out", "ready", 60)
        rig.inject("mouse1", 3, 0)
        r["crash_rc"] = agent.call("wait", name="crash", timeout=30)["rc"]
        r["crash_err"] = (work / "crash.err").read_text()
        r["grab_after_exception"] = agent.call("grabcheck")["grab"]

        # -- kill -9 while counts stream in -------------------------------------------------
        agent.call(
            "spawn",
            name="rec9",
            argv=[
                PY,
                "-m",
                "trimouse",
                "record",
                "--out",
                str(work / "rec9.mcap"),
                "--mapping",
                str(work / "mapping.toml"),
            ],
        )
        _wait_text(work / "rec9.err", "Ctrl-C to stop", 60)
        stop = threading.Event()
        sent_at: list[float] = []  # host monotonic time of each injection

        def stream() -> None:
            while not stop.is_set():
                rig.inject("mouse3", 1, 1)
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
    r["total_s"] = time.monotonic() - t0
    return r


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    why = missing_prerequisite()
    if why:
        pytest.skip(why)
    work = tmp_path_factory.mktemp("hil")
    try:
        return _scenario(work), work
    except RigUnavailable as why:
        pytest.skip(str(why))


def test_three_mice_found_by_stable_identity_keyboards_left_out(rig_run):
    # GIVEN a guest with three USB mice (serials M1..M3) and two keyboards
    r, _ = rig_run
    # WHEN trimouse lists the input devices
    mice = [d for d in r["devices"] if d["is_mouse"]]
    keyboards = [d for d in r["devices"] if "Keyboard" in d["name"] or "keyboard" in d["name"]]
    # THEN exactly the three mice are found, named by uniq, and each keyboard is left out
    assert sorted(d["uniq"] for d in mice) == ["M1", "M2", "M3"]
    assert sorted(d["stable_name"] for d in mice) == ["M1", "M2", "M3"]
    assert keyboards and all("keyboard keys" in d["reason"] for d in keyboards)
    out = r["devices_cli"]["out"]
    assert r["devices_cli"]["rc"] == 0 and "mice: 3" in out and "never opened" in out


def test_recorder_never_opens_a_keyboard(rig_run):
    # GIVEN the recorder running with its three mice grabbed
    r, _ = rig_run
    keyboard_nodes = {d["node"] for d in r["devices"] if not d["is_mouse"]}
    mouse_nodes = {d["node"] for d in r["devices"] if d["is_mouse"]}
    # WHEN its fd table is read from /proc/<pid>/fd
    fds = set(r["rec_fds"])
    # THEN no fd points at a keyboard's node, and all three mice are open and grabbed
    assert not fds & keyboard_nodes
    assert mouse_nodes <= fds
    assert all(v == "EBUSY" for v in r["grab_while_recording"].values())


def test_recording_holds_every_injected_count_on_the_right_sensor(rig_run):
    # GIVEN a recording of random counts injected into each mouse (mapped by uniq, not port),
    # with one mouse unplugged and replugged in the middle
    r, work = rig_run
    # WHEN it is read back
    totals = {s: [0, 0] for s in (1, 2, 3)}
    status = []
    source = RecordingSource(work / "rec.mcap")
    last = float("-inf")
    for item in source:
        assert item.t_s >= last
        last = item.t_s
        if isinstance(item, Report):
            totals[item.sensor][0] += item.dx
            totals[item.sensor][1] += item.dy
        else:
            status.append(item)
    # THEN every count is there, on its sensor, and nothing was dropped
    assert totals == r["sent"]
    assert not source.truncated
    assert all(st.syn_dropped == 0 and st.late == 0 for st in source.stats.values())
    assert not [s for s in status if isinstance(s, SensorStatus) and s.dropped]


def test_unplug_marks_a_gap_and_the_mouse_is_taken_back(rig_run):
    r, work = rig_run
    source = RecordingSource(work / "rec.mcap")
    items = [i for i in source if isinstance(i, SensorStatus)]
    sensor = SENSOR_OF_MOUSE[UNPLUGGED]
    # THEN the unplugged sensor has one disconnect, then one reconnect, and nothing else does
    assert [(i.sensor, i.connected) for i in items] == [(sensor, False), (sensor, True)]
    assert "ENODEV" in items[0].reason or "EIO" in items[0].reason
    assert len(source.gaps) == 1 and source.gaps[0][0] == sensor
    gap_from, gap_to = source.gaps[0][1], source.gaps[0][2]
    assert gap_to is not None and 0.0 < gap_to - gap_from < 10.0
    assert "LOST" in r["rec_err"] and "back" in r["rec_err"]


def test_sigterm_leaves_no_mouse_grabbed(rig_run):
    r, _ = rig_run
    assert r["rec_rc"] == 0, r["rec_err"]
    assert r["grab_after_sigterm"] and set(r["grab_after_sigterm"].values()) == {"ok"}


def test_exception_in_the_loop_leaves_no_mouse_grabbed(rig_run):
    r, _ = rig_run
    assert r["crash_rc"] == 1 and "RuntimeError: estimator failed" in r["crash_err"]
    assert set(r["grab_after_exception"].values()) == {"ok"}


def test_kill_9_recording_reads_back_to_within_0_2_s(rig_run):
    # GIVEN a recorder killed with SIGKILL while one mouse streams reports
    r, work = rig_run
    assert r["rec9_rc"] == -9
    # WHEN the footer-less file is read
    source = RecordingSource(work / "rec9.mcap")
    reports = [i for i in source if isinstance(i, Report)]
    # THEN it reads without error up to within 0.2 s of the kill: of the reports there were
    # (when the machine paused just before the kill, there were none for that long; the
    # injections' 5 ms period and the 8 ms polls are within the 0.02 s allowed for)
    assert source.truncated
    assert reports, "no reports in the killed recording"
    quiet = max(0.0, r["quiet_before_kill_s"] - 0.02)
    assert r["t_kill"] - reports[-1].t_s < 0.2 + quiet, (r["t_kill"] - reports[-1].t_s, quiet)
    assert set(r["grab_after_kill"].values()) == {"ok"}


def test_identify_assigns_sensors_by_the_mouse_moved(rig_run):
    r, _ = rig_run
    assert r["identify_rc"] == 0
    mapping = tomllib.loads(r["identified"])["sensors"]
    assert mapping == {str(s): f"M{m[-1]}" for s, m in r["identify_order"].items()}


def test_rig_time_budget_and_measured_figures(rig_run):
    """Not a timing assertion beyond the budget: writes the rig's figures for the notes
    (tests/hil/cache/last_run.json): boot time, recorder CPU per report on the rig (TCG:
    emulated, so an upper bound), and the kernel-event-to-read latency in the guest."""
    r, work = rig_run
    reader = RecordingReader(work / "rec.mcap")
    lat = []
    for entry in reader:
        if isinstance(entry, RawBatch):
            sec, usec = next(entry.iter_events())[:2]
            lat.append(entry.read_ns / 1e9 - (sec + usec * 1e-6))
    lat.sort()
    t0, t1 = r["rec_cpu"]["t0"], r["rec_cpu"]["t1"]
    n = sum(
        1 for i in RecordingSource(work / "rec.mcap") if isinstance(i, Report) and t0 <= i.t_s <= t1
    )
    figures = {
        "boot_s": round(r["boot_s"], 2),
        "scenario_s": round(r["total_s"], 1),
        "recorder_cpu_s": round(r["rec_cpu"]["cpu_s"], 3),
        "recorder_wall_s": round(r["rec_cpu"]["wall_s"], 3),
        "reports_in_window": n,
        "recorder_cpu_us_per_report": round(1e6 * r["rec_cpu"]["cpu_s"] / max(n, 1), 1),
        "event_to_read_ms_median": round(1e3 * lat[len(lat) // 2], 3),
        "event_to_read_ms_p99": round(1e3 * lat[int(len(lat) * 0.99)], 3),
        "reads": len(lat),
    }
    out = Path(__file__).resolve().parent / "hil" / "cache" / "last_run.json"
    out.write_text(json.dumps(figures, indent=1) + "\n")
    print(figures)
    assert r["total_s"] < 240, r
