"""How the simulated robot's mice are polled: rate, phase, jitter, latency, saturation."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MouseConfig:
    """How one mouse is polled.

    rate_hz: polls per second (125, 500, 1000 ...). phase_s: time of the first poll in
    [0, 1/rate); None draws it from the seed. jitter_s: standard deviation of each poll's
    gaussian jitter, clipped at ``jitter_clip_s`` (None: min(3 sigma, a quarter period)).
    usb_latency_s: constant delay from poll to report timestamp. count_limit: the largest
    count per axis in one report (32767 for 16-bit reports, 127 for 8-bit HID mice).
    saturation_carry: True keeps the excess of a saturated report for the next one; False
    (a sensor register overflowing) loses it, counted in ``SensorTruth.lost_counts``.
    sample_lead_max_s: the mouse's firmware reads its sensor at an instant uniform in
    this long before the poll, unsynchronised, while the report is stamped at the poll:
    each report's motion is misplaced by up to this much (0.1 ms rms about its mean at
    the default; at most a quarter period is used), which the estimator's
    ``report_jitter_s`` stands for. 0 samples at the poll (a kinder mouse than most).
    unplug_notice_s: an unplugged mouse's reports stop at once, but the host learns of
    it (ENODEV) only when the USB core sees the port change: a few ms on a root port, up
    to the hub's status interval (256 ms) behind a hub; measured on the QEMU rig, 85 ms
    from the last report. Meanwhile the mouse is silent while the others move.
    rounds_down: the firmware reports the integer part of its unreported travel rounded
    down (an arithmetic shift of a two's-complement accumulator) rather than toward zero
    (C's integer division, the default): no dead band when an axis reverses.
    """

    rate_hz: float = 1000.0
    phase_s: float | None = None
    jitter_s: float = 50e-6
    jitter_clip_s: float | None = None
    usb_latency_s: float = 0.0
    count_limit: int = 32767
    saturation_carry: bool = False
    sample_lead_max_s: float = 0.35e-3
    unplug_notice_s: float = 0.03
    rounds_down: bool = False

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz
