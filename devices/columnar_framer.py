"""The framer on columns: the streaming framer's rules (devices.framer) on arrays of items.

A replay does not need one Python object per report: :class:`ItemColumns` holds a chunk
of a log's reports and status changes as arrays, and :class:`ColumnarFramer` turns chunk
after chunk into :class:`estimator.records.FrameBatch` in one compiled call each
(devices.framer_kernels), with the streaming framer's state carried between chunks, so
that memory stays flat in the log's length. The frames are the streaming framer's to the
last bit (``tests/test_columnar.py``); the live pipeline keeps the streaming one, where
reports come one at a time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from trimouse.devices import framer_kernels as fk
from trimouse.devices.framer import (
    _GAP_HISTORY,
    DEFAULT_INTERVAL_S,
    checked_period,
    known_intervals,
)
from trimouse.estimator.records import FrameBatch, Report, SensorStatus, SourceItem, Watermark

_MAX_ABSENCES = 1024  # per sensor at a time: absences end and are dropped as frames pass
_MAX_PENDING = 4096  # frames touched by reports and not yet emitted (a few in practice)
_OUT_FRAMES = 16384  # frames per compiled call before the output is handed back


@dataclass(frozen=True)
class ItemColumns:
    """A chunk of a source's items as columns, in the source's order.

    ``kind`` (N,) int64: :data:`devices.framer_kernels.KIND_REPORT` or ``KIND_STATUS``;
    ``t_s`` (N,); ``sensor`` (N,) int64, 1-3; ``a`` and ``b`` (N,) float64: a report's
    (dx, dy), a status's (connected 1/0, dropped); ``line`` (N,) the file line of each
    item where a file gave it (for messages), else empty.
    """

    kind: np.ndarray
    t_s: np.ndarray
    sensor: np.ndarray
    a: np.ndarray
    b: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @classmethod
    def reports(
        cls, t_s: np.ndarray, sensor: np.ndarray, dx: np.ndarray, dy: np.ndarray
    ) -> ItemColumns:
        n = int(np.asarray(t_s).shape[0])
        return cls(
            np.zeros(n, dtype=np.int64),
            np.asarray(t_s, dtype=float),
            np.asarray(sensor, dtype=np.int64),
            np.asarray(dx, dtype=float),
            np.asarray(dy, dtype=float),
        )

    @classmethod
    def from_items(cls, items: Iterable[SourceItem]) -> ItemColumns:
        """Reports and status changes as columns (watermarks carry no data: dropped)."""
        rows = []
        for it in items:
            if isinstance(it, Report):
                rows.append((fk.KIND_REPORT, it.t_s, it.sensor, it.dx, it.dy))
            elif isinstance(it, SensorStatus):
                rows.append(
                    (fk.KIND_STATUS, it.t_s, it.sensor, float(it.connected), float(it.dropped))
                )
            elif not isinstance(it, Watermark):
                raise TypeError(f"not a source item: {it!r}")
        arr = np.array(rows, dtype=float).reshape(-1, 5)
        return cls(
            arr[:, 0].astype(np.int64),
            arr[:, 1].copy(),
            arr[:, 2].astype(np.int64),
            arr[:, 3].copy(),
            arr[:, 4].copy(),
        )


class ColumnarFramer:
    """:class:`devices.framer.Framer` for chunks of columns (same arguments, same frames)."""

    def __init__(
        self,
        frame_period_s: float,
        report_interval_s: Iterable[float | None] | None = None,
        t0_s: float | None = None,
    ) -> None:
        self.frame_period_s = checked_period(frame_period_s)
        known = known_intervals(report_interval_s)
        self._fs = np.zeros(fk.N_FS)
        self._fs[fk.F_PERIOD] = self.frame_period_s
        self._fs[fk.F_NOW] = -math.inf
        if t0_s is not None:
            self._fs[fk.F_T0], self._fs[fk.F_HAS_T0] = t0_s, 1.0
        self._meter_f = np.zeros((3, 3))
        for i, k in enumerate(known):
            self._meter_f[i] = (k, k, 1.0) if k else (DEFAULT_INTERVAL_S, 0.0, 0.0)
        self._meter_i = np.zeros((3, 2), dtype=np.int64)
        self._gaps = np.zeros((3, _GAP_HISTORY))
        self._last_t = np.full(3, np.nan)
        self._connected = np.ones(3)
        self._absences = np.zeros((3, _MAX_ABSENCES, 2))
        self._n_abs = np.zeros(3, dtype=np.int64)
        self._p_key = np.zeros(_MAX_PENDING, dtype=np.int64)
        self._p_counts = np.zeros((_MAX_PENDING, 6))
        self._p_nrep = np.zeros((_MAX_PENDING, 3), dtype=np.int64)
        self._p_present = np.zeros((_MAX_PENDING, 3))
        self._totals = np.zeros((3, 4))  # per sensor: reports, sum dx, sum dy, dropped
        self._o_k = np.zeros(_OUT_FRAMES, dtype=np.int64)
        self._o_counts = np.zeros((_OUT_FRAMES, 6))
        self._o_nrep = np.zeros((_OUT_FRAMES, 3), dtype=np.int64)
        self._o_present = np.zeros((_OUT_FRAMES, 3), dtype=bool)
        self._o_interval = np.zeros((_OUT_FRAMES, 3))

    @property
    def report_intervals_s(self) -> tuple[float, float, float]:
        return tuple(float(v) for v in self._meter_f[:, 0])  # type: ignore[return-value]

    @property
    def report_counts(self) -> list[int]:
        return [int(v) for v in self._totals[:, 0]]

    @property
    def count_totals(self) -> list[list[int]]:
        return [[int(a), int(b)] for a, b in self._totals[:, 1:3]]

    @property
    def dropped(self) -> list[int]:
        return [int(v) for v in self._totals[:, 3]]

    @property
    def now_s(self) -> float:
        return float(self._fs[fk.F_NOW])

    def push(self, items: ItemColumns) -> FrameBatch:
        """Take a chunk of items; the frames that can no longer change."""
        return self._run(items, final=False)

    def finish(self) -> FrameBatch:
        """The frames left at the stream's end (the streaming framer's final flush)."""
        return self._run(
            ItemColumns.reports(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0)), final=True
        )

    def _run(self, items: ItemColumns, final: bool) -> FrameBatch:
        parts = []
        taken = 0
        n = len(items)
        while True:
            self._fs[fk.F_OUT] = 0
            status, used = fk.frame_items(
                items.kind[taken:],
                items.t_s[taken:],
                items.sensor[taken:],
                items.a[taken:],
                items.b[taken:],
                n - taken,
                final,
                self._fs,
                self._meter_f,
                self._meter_i,
                self._gaps,
                self._last_t,
                self._connected,
                self._absences,
                self._n_abs,
                self._p_key,
                self._p_counts,
                self._p_nrep,
                self._p_present,
                self._totals,
                self._o_k,
                self._o_counts,
                self._o_nrep,
                self._o_present,
                self._o_interval,
            )
            parts.append(self._take())
            taken += used
            if status == fk.OK:
                break
            if status == fk.TIME_BACKWARDS:
                raise ValueError(
                    f"items must be time-ordered: {items.t_s[taken]} after {self.now_s}"
                )
            if status != fk.NEED_ROOM:
                raise ValueError(
                    f"framer: too many {'absences' if status == 3 else 'frames'} pending at once"
                )
        return parts[0] if len(parts) == 1 else _concat(parts)

    def _take(self) -> FrameBatch:
        m = int(self._fs[fk.F_OUT])
        k = self._o_k[:m]
        t0, period = self._fs[fk.F_T0], self.frame_period_s
        return FrameBatch(
            t0 + k * period,
            t0 + (k + 1) * period,
            self._o_counts[:m].copy(),
            self._o_present[:m].copy(),
            self._o_nrep[:m].copy(),
            self._o_interval[:m].copy(),
        )


def _concat(parts: list[FrameBatch]) -> FrameBatch:
    return FrameBatch(
        *(
            np.concatenate([getattr(p, f) for p in parts])
            for f in ("t_start_s", "t_end_s", "counts", "present", "n_reports", "report_interval_s")
        )
    )
