"""numba kernels of the columnar framer (devices.columnar_framer): the streaming framer's
rules (devices.framer) applied to arrays of items, operation for operation, so that both
give the same frames to the last bit.

The framer's state lives in a few arrays the caller owns (see ``ColumnarFramer``), so a
log is framed chunk by chunk in constant memory:

``fs`` (float64): [t0, now, frame period, has_t0, has_next, next_k, frames out]
``meter_f`` (3, 3): per sensor [value_s, known_s (0: measured), measured]
``meter_i`` (3, 2): per sensor [gap count, since recompute]; ``gaps`` (3, 32)
``last_t`` (3,): last report time, NaN when none; ``connected`` (3,) 1.0 / 0.0
``absences`` (3, A, 2): [from, to] (to NaN while open); ``n_abs`` (3,)
the pending frames (the streaming framer's dict, as arrays of at most P entries, few in
use): ``p_key`` (P,) frame index, ``p_counts`` (P, 6), ``p_nrep`` (P, 3), ``p_present``
(P, 3); their number in ``fs[F_PENDING]``
"""

from __future__ import annotations

import math

import numpy as np

# the streaming framer's constants (devices.framer), one source
from trimouse.devices.framer import (
    _GAP_HISTORY,
    _GAP_PERCENTILE,
    _MAX_GAP_S,
    _MIN_GAPS,
    _RECOMPUTE_EVERY,
)
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator.records import N_SENSORS

KIND_REPORT, KIND_STATUS = 0, 1
F_T0, F_NOW, F_PERIOD, F_HAS_T0, F_HAS_NEXT, F_NEXT, F_OUT = 0, 1, 2, 3, 4, 5, 6
F_PENDING, F_FLUSHING, F_HORIZON, F_FINAL = 7, 8, 9, 10
N_FS = 11
OK, NEED_ROOM, TIME_BACKWARDS, TOO_MANY_ABSENCES, TOO_MANY_PENDING = 0, 1, 2, 3, 4
_Q = _GAP_PERCENTILE / 100.0


@njit(cache=CACHE)
def _percentile(values, n):
    """numpy's np.percentile(values[:n], _GAP_PERCENTILE), 'linear', to the bit."""
    s = np.sort(values[:n])
    vi = (n - 1) * _Q
    lo = int(math.floor(vi))
    hi = min(lo + 1, n - 1)
    g = vi - lo
    a, b = s[lo], s[hi]
    diff = b - a
    if g >= 0.5:
        return b - diff * (1.0 - g)
    return a + diff * g


@njit(cache=CACHE)
def _add_gap(i, gap, meter_f, meter_i, gaps):
    if meter_f[i, 1] != 0.0 or not (0.0 < gap < _MAX_GAP_S):
        return
    n = meter_i[i, 0]
    if n == _GAP_HISTORY:  # drop the oldest
        for j in range(n - 1):
            gaps[i, j] = gaps[i, j + 1]
        n -= 1
    gaps[i, n] = gap
    n += 1
    meter_i[i, 0] = n
    meter_i[i, 1] += 1
    if n >= _MIN_GAPS and (meter_f[i, 2] == 0.0 or meter_i[i, 1] >= _RECOMPUTE_EVERY):
        meter_f[i, 0] = _percentile(gaps[i], n)
        meter_f[i, 2] = 1.0
        meter_i[i, 1] = 0


@njit(cache=CACHE)
def _max_interval(meter_f):
    return max(meter_f[0, 0], max(meter_f[1, 0], meter_f[2, 0]))


@njit(cache=CACHE)
def _index(fs, t):
    return math.ceil((t - fs[F_T0]) / fs[F_PERIOD]) - 1


@njit(cache=CACHE)
def _start(fs, k):
    return fs[F_T0] + k * fs[F_PERIOD]


@njit(cache=CACHE)
def _end(fs, k):
    return fs[F_T0] + (k + 1) * fs[F_PERIOD]


@njit(cache=CACHE)
def _present(fs, k, i, absences, n_abs):
    start, end = _start(fs, k), _end(fs, k)
    for a in range(n_abs[i]):
        to = absences[i, a, 1]
        if absences[i, a, 0] < end and (math.isnan(to) or to > start):
            return 0.0
    return 1.0


@njit(cache=CACHE)
def _find(fs, k, p_key):
    for r in range(int(fs[F_PENDING])):
        if p_key[r] == k:
            return r
    return -1


@njit(cache=CACHE)
def _slot(fs, k, pend, absences, n_abs):
    """Frame k's pending entry (made, with its presence at this moment, if new); -1 if full."""
    p_key, p_counts, p_nrep, p_present = pend
    r = _find(fs, k, p_key)
    if r >= 0:
        return r
    r = int(fs[F_PENDING])
    if r >= p_key.shape[0]:
        return -1
    fs[F_PENDING] = r + 1
    p_key[r] = k
    for c in range(6):
        p_counts[r, c] = 0.0
    for i in range(3):
        p_nrep[r, i] = 0
        p_present[r, i] = _present(fs, k, i, absences, n_abs)
    return r


@njit(cache=CACHE)
def _reconnect(i, t, connected, absences, n_abs):
    connected[i] = 1.0
    n = n_abs[i]
    if n > 0 and math.isnan(absences[i, n - 1, 1]):
        absences[i, n - 1, 1] = t


@njit(cache=CACHE)
def _emit(fs, meter_f, pend, absences, n_abs, out):
    """Frame fs[F_NEXT] into row fs[F_OUT] of ``out``; ``pend`` (key, counts, reports,
    present) and ``out`` (k, counts, reports, present, interval): the arrays of the
    module docstring, as tuples."""
    p_key, p_counts, p_nrep, p_present = pend
    o_k, o_counts, o_nrep, o_present, o_interval = out
    k = int(fs[F_NEXT])
    j = int(fs[F_OUT])
    r = _find(fs, k, p_key)
    if r >= 0:
        for c in range(6):
            o_counts[j, c] = p_counts[r, c]
        for i in range(3):
            o_nrep[j, i] = p_nrep[r, i]
            o_present[j, i] = p_present[r, i] != 0.0
        last = int(fs[F_PENDING]) - 1  # the last entry takes its place
        if r != last:
            p_key[r] = p_key[last]
            for c in range(6):
                p_counts[r, c] = p_counts[last, c]
            for i in range(3):
                p_nrep[r, i] = p_nrep[last, i]
                p_present[r, i] = p_present[last, i]
        fs[F_PENDING] = last
    else:
        for c in range(6):
            o_counts[j, c] = 0.0
        for i in range(3):
            o_nrep[j, i] = 0
            o_present[j, i] = _present(fs, k, i, absences, n_abs) != 0.0
    start = _start(fs, k)
    o_k[j] = k
    for i in range(3):
        o_interval[j, i] = meter_f[i, 0]
        # those ended before this frame are done with
        drop = 0
        while drop < n_abs[i]:
            to = absences[i, drop, 1]
            if math.isnan(to) or to > start:
                break
            drop += 1
        if drop:
            n = n_abs[i] - drop
            for a in range(n):
                absences[i, a, 0] = absences[i, a + drop, 0]
                absences[i, a, 1] = absences[i, a + drop, 1]
            n_abs[i] = n
    fs[F_NEXT] = k + 1
    fs[F_OUT] = j + 1


@njit(cache=CACHE)
def _flush(fs, meter_f, pend, absences, n_abs, out):
    """Emit the frames up to the horizon in ``fs`` (devices.framer.Framer.flush); NEED_ROOM
    when the output is full, the flush then left standing for the next call."""
    cap = out[0].shape[0]
    horizon = fs[F_HORIZON]
    final = fs[F_FINAL] != 0.0
    now = fs[F_NOW]
    while _end(fs, int(fs[F_NEXT])) <= horizon + 1e-12 or (
        final and _start(fs, int(fs[F_NEXT])) < now
    ):
        if fs[F_OUT] >= cap:
            return NEED_ROOM
        _emit(fs, meter_f, pend, absences, n_abs, out)
    fs[F_FLUSHING] = 0.0
    return OK


# The per-item steps below are inlined into frame_items: a call (its array arguments'
# reference counts) costs more than the rest of an item's work.


@njit(cache=CACHE, inline="always")
def _first_item(fs, t, meter_f):
    """The frame grid's origin and the first frame to emit, from the first item's time."""
    period = fs[F_PERIOD]
    if fs[F_HAS_T0] == 0.0:
        lead = _max_interval(meter_f)
        fs[F_T0] = math.floor((t - lead) / period) * period
        fs[F_HAS_T0] = 1.0
    if fs[F_HAS_NEXT] == 0.0:
        fs[F_NEXT] = _index(fs, t - _max_interval(meter_f))
        fs[F_HAS_NEXT] = 1.0


@njit(cache=CACHE, inline="always")
def _spread(i, dx, dy, t, start, first_k, last_k, fs, pend, absences, n_abs):
    """A report whose window spans frames ``first_k`` to ``last_k``: its counts shared by
    the overlaps, the last frame taking the remainder. OK or TOO_MANY_PENDING."""
    p_counts, p_nrep = pend[1], pend[2]
    window_start = max(start, _start(fs, first_k))
    length = t - window_start
    given_x = 0.0
    given_y = 0.0
    for k in range(first_k, last_k + 1):
        r = _slot(fs, k, pend, absences, n_abs)
        if r < 0:
            return TOO_MANY_PENDING
        if k == last_k:
            share_x, share_y = dx - given_x, dy - given_y
        else:
            overlap = min(_end(fs, k), t) - max(_start(fs, k), window_start)
            fraction = overlap / length if length > 0.0 else 0.0
            share_x, share_y = dx * fraction, dy * fraction
            given_x += share_x
            given_y += share_y
        p_counts[r, 2 * i] += share_x
        p_counts[r, 2 * i + 1] += share_y
        p_nrep[r, i] += 1
    return OK


@njit(cache=CACHE, inline="always")
def _report(i, t, dx, dy, fs, meter, last_t, connected, absences, n_abs, pend, totals):
    """A report of sensor ``i`` (0-2) into the pending frames its window overlaps (the
    interval meter fed first). OK or TOO_MANY_PENDING."""
    meter_f, meter_i, gaps = meter
    p_key, p_counts, p_nrep = pend[0], pend[1], pend[2]
    previous = last_t[i]
    gap = t - previous
    if meter_f[i, 1] == 0.0 and 0.0 < gap < _MAX_GAP_S:  # (NaN: no previous)
        _add_gap(i, gap, meter_f, meter_i, gaps)
    interval = meter_f[i, 0]
    if not math.isnan(previous) and t - previous < 1.5 * interval:
        start = previous
    else:
        start = t - interval
    last_t[i] = t
    totals[i, 0] += 1
    totals[i, 1] += dx
    totals[i, 2] += dy
    if connected[i] == 0.0:
        _reconnect(i, start, connected, absences, n_abs)
    next_k = int(fs[F_NEXT])
    first_k = max(_index(fs, start) if t > start else _index(fs, t), next_k)
    last_k = _index(fs, t)
    if last_k < next_k:
        first_k = last_k = next_k
    if first_k != last_k:
        return _spread(i, dx, dy, t, start, first_k, last_k, fs, pend, absences, n_abs)
    r = -1  # _slot's search, here: most reports land in a pending frame
    for q in range(int(fs[F_PENDING])):
        if p_key[q] == last_k:
            r = q
            break
    if r < 0:
        r = _slot(fs, last_k, pend, absences, n_abs)
    if r < 0:
        return TOO_MANY_PENDING
    p_counts[r, 2 * i] += dx
    p_counts[r, 2 * i + 1] += dy
    p_nrep[r, i] += 1
    return OK


@njit(cache=CACHE, inline="always")
def _status(i, t, now_connected, dropped, fs, meter_f, last_t, connected, absences, n_abs,
            pend, totals):  # fmt: skip
    """A status of sensor ``i`` (0-2): dropped reports make the frames they fall in
    incomplete; a disconnection opens an absence, a reconnection closes it. OK,
    TOO_MANY_PENDING or TOO_MANY_ABSENCES."""
    p_key, p_present = pend[0], pend[3]
    if dropped:
        totals[i, 3] += dropped
        interval = meter_f[i, 0]
        lo = max(_index(fs, t - interval), int(fs[F_NEXT]))
        for k in range(lo, _index(fs, t) + 1):
            r = _slot(fs, k, pend, absences, n_abs)
            if r < 0:
                return TOO_MANY_PENDING
            p_present[r, i] = 0.0
    if now_connected == 0:
        last = last_t[i]
        since = t if math.isnan(last) else min(last, t)
        if connected[i] != 0.0:
            m = n_abs[i]
            if m >= absences.shape[1]:
                return TOO_MANY_ABSENCES
            absences[i, m, 0] = since
            absences[i, m, 1] = np.nan
            n_abs[i] = m + 1
        connected[i] = 0.0
        last_t[i] = np.nan
        for r in range(int(fs[F_PENDING])):  # those made later ask _present
            if _end(fs, p_key[r]) > since:
                p_present[r, i] = 0.0
    elif connected[i] == 0.0:
        _reconnect(i, t, connected, absences, n_abs)
        last_t[i] = np.nan
    return OK


@njit(cache=CACHE, inline="always")
def _horizon(t, period, meter_f, connected, last_t):
    """The time up to which no later item can reach a frame: a report's longest window
    back, or (devices.framer.Framer._heard_up_to) the time every connected mouse has
    reported by, if later."""
    horizon = t - (1.5 * _max_interval(meter_f) + period)
    heard = math.inf
    for s in range(N_SENSORS):
        if connected[s] == 0.0 or math.isnan(last_t[s]):  # NaN: no report since
            heard = -math.inf
            break
        heard = min(heard, last_t[s])
    if heard > horizon:
        horizon = heard
    return horizon


@njit(cache=CACHE)
def frame_items(
    kind, t_in, sensor, a_in, b_in, n_items, final,
    fs, meter_f, meter_i, gaps, last_t, connected, absences, n_abs,
    p_key, p_counts, p_nrep, p_present, totals,
    o_k, o_counts, o_nrep, o_present, o_interval,
):  # fmt: skip
    """Frame ``n_items`` items (devices.framer.Framer.push per item, then its flush), and,
    when ``final``, flush the stream's end. Returns (status, items taken); the frames
    emitted are ``o_*[:fs[F_OUT]]`` (``o_k`` their indices). NEED_ROOM: the output is
    full; the caller empties it (fs[F_OUT] = 0) and calls again with the items not taken."""
    period = fs[F_PERIOD]
    pend = (p_key, p_counts, p_nrep, p_present)
    out = (o_k, o_counts, o_nrep, o_present, o_interval)
    meter = (meter_f, meter_i, gaps)
    if fs[F_FLUSHING] != 0.0:  # a flush the last call could not finish
        if _flush(fs, meter_f, pend, absences, n_abs, out):
            return NEED_ROOM, 0
    for n in range(n_items):
        t = t_in[n]
        if t < fs[F_NOW]:
            return TIME_BACKWARDS, n
        fs[F_NOW] = t
        _first_item(fs, t, meter_f)
        i = sensor[n] - 1
        if kind[n] == KIND_REPORT:
            status = _report(i, t, a_in[n], b_in[n], fs, meter, last_t, connected, absences,
                             n_abs, pend, totals)  # fmt: skip
        else:  # a status: a_in connected (1/0), b_in dropped reports
            status = _status(i, t, a_in[n], b_in[n], fs, meter_f, last_t, connected, absences,
                             n_abs, pend, totals)  # fmt: skip
        if status != OK:
            return status, n
        fs[F_HORIZON] = _horizon(t, period, meter_f, connected, last_t)
        # _flush's own test first: a call costs more than the rest of an item's work, and
        # most items complete no frame
        if fs[F_T0] + (fs[F_NEXT] + 1.0) * period <= fs[F_HORIZON] + 1e-12:
            fs[F_FLUSHING] = 1.0
            if _flush(fs, meter_f, pend, absences, n_abs, out):
                return NEED_ROOM, n + 1
    if final and fs[F_HAS_NEXT] != 0.0:
        fs[F_HORIZON] = fs[F_NOW]
        fs[F_FINAL] = 1.0
        fs[F_FLUSHING] = 1.0
        if _flush(fs, meter_f, pend, absences, n_abs, out):
            return NEED_ROOM, n_items
    return OK, n_items
