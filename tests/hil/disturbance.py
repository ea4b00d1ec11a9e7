"""When a failed accuracy check of the motion run is the rig's fault, not trimouse's.

The host's stalls are this VM's: it pauses every 0.5 s for 15-130 ms (a 1 ms sleep of an
idle, memory-locked process wakes that late; not DAMON, measured with it off), so a run
has none to ~45 of them. Pauses over LONG_PAUSE_S (50 ms) disturb a run: the accuracy
checks then count a failure as expected (:func:`expected_to_fail_if_disturbed`; measured in
such runs: clean rig replay up to 23 mm against a 0.9 mm stall-aware baseline, unplugged
runs up to 26 mm, with coasts of statistics 1000-40000 right after the pauses). In a
quiet hour the runs have no such pause and the checks must pass (measured: 1.2-1.6 mm).

QEMU may also stall between two mice's injections of one batch (PlayLog.skewed_batches):
its mice are then skewed against each other by up to the stall (0.03-0.2 s), which no
robot does and the time-line shifts of the baseline cannot express (measured on a recording
with many: rig 28.8 mm / 3.5 deg, baseline 3.4 mm / 1.8 deg at the end; with one 65 ms
skew the checks passed).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import pytest

from .timeline import PlayLog

# a pause of the whole injected motion longer than this disturbs the run
LONG_PAUSE_S = 0.05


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
    late = np.asarray(lateness) - np.percentile(lateness, 5)
    return int(np.count_nonzero(late > limit_s)), float(late.max())


def disturbances(name: str, log: PlayLog, late: tuple[int, float] | None) -> list[str]:
    """What disturbed the run ``name`` (its PlayLog and :func:`late_deliveries`), one
    sentence each; empty for an undisturbed run."""
    why = []
    if log.skewed_batches:
        why.append(
            f"{name} run: QEMU stalled between mice in {log.skewed_batches} batches of"
            f" injections (up to {log.skew_max_s:.3f} s)"
        )
    if late is None:
        why.append(f"{name} run: its reports do not pair off with the injections")
    elif late[0]:
        why.append(
            f"{name} run: {late[0]} reports stamped late by a pause after their"
            f" injection (up to {late[1]:.3f} s)"
        )
    long = [d for _, d in log.shifts if d > LONG_PAUSE_S]
    if long:
        why.append(
            f"{name} run: {len(long)} pauses of the whole motion over"
            f" {1e3 * LONG_PAUSE_S:.0f} ms (up to {max(long):.3f} s)"
        )
    return why


@contextlib.contextmanager
def expected_to_fail_if_disturbed(r: dict, *runs: str) -> Iterator[None]:
    """A failed check is an expected failure when one of ``runs`` of the motion run ``r``
    was disturbed (the module docstring): QEMU stalled between two mice's injections, a
    report was stamped late by a pause after its injection, or the whole motion paused for
    more than LONG_PAUSE_S (the injected motion then stops and goes again abruptly, each
    mouse at its own report, which no robot does): the rig, not trimouse. A disturbed run
    whose checks pass is a pass; an undisturbed one must pass."""
    try:
        yield
    except AssertionError as err:
        why = [w for n in runs for w in disturbances(n, r[n]["log"], r[n]["late"])]
        if not why:
            raise
        why_text = "; ".join(why)
        pytest.xfail(f"{why_text}; the check: {err}"[:2000])
