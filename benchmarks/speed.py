"""Speed benchmark, one run: the whole replay of a 600 s log of three 1 kHz mice (the
``long`` drive, 1.25 M reports), per method, on the columnar path against the streaming
path and against the thesis method; the cost of each stage; peak memory; and the
estimators alone, frame by frame.

    .venv/bin/python benchmarks/speed.py [--quick] [--hour] [--log DIR] [--profile]

- whole replay, in process: ``trimouse.pipeline.replay_to_files`` (reports CSV -> TUM file),
  best of 3, as x real time; the streaming path (``stream_steps``, the live pipeline's
  frame by frame, with the same TUM lines written) once, beside it (``--quick`` skips it for
  the slow methods);
- the command: ``trimouse replay`` as a user runs it (a fresh interpreter: imports,
  numba's cache), wall time and peak RSS of that process; and the same on a one-row log
  (what every command pays before its first report);
- stages, in ns per report: read (numpy's reader, the columns), frame (the compiled framer),
  estimate (the compiled batch path), write (the TUM text);
- ``--hour``: the command on a 1 h log (the 600 s log six times, end to end): memory flat
  in the log's length.

The log is simulated once (``trimouse simulate long --seed 3``, ~2 min) into
``benchmarks/.cache/long600`` and reused; ``--log DIR`` takes another one.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from common import run_sim, table
from trimouse.devices.columnar_framer import ColumnarFramer
from trimouse.devices.reports_csv import ReportsCsvSource
from trimouse.devices.reports_csv_columns import read_columns
from trimouse.devices.simulator import SimConfig
from trimouse.devices.tum import tum_line
from trimouse.estimator.factory import default_gate, make_estimator
from trimouse.estimator.method_types import Gate, Method
from trimouse.estimator.params import RobotParams
from trimouse.estimator.params_toml import load_params
from trimouse.estimator.records import Frame
from trimouse.estimator.step_batch import run_batch

from trimouse.pipeline import replay_to_files, stream_steps
from trimouse.sidecars import write_tum_rows

REPO = Path(__file__).resolve().parents[1]
CACHE = REPO / "benchmarks" / ".cache"
PY = sys.executable
# (label, method, frame period): the thesis's own method first, the baseline of the ratios
CONFIGS = (
    ("thesis, 8 ms frames", Method.THESIS, 0.008),
    ("ekf, 8 ms frames", Method.EKF, 0.008),
    ("ekf, 1 ms frames", Method.EKF, 0.001),
    ("lsq, 8 ms frames", Method.LSQ, 0.008),
)


def fps(method: Method, params, frames, repeat: int = 3, **kw) -> float:
    best = float("inf")
    for _ in range(repeat):
        est = make_estimator(
            method,
            params,
            gate=kw.pop("gate", None)
            or (Gate.DISTANCE if method is Method.THESIS else Gate.PARITY),
            **kw,
        )
        t0 = time.perf_counter()
        for f in frames:
            est.update(f)
        best = min(best, time.perf_counter() - t0)
    return len(frames) / best


def the_log(path: str | None) -> Path:
    """The benchmark's log directory (reports.csv, params.toml): simulated once, cached."""
    if path:
        return Path(path)
    out = CACHE / "long600"
    if not (out / "reports.csv").exists():
        print(f"simulating the 600 s log into {out} (once)", file=sys.stderr)
        tmp = CACHE / "long600.part"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        cmd = [PY, "-m", "trimouse", "simulate", "long", "--seed", "3", "--out", str(tmp)]
        subprocess.run(cmd, cwd=REPO, check=True)
        shutil.rmtree(out, ignore_errors=True)
        tmp.rename(out)
    return out


def with_period(params: RobotParams, period: float) -> RobotParams:
    return replace(params, estimator=replace(params.estimator, frame_period_s=period))


def columnar_s(log: Path, params: RobotParams, method: Method, out: Path, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        replay_to_files(log, params, out, method=method, gate=default_gate(method))
        best = min(best, time.perf_counter() - t0)
    return best


def streaming_s(log: Path, params: RobotParams, method: Method) -> float:
    t0 = time.perf_counter()
    with open(os.devnull, "w") as sink:
        for step in stream_steps(ReportsCsvSource(log), params, method, default_gate(method)):
            sink.write(tum_line(step.pose))
    return time.perf_counter() - t0


def stages_ns(log: Path, params: RobotParams, method: Method, n_reports: int) -> list[float]:
    """read, frame, estimate, write: ns per report, each stage alone on the one before's
    output (held in memory)."""
    t0 = time.perf_counter()
    columns = list(read_columns(log))
    t1 = time.perf_counter()
    framer = ColumnarFramer(params.estimator.frame_period_s)
    batches = [framer.push(c) for c in columns] + [framer.finish()]
    t2 = time.perf_counter()
    est = make_estimator(
        method, params, gate=default_gate(method), start_time_s=float(batches[0].t_start_s[0])
    )
    steps = [run_batch(est, b) for b in batches if len(b)]
    t3 = time.perf_counter()
    sink = io.StringIO()
    for st in steps:
        write_tum_rows(sink, st.t_s, st.pose)
    t4 = time.perf_counter()
    return [1e9 * d / n_reports for d in (t1 - t0, t2 - t1, t3 - t2, t4 - t3)]


def readers_s(log: Path) -> list[list[str]]:
    """The reports CSV read whole into columns: the replay's reader (numpy's C reader in
    chunks, with its checks) against numpy's ``loadtxt`` on the whole file, unchecked (the
    parser's own cost), best of 3 each."""
    rows = []
    for name, read in (
        ("chunks, checked (devices.reports_csv_columns)", lambda: list(read_columns(log))),
        (
            "numpy.loadtxt, whole file",
            lambda: np.loadtxt(log, delimiter=",", comments="#", skiprows=2, dtype=float),
        ),
    ):
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            read()
            best = min(best, time.perf_counter() - t0)
        rows.append([name, f"{best:.2f}"])
    return rows


def command(log: Path, params_path: Path, out: Path, *extra: str) -> tuple[float, float]:
    """``trimouse replay`` in a fresh interpreter: (wall s, peak RSS MB of that process),
    launched by benchmarks/peak_rss.py (so the peak is the command's, not this process's)."""
    cmd = [PY, "-m", "trimouse", "replay", str(log), "--params", str(params_path)]
    cmd += ["--out", str(out), *extra]
    launcher = [PY, str(REPO / "benchmarks" / "peak_rss.py"), *cmd]
    run = json.loads(subprocess.run(launcher, cwd=REPO, capture_output=True, check=True).stdout)
    if run["rc"] != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {run['stderr']}")
    return run["wall_s"], run["peak_rss_mb"]


def hour_log(log: Path) -> Path:
    """The 600 s log six times end to end (each copy shifted past the last): 1 h."""
    out = CACHE / "hour.csv"
    if out.exists():
        return out
    rows = np.loadtxt(log, delimiter=",", comments="#", skiprows=2)
    span = float(rows[:, 0].max() - rows[:, 0].min()) + 1.0
    tmp = out.with_suffix(".part")
    with open(tmp, "w") as handle:
        handle.write("t,sensor,dx,dy\n")
        for k in range(6):
            shifted = rows.copy()
            shifted[:, 0] += k * span
            np.savetxt(handle, shifted, fmt=("%.17g", "%d", "%d", "%d"), delimiter=",")
    tmp.rename(out)
    return out


def whole_replay(args: argparse.Namespace) -> None:
    log_dir = the_log(args.log)
    log, params_path = log_dir / "reports.csv", log_dir / "params.toml"
    params = load_params(params_path)
    n = sum(1 for line in open(log, "rb") if line[:1].isdigit())
    seconds = _span_s(log)
    print(f"log: {log} ({n:,} reports, {seconds:.0f} s, {log.stat().st_size / 1e6:.0f} MB)")
    out = CACHE / "speed.tum"
    rows, base = [], None
    stage_rows = []
    for label, method, period in CONFIGS:
        p = with_period(params, period)
        slow = method is Method.LSQ
        col = columnar_s(log, p, method, out, 1 if slow else 3)
        stream = None if (args.quick and (slow or period < 0.008)) else streaming_s(log, p, method)
        base = base or col
        rows.append(
            [
                label,
                f"{col:.2f}",
                f"{seconds / col:,.0f}",
                f"{col / base:.2f}",
                "-" if stream is None else f"{stream:.1f}",
                "-" if stream is None else f"{stream / col:.1f}",
            ]
        )
        stage_rows.append([label, *(f"{v:,.0f}" for v in stages_ns(log, p, method, n))])
    print("\nwhole replay in process (reports CSV -> TUM file), one core:")
    print(
        table(
            rows,
            ["", "columnar s", "x real time", "/ thesis", "streaming s", "streaming / columnar"],
        )
    )
    print("\nreading the reports CSV into columns, s:")
    print(table(readers_s(log), ["reader", "s"]))
    print("\nstages, ns per report:")
    print(table(stage_rows, ["", "read", "frame", "estimate", "write"]))
    tiny = CACHE / "one_row.csv"
    tiny.write_text("t,sensor,dx,dy\n0.001,1,1,0\n")
    cmd_rows = []
    for label, method, period in CONFIGS[:3]:
        extra = ["--method", method.value, "--frame-period-s", str(period)]
        wall, rss = command(log, params_path, out, *extra)
        wall0, rss0 = command(tiny, params_path, out, *extra)
        cmd_rows.append(
            [label, f"{wall:.2f}", f"{seconds / wall:,.0f}", f"{rss:.0f}", f"{wall0:.2f}",
             f"{rss0:.0f}"]
        )  # fmt: skip
    if args.hour:
        hour = hour_log(log)
        wall, rss = command(hour, params_path, out)
        cmd_rows.append(
            ["ekf, 8 ms frames, 1 h log", f"{wall:.2f}", f"{6 * seconds / wall:,.0f}",
             f"{rss:.0f}", "", ""]
        )  # fmt: skip
    print("\nthe command (`trimouse replay`, a fresh interpreter):")
    print(
        table(
            cmd_rows,
            ["", "wall s", "x real time", "peak RSS MB", "one-row log: wall s", "peak RSS MB"],
        )
    )


def _span_s(log: Path) -> float:
    with open(log, "rb") as f:
        first = last = None
        for line in f:
            if line[:1].isdigit():
                first = first or line
                last = line
    return float(last.split(b",")[0]) - float(first.split(b",")[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="no streaming replay of the slow ones")
    ap.add_argument("--hour", action="store_true", help="also the command on a 1 h log")
    ap.add_argument("--log", metavar="DIR", help="another log (reports.csv, params.toml)")
    ap.add_argument("--profile", action="store_true", help="the EKF's cProfile top entries")
    args = ap.parse_args()
    whole_replay(args)
    print("\nthe estimators alone, frame by frame (the streaming path):")
    sim = run_sim("random", SimConfig.for_surface("flat"), 3)
    moving = [f for f in sim.frames if f.moving][:4000]
    dt = sim.params.estimator.frame_period_s
    standing = [
        Frame(k * dt, (k + 1) * dt, np.zeros((3, 2)), np.ones(3, bool)) for k in range(len(moving))
    ]
    rows = []
    base = {}
    for method, kw in [
        (Method.THESIS, {}),
        (Method.LSQ, {}),
        (Method.EKF, {}),
        (Method.EKF, {"self_calibration": False}),
    ]:
        name = method.value + (" no-self-cal" if kw else "")
        fm = fps(method, sim.params, moving, **dict(kw))
        fs = fps(method, sim.params, standing, **dict(kw))
        base.setdefault("m", fm)
        rows.append(
            [
                name,
                f"{fm:,.0f}",
                f"{fm * dt:.1f}",
                f"{fm / base['m']:.3f}",
                f"{fs:,.0f}",
                f"{fs / fm:.1f}",
            ]
        )
    print(f"frame period {dt * 1e3:.0f} ms; {len(moving)} moving frames, {len(standing)} standing")
    print(
        table(
            rows,
            [
                "method",
                "moving fps",
                "x real time at 8 ms",
                "moving / thesis",
                "standing fps",
                "standing / moving cost ratio",
            ],
        )
    )
    if args.profile:
        est = make_estimator(Method.EKF, sim.params)
        pr = cProfile.Profile()
        pr.enable()
        for f in moving:
            est.update(f)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(15)


if __name__ == "__main__":
    main()
