"""The columnar replay path against the streaming one: the same items from a reports CSV
(or the same refusal), the same frames, the same steps, the same files."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from trimouse.devices.columnar_framer import ColumnarFramer, ItemColumns
from trimouse.devices.framer import Framer
from trimouse.devices.reports_csv import ReportsCsvSource, write_reports_csv
from trimouse.devices.reports_csv_columns import read_columns
from trimouse.devices.simulator import FaultConfig, Interval, ResolutionStep, SimConfig, simulate
from trimouse.devices.source import ListSource
from trimouse.devices.tum import tum_line
from trimouse.estimator.errors import InputError
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Decision, Gate, Method
from trimouse.estimator.records import FrameBatch, Report, SensorStatus

from trimouse.pipeline import ReplaySummary, replay_steps, replay_to_files, stream_steps
from trimouse.sidecars import COVARIANCE_HEADER

MIXED = (125.0, 500.0, 1000.0)


def _hostile_log(seed: int) -> list:
    """A simulated drive with mixed-rate mice, an unplug and return, and reports known lost."""
    faults = FaultConfig(unplugs=(Interval(2, 4.0, 5.5),))
    result = simulate(
        "random", replace(SimConfig.for_surface("flat").with_rates(MIXED), faults=faults), seed
    )
    items = list(result.reports)
    # reports lost (SYN_DROPPED) on sensor 1, and a status that changes nothing
    at = [k for k, it in enumerate(items) if it.t_s > 7.0][0]
    items.insert(at, SensorStatus(items[at].t_s, 1, True, dropped=3, reason="SYN_DROPPED"))
    at = [k for k, it in enumerate(items) if it.t_s > 9.0][0]
    items.insert(at, SensorStatus(items[at].t_s, 3, True))
    return items


def _streaming(items: list, period: float, known) -> FrameBatch:
    return FrameBatch.from_frames(list(Framer(period, known).frames(items)))


def _columnar(items: list, period: float, known, chunks: list[int]) -> FrameBatch:
    cols = ItemColumns.from_items(items)
    framer = ColumnarFramer(period, known)
    parts, start = [], 0
    for end in [*chunks, len(cols)]:
        sl = slice(start, end)
        parts.append(
            framer.push(
                ItemColumns(cols.kind[sl], cols.t_s[sl], cols.sensor[sl], cols.a[sl], cols.b[sl])
            )
        )
        start = end
    parts.append(framer.finish())
    return FrameBatch(
        *(
            np.concatenate([getattr(p, f) for p in parts])
            for f in ("t_start_s", "t_end_s", "counts", "present", "n_reports", "report_interval_s")
        )
    )


@pytest.mark.parametrize(
    ("period", "known"),
    [
        (0.008, (0.008, 0.002, 0.001)),  # intervals given
        (0.008, None),  # measured online from the gaps
        (0.001, None),  # frames shorter than the slow mouse's interval
    ],
)
def test_columnar_frames_are_the_streaming_frames_to_the_last_bit(period, known) -> None:
    # GIVEN a hostile log (mixed rates, an unplug with its late ENODEV, a return, lost
    # reports), WHEN it is framed by both framers, the columnar one in uneven chunks,
    # THEN every frame is the same, count by count, bit for bit
    items = _hostile_log(5)
    ref = _streaming(items, period, known)
    rng = np.random.default_rng(3)
    chunks = sorted(rng.choice(len(items), size=7, replace=False).tolist())
    got = _columnar(items, period, known, chunks)
    assert len(ref) == len(got) > 1000
    for field in ("t_start_s", "t_end_s", "counts", "present", "n_reports", "report_interval_s"):
        np.testing.assert_array_equal(getattr(got, field), getattr(ref, field), err_msg=field)
    # and the log had what it should: absences, drops, measured intervals
    assert not ref.present.all() and (ref.n_reports > 1).any()


def test_columnar_framer_keeps_its_totals_and_intervals() -> None:
    items = _hostile_log(6)
    stream = Framer(0.008)
    frames = list(stream.frames(items))
    col = ColumnarFramer(0.008)
    out = col.push(ItemColumns.from_items(items))
    out_end = col.finish()
    assert len(out) + len(out_end) == len(frames)
    assert col.report_counts == stream.report_counts
    assert col.count_totals == stream.count_totals
    assert col.dropped == stream.dropped
    assert col.report_intervals_s == stream.report_intervals_s


def test_a_long_silence_is_framed_whatever_the_output_room() -> None:
    # GIVEN two reports 10 minutes apart at 1 ms frames (600 000 empty frames between)
    cols = ItemColumns.reports(
        np.array([1.0, 601.0]), np.array([1, 1]), np.array([3, 2]), np.array([0, 1])
    )
    framer = ColumnarFramer(0.001, (0.001, None, None))
    frames = framer.push(cols)
    end = framer.finish()
    # THEN every frame comes (the streaming framer's frames), counts kept
    items = [Report(1.0, 1, 3, 0), Report(601.0, 1, 2, 1)]
    ref = list(Framer(0.001, (0.001, None, None)).frames(items))
    assert len(frames) + len(end) == len(ref) > 600_000
    assert frames.counts.sum() + end.counts.sum() == 6.0


def test_time_going_backwards_is_refused() -> None:
    cols = ItemColumns.reports(
        np.array([1.0, 0.5]), np.array([1, 1]), np.array([1, 1]), np.array([0, 0])
    )
    with pytest.raises(ValueError, match="time-ordered"):
        ColumnarFramer(0.008).push(cols)


# --- the whole path: reader, estimators, files ---------------------------------------------

FAULTY = FaultConfig(
    unplugs=(Interval(2, 4.0, 5.5),),
    bursts=(Interval(1, 8.0, 8.4),),
    liftoffs=(Interval(3, 11.0, 11.3),),
    resolution_steps=(ResolutionStep(2, 13.0, 0.08),),
)


def _faulty_drive(seed: int, rates=MIXED, period: float = 0.008):
    config = replace(SimConfig.for_surface("flat").with_rates(rates), faults=FAULTY)
    result = simulate("random", config, seed)
    params = result.true_params
    params = replace(params, estimator=replace(params.estimator, frame_period_s=period))
    items = list(result.reports)
    at = [k for k, it in enumerate(items) if it.t_s > 7.0][0]
    items.insert(at, SensorStatus(items[at].t_s, 1, True, dropped=3, reason="SYN_DROPPED"))
    return items, params


def _same_steps(got: list, ref: list) -> None:
    assert len(got) == len(ref) > 1000
    for a, b in zip(got, ref, strict=True):
        assert a.pose[:4] == b.pose[:4]
        if b.pose.covariance is None:
            assert a.pose.covariance is None
        else:
            np.testing.assert_array_equal(a.pose.covariance, b.pose.covariance)
        assert (a.gate is None) == (b.gate is None)
        if b.gate is not None:
            assert json.dumps(a.gate.to_json_dict()) == json.dumps(b.gate.to_json_dict())
        if b.calibration is None:
            assert a.calibration is None
        else:
            np.testing.assert_array_equal(a.calibration, b.calibration)


@pytest.mark.parametrize(
    ("method", "gate", "period"),
    [
        (Method.EKF, Gate.PARITY, 0.008),
        (Method.EKF, Gate.PARITY, 0.001),
        (Method.EKF, Gate.NONE, 0.008),
        (Method.THESIS, Gate.DISTANCE, 0.008),
        (Method.THESIS, Gate.NONE, 0.004),
        (Method.LSQ, Gate.PARITY, 0.008),
    ],
)
def test_the_columnar_replay_gives_the_streaming_steps_to_the_last_bit(method, gate, period):
    # GIVEN a drive with every kind of frame the Python path takes over: an unplug, a burst
    # of random readings, a lift-off, a resolution step, lost reports, mixed-rate mice
    items, params = _faulty_drive(7, period=period)
    # WHEN it is replayed on both paths
    ref = list(stream_steps(ListSource(items), params, method, gate))
    got = list(replay_steps(ListSource(items), params, method, gate))
    # THEN every step is the same: pose, covariance, gate record, calibration
    _same_steps(got, ref)
    if gate is not Gate.NONE:  # and the drive did exercise the gate's other decisions
        decisions = {s.gate.decision for s in ref}
        assert {Decision.ACCEPT, Decision.IDLE} < decisions, decisions


def _with_implausible_counts(items: list) -> list:
    """Sensor 1 at ~2500x its speed over 6.0-6.2 s, every sensor over 9.5-9.7 s (counts
    held to what a 16-bit report can carry)."""

    def hostile(it) -> bool:
        return isinstance(it, Report) and (
            (it.sensor == 1 and 6.0 <= it.t_s < 6.2) or 9.5 <= it.t_s < 9.7
        )

    def wild(count: int) -> int:
        return int(np.clip(count * 2500, -32767, 32767))

    return [Report(it.t_s, it.sensor, wild(it.dx), wild(it.dy)) if hostile(it) else it
            for it in items]  # fmt: skip


@pytest.mark.parametrize(
    ("method", "gate"),
    [
        (Method.EKF, Gate.PARITY),
        (Method.EKF, Gate.NONE),
        (Method.THESIS, Gate.DISTANCE),
        (Method.LSQ, Gate.PARITY),
    ],
)
def test_implausible_counts_are_screened_alike_on_both_paths(method, gate):
    # GIVEN the faulty drive with counts no robot makes, on one sensor and then on all
    items, params = _faulty_drive(7)
    items = _with_implausible_counts(items)
    # WHEN it is replayed on both paths
    ref_summary, got_summary = ReplaySummary(), ReplaySummary()
    ref = list(stream_steps(ListSource(items), params, method, gate, summary=ref_summary))
    got = list(replay_steps(ListSource(items), params, method, gate, summary=got_summary))
    # THEN every step is the same, and so is what the screen counted
    _same_steps(got, ref)
    for name in ("decisions", "implausible_frames", "implausible_by_sensor", "implausible_coasted"):
        assert getattr(got_summary, name) == getattr(ref_summary, name), name
    assert ref_summary.implausible_frames > 40 and ref_summary.implausible_coasted > 15
    if gate is not Gate.NONE:
        decisions = [s.gate.decision for s in ref]
        assert decisions.count(Decision.IMPLAUSIBLE) == ref_summary.implausible_frames
    assert all(np.isfinite(s.pose[1:4]).all() for s in ref)


def test_replay_files_are_those_of_the_streaming_path(tmp_path: Path) -> None:
    # GIVEN a faulty drive's reports CSV (with status comments)
    items, params = _faulty_drive(8)
    log = tmp_path / "reports.csv"
    write_reports_csv(log, items)
    for method in (Method.EKF, Method.THESIS):
        gate = default_gate(method)
        out = {k: tmp_path / f"{method.value}.{k}" for k in ("tum", "gates", "cov")}
        # WHEN replayed to files on the columnar path
        replay_to_files(log, params, out["tum"], method=method, gate=gate,
                        gate_log=out["gates"], covariance_out=out["cov"])  # fmt: skip
        # THEN the files are what the streaming steps write, character for character
        steps = list(stream_steps(ReportsCsvSource(log), params, method, gate))
        assert out["tum"].read_text() == "".join(tum_line(s.pose) for s in steps)
        gates = "".join(json.dumps(s.gate.to_json_dict()) + "\n" for s in steps)
        assert out["gates"].read_text() == gates
        rows = out["cov"].read_text().splitlines()
        assert rows[0] + "\n" == COVARIANCE_HEADER and len(rows) == len(steps) + 1
        for row, s in zip(rows[1:], steps, strict=True):
            values = [float(v) for v in row.split(",")]
            assert values[0] == pytest.approx(s.pose.t_s, abs=1e-9)
            cov = s.pose.covariance
            if cov is None:
                assert np.isnan(values[1:]).all()
            else:
                upper = cov[np.triu_indices(3)]
                np.testing.assert_allclose(values[1:], upper, rtol=1e-8, atol=0)


CSV_CASES = {
    "plain": "t,sensor,dx,dy\n0.1,1,2,3\n0.2,2,-1,0\n",
    "comments, blank lines, reordered and extra columns": (
        "# hi\n\nsensor,t,dy,dx,squal\n# c\n1,0.1,2,3,9\n\n2,0.2,-1,0,8\n  # x\n3,0.3,5,5,1\n"
    ),
    "status comments": (
        "t,sensor,dx,dy\n0.1,1,2,3\n"
        "# status t=0.15 sensor=2 connected=0 dropped=0 reason=ENODEV\n0.2,1,-1,0\n"
        "# status t=0.25 sensor=2 connected=1 dropped=3 reason=-\n0.3,2,1,1"
    ),
    "CRLF": "t,sensor,dx,dy\r\n0.1,1,2,3\r\n0.2,2,-1,0\r\n",
    "lone CR": "t,sensor,dx,dy\r0.1,1,2,3\r0.2,2,-1,0\r",
    "lone CR in the data, then a bad sensor": "t,sensor,dx,dy\n0.1,1,2,3\r0.2,2,-1,0\n0.3,x,1,1\n",
    "spaces": "t, sensor, dx, dy\n 0.1, 1, 2, 3\n",
    "sensor 01": "t,sensor,dx,dy\n0.1,01,2,3\n",
    "sensor 1.0": "t,sensor,dx,dy\n0.1,1.0,2,3\n",
    "count too big": "t,sensor,dx,dy\n0.1,1,2,3\n0.2,1,40000,3\n",
    "time backwards": "t,sensor,dx,dy\n0.1,1,2,3\n0.05,1,4,3\n",
    "NaN time": "t,sensor,dx,dy\n0.1,1,2,3\nnan,1,4,3\n",
    "infinite time": "t,sensor,dx,dy\ninf,1,2,3\n",
    "a leap of a day": "t,sensor,dx,dy\n0.1,1,2,3\n1e6,1,4,3\n",
    "float count": "t,sensor,dx,dy\n0.1,1,2.0,3\n",
    "missing column": "t,sensor,dx,dy\n0.1,1,2\n",
    "quoted": 't,sensor,dx,dy\n0.1,1,"2",3\n',
    "underscores": "t,sensor,dx,dy\n1_0.5,1,1_0,3\n",
    "signs": "t,sensor,dx,dy\n+0.1,1,+2,-0\n",
    "empty": "",
    "header only": "t,sensor,dx,dy\n",
    "no header": "# only\n",
    "bad header": "t,sensor,dx\n0.1,1,2\n",
    "bad status": "t,sensor,dx,dy\n0.1,1,2,3\n# status t=x sensor=2\n",
    "status back in time": "t,sensor,dx,dy\n0.1,1,2,3\n# status t=0.05 sensor=2 connected=0\n",
    "exponents": "t,sensor,dx,dy\n1e-3,1,2,3\n1.5E-2,2,0,0\n.5,1,2,3\n5.,2,1,1\n",
    "trailing comma": "t,sensor,dx,dy\n0.1,1,2,3,\n",
    "hex float": "t,sensor,dx,dy\n0x1p-3,1,2,3\n",
    "infinity": "t,sensor,dx,dy\n0.1,1,2,3\ninfinity,1,2,3\n",
}


def _read(reader, path: Path):
    try:
        return reader(path), None
    except InputError as err:
        return None, str(err)


def _columns_of(path: Path, chunk: int) -> ItemColumns:
    parts = list(read_columns(path, chunk))
    return ItemColumns(
        *(np.concatenate([getattr(p, f) for p in parts] or [np.zeros(0)]) for f in FIELDS)
    )


FIELDS = ("kind", "t_s", "sensor", "a", "b")


@pytest.mark.parametrize("case", sorted(CSV_CASES))
@pytest.mark.parametrize("chunk", [4 << 20, 7])
def test_the_columns_reader_reads_what_the_streaming_reader_reads(tmp_path, case, chunk):
    # GIVEN a reports CSV, good or bad, and chunks of the whole file or of a few bytes
    path = tmp_path / "reports.csv"
    path.write_text(CSV_CASES[case], newline="")
    # WHEN both readers read it
    ref, ref_err = _read(lambda p: ItemColumns.from_items(list(ReportsCsvSource(p))), path)
    got, got_err = _read(lambda p: _columns_of(p, chunk), path)
    # THEN the same items, or the same one-line refusal (file:line: field: reason)
    assert got_err == ref_err
    if ref is not None:
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)


def test_the_columns_reader_names_the_line_of_bytes_that_are_not_text(tmp_path) -> None:
    path = tmp_path / "reports.csv"
    path.write_bytes(b"t,sensor,dx,dy\n0.1,1,2,3\n0.2,1,\xe9,3\n")
    with pytest.raises(InputError, match=r"reports.csv:3: not a text file"):
        _columns_of(path, 4 << 20)


def test_a_large_csv_is_read_in_chunks_with_its_status_comments_in_place(tmp_path) -> None:
    items, _ = _faulty_drive(9)
    path = tmp_path / "reports.csv"
    write_reports_csv(path, items)
    ref = ItemColumns.from_items(list(ReportsCsvSource(path)))
    parts = list(read_columns(path, 64 << 10))
    assert len(parts) > 10 and (ref.kind == 1).sum() >= 3
    got = ItemColumns(*(np.concatenate([getattr(p, f) for p in parts]) for f in FIELDS))
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
