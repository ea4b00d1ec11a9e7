"""Hardware in the loop: trimouse's view of a real Linux input stack (xHCI + usbhid + evdev)
in a QEMU guest with three USB mice and a USB keyboard: which devices it lists, which it
opens, how ``identify`` assigns them. The recorder's guest boot (``rig_run``,
tests/hil/recorder_scenario.py) ran every action; each test checks one outcome of it.
Skipped with the reason when QEMU or the kernel cache is missing (``tests/hil/setup.sh``
installs them).
"""

from __future__ import annotations

import tomllib

import pytest

pytestmark = pytest.mark.hil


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


def test_identify_assigns_sensors_by_the_mouse_moved(rig_run):
    r, _ = rig_run
    assert r["identify_rc"] == 0
    mapping = tomllib.loads(r["identified"])["sensors"]
    assert mapping == {str(s): f"M{m[-1]}" for s, m in r["identify_order"].items()}
