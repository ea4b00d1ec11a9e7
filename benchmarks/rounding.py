"""Which way the mice round, measured from drives: how often the measurement is right,
and what the EKF gains when it is given the measured rounding.

    .venv/bin/python benchmarks/rounding.py [--seeds 10] [--families agile,...] [--jobs N]

Each family's drives (benchmarks/families.py) are simulated twice, once with mice that
report their travel's integer part toward zero (the simulator's default) and once with
mice that round down, and :func:`trimouse.calibration.rounding.measure_rounding` reads
each drive's reversals. Per family and mice: the share of drives named right, wrong and
left undecided, the mean measured dead band (1 toward zero, 0 down) with its mean
standard error, and the reversals used. On the ``--ate-families`` the drives are also
replayed through the thesis method (the baseline) and the EKF twice: on its default
(``reversal_dead_band_counts`` 1) and on the rounding measured on that drive (the
default where undecided): mean ATE and the ratios.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS thread a process: the processes share cores

import argparse  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, replace  # noqa: E402

import numpy as np  # noqa: E402
from common import markdown_table, table  # noqa: E402
from families import FAMILIES, score_family_drive, simulate_drive  # noqa: E402
from trimouse.calibration.rounding import (  # noqa: E402
    DOWN,
    TOWARD_ZERO,
    UNDECIDED,
    Rounding,
    measure_rounding,
)
from trimouse.estimator.method_types import Method  # noqa: E402
from trimouse.estimator.records import FrameBatch  # noqa: E402

from trimouse.work_pool import open_pool  # noqa: E402

DEFAULT_FAMILIES = ("agile", "agile-smooth", "agile-tiles", "stop-and-go", "125hz",
                    "agile-1ms", "mixed-rates", "umbmark-flat", "umbmark-carpet")
DEFAULT_ATE_FAMILIES = ("agile-smooth", "agile-tiles", "agile")
MICE = {TOWARD_ZERO: False, DOWN: True}  # the mice's rounding -> Family.mice_round_down


@dataclass(frozen=True)
class Drive:
    family: str
    mice: Rounding
    seed: int
    dead_band_counts: float
    std_counts: float
    used: int
    verdict: Rounding
    ate_mm: dict[str, float]  # "thesis", "ekf default", "ekf measured" (ATE families only)


def _job(args: tuple[str, str, int, bool]) -> Drive:
    name, mice, seed, with_ate = args
    family = replace(FAMILIES[name], mice_round_down=MICE[mice])
    _, params, frames = simulate_drive(family, seed)
    m = measure_rounding([FrameBatch.from_frames(frames)], params)
    ate: dict[str, float] = {}
    if with_ate:
        base = score_family_drive(family, seed, (), (Method.THESIS, Method.EKF)).methods
        ate["thesis"] = base[Method.THESIS.value].ate_mm
        ate["ekf default"] = base[Method.EKF.value].ate_mm
        ate["ekf measured"] = ate["ekf default"]
        if m.setting is not None and m.setting != params.estimator.reversal_dead_band_counts:
            told = (("reversal_dead_band_counts", m.setting),)
            ate["ekf measured"] = score_family_drive(
                family, seed, told, (Method.EKF,)).methods[Method.EKF.value].ate_mm
    return Drive(name, mice, seed, m.dead_band_counts, m.std_counts, m.reversals_used,
                 m.rounding, ate)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="drives per family and mice")
    ap.add_argument("--families", default=",".join(DEFAULT_FAMILIES),
                    help=f"comma-separated, from: {', '.join(FAMILIES)}")
    ap.add_argument("--ate-families", default=",".join(DEFAULT_ATE_FAMILIES),
                    help="families also replayed for the ATE ('' for none)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes")
    ap.add_argument("--markdown", action="store_true", help="also the tables in Markdown")
    args = ap.parse_args()
    names = [f for f in args.families.split(",") if f]
    ate_names = {f for f in args.ate_families.split(",") if f}
    unknown = [f for f in [*names, *ate_names] if f not in FAMILIES]
    if unknown:
        ap.error(f"unknown families: {', '.join(unknown)}")
    names += [f for f in sorted(ate_names) if f not in names]
    work = [(f, mice, s, f in ate_names) for f in names for mice in MICE
            for s in range(args.seeds)]
    t0 = time.time()
    with open_pool(args.jobs, None) as pool:
        drives = pool.map(_job, work, desc="drives", unit="drive")
    print(f"== the rounding measured from each drive ({args.seeds} drives per family and "
          "mice; a rounding is named at odds of 1000 to 1 over the other, from 30 "
          "reversals on) ==")
    head = ["family", "mice", "right %", "wrong %", "undecided %", "dead band, mean",
            "std error, mean", "reversals used, mean"]
    rows = []
    for f in names:
        for mice in MICE:
            ds = [d for d in drives if d.family == f and d.mice == mice]
            right = sum(d.verdict == mice for d in ds)
            undecided = sum(d.verdict == UNDECIDED for d in ds)
            bands = [d.dead_band_counts for d in ds if np.isfinite(d.dead_band_counts)]
            stds = [d.std_counts for d in ds if np.isfinite(d.std_counts)]
            rows.append([f, mice.value, f"{100 * right / len(ds):.0f}",
                         f"{100 * (len(ds) - right - undecided) / len(ds):.0f}",
                         f"{100 * undecided / len(ds):.0f}",
                         f"{np.mean(bands):.2f}" if bands else "-",
                         f"{np.mean(stds):.2f}" if stds else "-",
                         f"{np.mean([d.used for d in ds]):.0f}"])
    print(table(rows, head))
    if args.markdown:
        print(markdown_table(rows, head))
    if ate_names:
        print("\n== ATE mm, the EKF on its default rounding (toward zero) and on the "
              "measured one (the thesis method: the baseline) ==")
        head = ["family", "mice", "thesis", "EKF default", "EKF measured",
                "measured/thesis", "measured/default"]
        rows = []
        for f in names:
            if f not in ate_names:
                continue
            for mice in MICE:
                ds = [d for d in drives if d.family == f and d.mice == mice]
                mean = {k: float(np.mean([d.ate_mm[k] for d in ds])) for k in ds[0].ate_mm}
                rows.append([f, mice.value, f"{mean['thesis']:.1f}",
                             f"{mean['ekf default']:.1f}",
                             f"{mean['ekf measured']:.1f}",
                             f"{mean['ekf measured'] / mean['thesis']:.2f}",
                             f"{mean['ekf measured'] / mean['ekf default']:.2f}"])
        print(table(rows, head))
        if args.markdown:
            print(markdown_table(rows, head))
    print(f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
