"""The recommended false-alarm probability of the parity gate, from a sweep's scores, and
the rule that chose it."""

from __future__ import annotations

from collections.abc import Sequence

from trimouse.gate_scores import Score


def recommend(rows: Sequence[Score], margin: float, min_detection: float
              ) -> tuple[Score, str]:  # fmt: skip
    """The recommended setting and why. The rule: the largest probability whose
    false-alarm rate on fault-free frames is at most ``margin`` times the probability (the
    chi-squared model holds there) and whose detection rate is at least
    ``min_detection``; else the calibrated one that detects most; else, when none is
    calibrated, the one with the fewest false alarms."""
    calibrated = [r for r in rows if not (r.false_alarm > margin * r.pfa)]
    labelled = any(r.counts["fault_frames"] for r in rows)
    if calibrated and labelled:
        detecting = [r for r in calibrated if r.detection >= min_detection]
        if detecting:
            best = max(detecting, key=lambda r: r.pfa)
            return best, (
                f"the largest probability whose false-alarm rate ({best.false_alarm:.2e}) "
                f"is within {margin:g}x its target while detection ({best.detection:.3f}) "
                f"stays >= {min_detection:g}"
            )
        best = max(calibrated, key=lambda r: (r.detection, -r.pfa))
        return best, (
            f"no setting detects >= {min_detection:g} of the faulty frames within its "
            f"false-alarm target; this one detects most ({best.detection:.3f}) with a "
            f"false-alarm rate ({best.false_alarm:.2e}) within {margin:g}x its target"
        )
    if calibrated:
        best = max(calibrated, key=lambda r: r.pfa)
        return best, (
            f"no fault labels: the largest probability whose alarm rate "
            f"({best.false_alarm:.2e}) is within {margin:g}x its target"
        )
    best = min(rows, key=lambda r: (r.false_alarm, r.pfa))
    return best, (
        f"no setting's false-alarm rate is within {margin:g}x its target (the noise model "
        f"is too optimistic for these logs); this one has the fewest ({best.false_alarm:.2e})"
    )
