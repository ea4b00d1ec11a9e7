"""The simulated mice's reports and status changes merged into one time-ordered stream."""

from __future__ import annotations

import numpy as np
from trimouse.estimator.records import Report, SensorStatus, SourceItem

# one mouse's report times (M,), its sensor, its counts (M, 2), its USB latency
Timeline = tuple[np.ndarray, int, np.ndarray, float]


def merge_reports(timelines: list[Timeline],
                  statuses: list[SensorStatus]) -> list[SourceItem]:
    """All non-empty reports and the status changes, in time order (status first on ties)."""
    ts, sids, dxs, dys = [], [], [], []
    for times, sid, counts, _ in timelines:
        keep = np.any(counts != 0, axis=1)
        ts.append(times[keep])
        sids.append(np.full(int(keep.sum()), sid))
        dxs.append(counts[keep, 0])
        dys.append(counts[keep, 1])
    t = np.concatenate(ts)
    sid = np.concatenate(sids)
    order = np.lexsort((sid, t))
    dx, dy = np.concatenate(dxs)[order], np.concatenate(dys)[order]
    items: list[SourceItem] = [
        Report(tt, ss, xx, yy)
        for tt, ss, xx, yy in zip(t[order].tolist(), sid[order].tolist(), dx.tolist(),
                                  dy.tolist(), strict=True)
    ]
    if statuses:
        statuses = sorted(statuses, key=lambda s: (s.t_s, s.sensor))
        merged: list[SourceItem] = []
        j = 0
        for item in items:
            while j < len(statuses) and statuses[j].t_s <= item.t_s:
                merged.append(statuses[j])
                j += 1
            merged.append(item)
        merged.extend(statuses[j:])
        items = merged
    return items
