"""Motion into one of the guest's USB mice, and its unplug and replug, through QMP.

QEMU 7.2's usb-mouse has no display binding, so motion goes to one mouse by HMP
``mouse_set INDEX`` and then QMP ``input-send-event``; the index of each mouse is found by
sending one count and asking the guest which device saw it (:meth:`Mice.map_indexes`).
"""

from __future__ import annotations

import time

from .agent_client import Agent
from .guest import mouse_properties
from .qmp import QMP

HID_LIMIT = 127  # one HID boot-protocol mouse report: int8 per axis


def _relative_motion(dx: int, dy: int) -> dict:
    return {
        "events": [
            {"type": "rel", "data": {"axis": "x", "value": dx}},
            {"type": "rel", "data": {"axis": "y", "value": dy}},
        ]
    }


class Mice:
    """The guest's mice as QEMU's input layer sees them: their indexes (qdev id -> QEMU
    mouse index) and the one ``mouse_set`` last selected, so that a selection is sent only
    when the target changes."""

    def __init__(self, qmp: QMP, agent: Agent) -> None:
        self.qmp = qmp
        self.agent = agent
        self.index: dict[str, int] = {}
        self._current: str | None = None

    def map_indexes(self) -> dict[str, int]:
        """Find which QEMU mouse index drives which mouse: arm the guest's probe, send one
        count to the index, see which uniq (M1..M3 -> mouse1..3) reported it."""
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
        """Relative motion into one mouse (qdev id), as one QMP command."""
        if self._current != mouse:
            self.qmp.hmp(f"mouse_set {self.index[mouse]}")
            self._current = mouse
        self.qmp.cmd("input-send-event", **_relative_motion(dx, dy))

    def motion_commands(self, mouse: str, dx: int, dy: int) -> list[tuple[str, dict]]:
        """The QMP commands that move ``mouse`` by (dx, dy), for a pipelined batch: its
        selection if another mouse was selected, then one ``input-send-event`` per HID
        report (counts beyond +-127 split; QEMU's usb-mouse would split them at its polls
        anyway, the totals stay exact)."""
        out: list[tuple[str, dict]] = []
        if self._current != mouse:
            select = f"mouse_set {self.index[mouse]}"
            out.append(("human-monitor-command", {"command-line": select}))
            self._current = mouse
        while True:
            sx = max(-HID_LIMIT, min(HID_LIMIT, dx))
            sy = max(-HID_LIMIT, min(HID_LIMIT, dy))
            out.append(("input-send-event", _relative_motion(sx, sy)))
            dx, dy = dx - sx, dy - sy
            if dx == 0 and dy == 0:
                return out

    def send(self, commands: list[tuple[str, dict]]) -> list[float]:
        """Send a batch of :meth:`motion_commands` in one write; the host monotonic time of
        each reply (the moment QEMU had taken that command)."""
        self.qmp.pipeline(commands)
        return self.qmp.reply_times

    def detach(self, mouse: str) -> None:
        """``device_del`` the mouse, without waiting for QEMU to have deleted it."""
        self.qmp.cmd("device_del", id=mouse)
        self.index.pop(mouse, None)
        self._current = None

    def await_detached(self, mouse: str) -> None:
        self.qmp.wait_event("DEVICE_DELETED", device=mouse)

    def unplug(self, mouse: str) -> None:
        self.detach(mouse)
        self.await_detached(mouse)

    def replug(self, mouse: str) -> float:
        """Plug the mouse back (same port and serial). Its new QEMU index is the one that was
        not there before (the guest's mice are grabbed by then, so it cannot be probed).
        Returns once QEMU's input focus has moved to it (:meth:`await_focus`; the seconds
        that took): only then may anything be injected again."""
        known = {m["index"] for m in self.qmp.cmd("query-mice")}  # type: ignore[union-attr]
        self.qmp.cmd("device_add", **mouse_properties(mouse))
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
