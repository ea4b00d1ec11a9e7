"""A whole stream of mouse reports played into the guest, each at its time, on an elastic
time line: what :func:`play` did is its :class:`PlayLog`.

Time is elastic: when the injector falls more than ``stall_s`` behind (a busy host, QEMU's
main loop busy with the guest's 9p I/O), the rest of the run is shifted by that much, so the
motion pauses for every mouse at once rather than arriving in a burst (which the guest's
polls would coalesce differently per mouse: an inconsistency no real robot makes). Every
shift is logged, so that the host can replay the motion exactly as it went in
(:func:`shift_at`).
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from .guest import MICE
from .injection import Mice

# a report: (play time s from 0, qdev id, dx, dy); an unplug: (qdev id, t_del, t_add)
PlayReport = tuple[float, str, int, int]
PlayUnplug = tuple[str, float, float]


@dataclass
class PlayLog:
    """What :func:`play` did: counts sent per mouse, host monotonic times of the unplug,
    replug and the guest having the mouse back, and how late injections went out."""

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
    # every report of play time >= at went out that much later (:func:`shift_at`)
    shifts: list[tuple[float, float]] = field(default_factory=list)
    skewed_batches: int = 0  # batches whose mice's motions went in > skew_s apart
    skew_max_s: float = 0.0
    # per mouse, host monotonic time each HID motion went in (its QMP reply): one guest
    # report each (hil.disturbance.late_deliveries)
    injected_at: dict[str, list[float]] = field(default_factory=dict)
    wall_s: float = 0.0
    late_ms_median: float = 0.0
    late_ms_max: float = 0.0


def shift_at(t_play: float, shifts: list[tuple[float, float]]) -> float:
    """How much later than its play time ``t_play`` (s from the first report) the rig
    played it: the sum of the PlayLog's time-line shifts made at or before it (:func:`play`
    shifts every report of play time >= the shift's ``at``)."""
    return sum(d for at, d in shifts if at <= t_play)


def play(
    mice: Mice,
    reports: list[PlayReport],
    *,
    unplug: PlayUnplug | None = None,
    back: Callable[[str], bool] | None = None,
    batch_s: float = 0.004,
    stall_s: float = 0.006,
    skew_s: float = 0.025,
) -> PlayLog:
    """Inject ``reports`` (t_s from 0, qdev id, dx, dy), each at its time, as one HID
    motion into its mouse (:meth:`Mice.motion_commands`). Reports due within ``batch_s`` of
    each other go out as one pipelined QMP write (``mouse_set`` + ``input-send-event``
    each); the time line is elastic (the module docstring), shifted when the injector falls
    more than ``stall_s`` behind; a batch whose mice's motions went in more than ``skew_s``
    apart is counted as skewed.

    ``unplug`` (mouse, t_del, t_add): ``device_del`` at t_del (after a quiet 20 ms for
    that mouse, so its last injection has been polled), ``device_add`` at t_add; the
    mouse's reports in between are not injected (the mouse is not there to see them),
    nor those after t_add until ``back(mouse)`` says the guest has it again. Nothing
    is injected from ``device_add`` until QEMU's input focus has moved to the new mouse
    (:meth:`Mice.await_focus`; an injection in that window could land in the wrong mouse).
    If reports fall due in that window, the whole motion pauses, every mouse at once: a
    stop-and-go no robot makes (each mouse stops at its own last report, up to a report
    interval apart), so a replug is best timed in a rest. Python's garbage collector is
    off while playing (a full collection of a test process's heap is a long stall).
    Returns what was sent per mouse and when (host monotonic) things happened."""
    collecting = gc.isenabled()
    gc.disable()
    try:
        return _Player(mice, reports, unplug, back, batch_s, stall_s, skew_s).run()
    finally:
        if collecting:
            gc.enable()


class _Player:
    """One :func:`play`: the pending reports, the time line's origin ``t0`` (moved later by
    every shift) and the unplugged mouse's state, plugged -> quiet -> gone -> added ->
    plugged."""

    def __init__(
        self,
        mice: Mice,
        reports: list[PlayReport],
        unplug: PlayUnplug | None,
        back: Callable[[str], bool] | None,
        batch_s: float,
        stall_s: float,
        skew_s: float,
    ) -> None:
        self.mice = mice
        self.pending = sorted(reports, key=lambda r: r[0])
        self.next = 0  # index of the next pending report
        self.unplug = unplug
        self.back = back
        self.batch_s, self.stall_s, self.skew_s = batch_s, stall_s, skew_s
        self.log = PlayLog(sent={m: [0, 0] for m in MICE}, injected_at={m: [] for m in MICE})
        self.state = "plugged"
        self.gone = unplug[0] if unplug else None
        self.late: list[float] = []  # how late each batch went out (s, on the time line)
        self.t0 = time.monotonic()
        self.log.t0 = self.t0

    def run(self) -> PlayLog:
        while self.next < len(self.pending):
            now = time.monotonic() - self.t0
            if self.unplug is not None and self._advance_unplug(now):
                continue
            due = self.pending[self.next][0]
            if due > now:
                time.sleep(min(due - now, 0.05))
                continue
            if now - due > self.stall_s:
                # The injector stalled (host or QEMU's main loop busy): pause the motion
                # instead of bursting to catch up, so that all mice stay on one time line.
                self._stall(due, now - due)
                now = due
            commands, owners = self._batch(now)
            if commands:
                self._send(commands, owners, due)
        return self._finish()

    def _shift(self, due: float, by: float) -> None:
        self.t0 += by
        self.log.shifts.append((due, by))

    def _stall(self, due: float, by: float) -> None:
        self._shift(due, by)
        self.log.stalls += 1
        self.log.stalled_s += by

    def _advance_unplug(self, now: float) -> bool:
        """Move the unplugged mouse's state on at time ``now``; True when the time line
        moved (after the replug), so that ``now`` must be read again."""
        assert self.unplug is not None
        gone, t_del, t_add = self.unplug
        log = self.log
        if self.state == "plugged" and log.t_add is None and now >= t_del - 0.02:
            self.state = "quiet"
        if self.state == "quiet" and now >= t_del:
            self.mice.detach(gone)
            log.t_del = time.monotonic()
            self.state = "gone"
        if self.state == "gone" and now >= t_add:
            self.mice.await_detached(gone)
            log.focus_s = self.mice.replug(gone)  # waits for QEMU's focus to move to it
            log.t_add = time.monotonic()
            # nothing may be injected while the focus was moving (see Mice.await_focus):
            # the motion pauses (every mouse at once) only if a report fell due
            # meanwhile; a replug during a rest costs no pause
            due = self.pending[self.next][0]
            pause = max(0.0, log.t_add - self.t0 - max(due, now))
            if pause > 0.0:
                self._shift(due, pause)
            log.replug_pause_s = pause
            self.state = "added"
            return True
        if self.state == "added" and (self.back is None or self.back(gone)):
            log.t_back = time.monotonic()
            self.state = "plugged"
        return False

    def _batch(self, now: float) -> tuple[list[tuple[str, dict]], list[str]]:
        """The commands of every report due by ``now + batch_s``, and the mouse of each."""
        commands: list[tuple[str, dict]] = []
        owners: list[str] = []
        log = self.log
        while self.next < len(self.pending) and self.pending[self.next][0] <= now + self.batch_s:
            _, mouse, dx, dy = self.pending[self.next]
            self.next += 1
            if mouse == self.gone and self.state != "plugged":
                log.skipped[mouse] = log.skipped.get(mouse, 0) + 1
                continue
            motion = self.mice.motion_commands(mouse, dx, dy)
            commands += motion
            owners += [mouse] * len(motion)
            log.sent[mouse][0] += dx
            log.sent[mouse][1] += dy
            log.injected += 1
        return commands, owners

    def _send(self, commands: list[tuple[str, dict]], owners: list[str], due: float) -> None:
        """One batch out, due at play time ``due``: its injection times, its skew between
        mice, and a shift of the time line if QEMU took it late."""
        log = self.log
        replies = self.mice.send(commands)
        for (name, _), mouse, t in zip(commands, owners, replies, strict=True):
            if name == "input-send-event":  # one guest report each (8 ms polls)
                log.injected_at[mouse].append(t)
        # when each mouse's motion was in: the reply to its last command
        done = {m: t for m, t in zip(owners, replies, strict=True)}
        skew = max(done.values()) - min(done.values())
        if skew > self.skew_s:
            # QEMU stalled inside the batch, between two mice: the first one's motion went
            # in that much before the last one's, a skew between the mice that the
            # time-line shifts cannot express (no robot makes it; the gate sees it). A stall
            # before the batch delays every mouse alike (a time-line shift). Below skew_s
            # (three of the guest's 8 ms polls) it is the rig's own timing.
            log.skewed_batches += 1
            log.skew_max_s = max(log.skew_max_s, skew)
        went_in = max(replies) - self.t0 - due
        if went_in > self.stall_s:
            # QEMU took the batch that late (this VM pauses as a whole: the replies and the
            # injections alike): the motion resumes from this batch on, so that the next
            # one does not follow it at once, bunched
            self._stall(due, went_in)
        self.late.append(time.monotonic() - self.t0 - due)

    def _finish(self) -> PlayLog:
        log = self.log
        log.wall_s = time.monotonic() - self.t0
        late = sorted(self.late)
        log.late_ms_median = 1e3 * late[len(late) // 2] if late else 0.0
        log.late_ms_max = 1e3 * late[-1] if late else 0.0
        return log
