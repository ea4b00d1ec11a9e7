"""The motion run's tolerances, stated once.

- rig replay vs truth, at every rest between moves and at the end: position error
  <= 2 x the host replay's + 8 mm, heading <= 2 x the host replay's + 1 deg. The added
  part is the rig's timing, which the simulation does not have: every report time is
  quantised to an 8 ms poll against a 40 ms report interval (the parameters state it as
  ``report_jitter_s`` = 8 ms / sqrt(12)). Measured on a run without stalls, at 4x slow
  motion (32 ms): rig replay 1.6 mm / 0.03 deg, host replay 0.16 mm / 0.03 deg. A failed
  check in a disturbed run is an expected failure, not a fail (:mod:`hil.disturbance`);
- live TUM vs replay of its recording: <= 0.5 mm and 0.05 deg all along (the same frames;
  only the framer's timer flushes differ);
- unplugged run vs an uninterrupted run of the same motion, the worse of the clean rig run
  and the host replay of the unplugged run's injected motion with every mouse (the two
  rig runs' stalls differ): error <= 2 x + 3 mm / 0.3 deg. The heading floor is the two
  remaining mice's timing: their reports are mis-timed against each other by up to a poll
  (1.3 mm of travel, 20 counts, on a 104 mm baseline), which the three mice of the clean run
  average out and two cannot (tests/devices/test_unplug_timing.py measures it on the host); the
  position floor is that heading over the arc's 566 mm chord.
"""

from __future__ import annotations

import math

POS_FACTOR, POS_FLOOR_MM = 2.0, 8.0
PHI_FACTOR, PHI_FLOOR_DEG = 2.0, 1.0
LIVE_POS_MM, LIVE_PHI_RAD = 0.5, math.radians(0.05)
UNPLUG_FACTOR = 2.0
UNPLUG_POS_FLOOR_MM, UNPLUG_PHI_FLOOR_DEG = 3.0, 0.3
