"""Accuracy benchmark: the EKF beside lsq and the thesis method on families of drives.

    .venv/bin/python benchmarks/accuracy.py [--seeds 20] [--families agile,long,...]
                                            [--jobs N] [--no-faults] [--no-step]
    .venv/bin/python benchmarks/accuracy.py --quick      # 4 seeds a family, a first look

Every family (benchmarks/families.py: UMBmark flat and carpet with true and nominal
parameters, agile random drives, 600 s drives with stops, stop-and-go, holonomic squares,
mixed 125/500/1000 Hz mice, 125 Hz mice, 1 ms frames, a short-ripple floor, a floor of
neither ripple nor texture) is ``--seeds``
seeded drives, each simulated, framed and replayed through the three methods in the same
process; the drives are spread over ``--jobs`` processes (or a Dask cluster:
``--scheduler``). Per family and method: mean ATE,
mean end error, UMBmark E_max where it applies, the mean final-pose NEES against its 95 %
chi2(3) bounds, the EKF's decimated per-frame NIS per degree of freedom against its
bounds, the gate's alarm rate per tested frame, and the per-drive ratio EKF/thesis
(median and worst). Then the summary table (the README's), the worst family and the worst
single drive.

Then the two fault scenarios: a faulty sensor (random bursts ~3 % of the time + a 0.3 s
lift-off): detection, isolation, false alarms, E_max with gate vs none; and a +8 %
resolution step of one sensor mid-run: time to within 1 %, ATE with and without
self-calibration.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS thread a process: the processes share cores

import argparse  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402
from common import (  # noqa: E402
    Sim,
    ate_mm,
    e_max,
    estimate,
    markdown_table,
    parse_settings,
    return_error,
    run_sim,
    table,
)
from families import (  # noqa: E402
    FAMILIES,
    METHODS,
    DriveScore,
    e_max_mm,
    nees_bounds,
    nis_bounds,
    score_drive,
)
from trimouse.devices.simulator import FaultConfig, Interval, ResolutionStep, SimConfig  # noqa: E402
from trimouse.estimator.method_types import Decision, Gate, Method  # noqa: E402

from trimouse.work_pool import open_pool  # noqa: E402

# Expensive families first, so the pool's last jobs are short ones.
_COST = {"long": 10.0, "agile-1ms": 2.5}


def _job(args: tuple[str, int, tuple]) -> DriveScore:
    return score_drive(*args)


def run_families(
    names: list[str], seeds: int, jobs: int, scheduler: str | None = None,
    settings: tuple = (),
) -> dict[str, list[DriveScore]]:
    work = sorted(((f, s, settings) for f in names for s in range(seeds)),
                  key=lambda j: -_COST.get(j[0], 1.0))
    out: dict[str, list[DriveScore]] = defaultdict(list)
    if scheduler is not None:
        # the benchmarks' own modules are no installed package: sent to the workers by value
        import cloudpickle
        import common
        import families

        for module in (common, families):
            cloudpickle.register_pickle_by_value(module)
    with open_pool(jobs, scheduler) as pool:
        results = pool.map(_job, work, desc="drives", unit="drive")
    for res in results:
        out[res.family].append(res)
    for v in out.values():
        v.sort(key=lambda d: d.seed)
    return out


def _mean(scores: list[DriveScore], method: str, attr: str) -> float:
    return float(np.mean([getattr(d.methods[method], attr) for d in scores]))


def _per_dof(scores: list[DriveScore], method: str, kind: str) -> str:
    """Summed decimated statistic per degree of freedom, with its 95 % bounds."""
    total = sum(getattr(d.methods[method], f"{kind}_sum") for d in scores)
    dof = sum(getattr(d.methods[method], f"{kind}_dof") for d in scores)
    if not dof:
        return "-"
    lo, hi = nis_bounds(dof)
    return f"{total / dof:.3f} [{lo:.3f}, {hi:.3f}]"


def family_table(name: str, scores: list[DriveScore]) -> str:
    fam = FAMILIES[name]
    lo, hi = nees_bounds(len(scores))
    thesis = np.array([d.methods["thesis"].ate_mm for d in scores])
    rows = []
    for m in METHODS:
        key = m.value
        ate = np.array([d.methods[key].ate_mm for d in scores])
        nees = np.array([d.methods[key].nees for d in scores])
        alarms = sum(d.methods[key].alarms for d in scores)
        tested = sum(d.methods[key].tested for d in scores)
        per = ate / thesis
        nees_txt = "-" if np.isnan(nees).all() else f"{np.nanmean(nees):.2f}"
        rows.append([key, f"{ate.mean():.1f}", f"{ate.mean() / thesis.mean():.3f}",
                     f"{np.median(per):.2f}", f"{per.max():.2f}",
                     f"{_mean(scores, key, 'end_error_mm'):.1f}",
                     f"{e_max_mm(scores, key):.1f}" if fam.umbmark else "-",
                     nees_txt, _per_dof(scores, key, "parity"), _per_dof(scores, key, "nis"),
                     f"{alarms / max(tested, 1):.1e}"])
    head = ["method", "ATE mm", "ATE/thesis", "per-drive median", "worst", "end err mm",
            "E_max mm", f"NEES [{lo:.2f}, {hi:.2f}]", "parity NIS/dof [95 %]",
            "full NIS/dof", "alarms/frame"]
    dur = np.mean([d.duration_s for d in scores])
    return (f"\n== {name}: {fam.description}; {len(scores)} drives of {dur:.0f} s ==\n"
            + table(rows, head))


def summary_table(results: dict[str, list[DriveScore]],
                  markdown: bool = False) -> tuple[str, list]:
    rows, worst = [], []
    for name, scores in results.items():
        fam = FAMILIES[name]
        ate = {m.value: np.array([d.methods[m.value].ate_mm for d in scores]) for m in METHODS}
        per = ate["ekf"] / ate["thesis"]
        k = int(np.argmax(per))
        worst.append((per[k], name, scores[k].seed, ate["ekf"][k], ate["thesis"][k]))
        lo, hi = nees_bounds(len(scores))
        nees = np.nanmean([d.methods["ekf"].nees for d in scores])
        em = (f"{e_max_mm(scores, 'ekf') / e_max_mm(scores, 'thesis'):.2f}"
              if fam.umbmark else "-")
        rows.append([name, str(len(scores)), f"{ate['thesis'].mean():.1f}",
                     f"{ate['lsq'].mean():.1f}", f"{ate['ekf'].mean():.1f}",
                     f"{ate['ekf'].mean() / ate['thesis'].mean():.2f}",
                     f"{ate['ekf'].mean() / ate['lsq'].mean():.2f}",
                     f"{np.median(per):.2f}", f"{per.max():.2f}", em,
                     f"{nees:.2f} [{lo:.2f}, {hi:.2f}]", _per_dof(scores, "ekf", "parity")])
    head = ["family", "drives", "thesis ATE mm", "lsq", "EKF", "EKF/thesis", "EKF/lsq",
            "per drive median", "worst", "E_max EKF/thesis", "EKF NEES [95 %]",
            "EKF parity NIS/dof [95 %]"]
    fmt = markdown_table if markdown else table
    return fmt(rows, head), sorted(worst, reverse=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20, help="drives per family (default 20)")
    ap.add_argument("--families", default=",".join(FAMILIES),
                    help=f"comma-separated, from: {', '.join(FAMILIES)}")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes")
    ap.add_argument("--scheduler", metavar="ADDRESS",
                    help="a Dask scheduler to run the drives on instead (its workers need this "
                         "checkout installed)")
    ap.add_argument("--quick", action="store_true", help="4 seeds a family")
    ap.add_argument("--markdown", action="store_true", help="also the summary in Markdown")
    ap.add_argument("--no-faults", action="store_true", help="skip the faulty-sensor part")
    ap.add_argument("--no-step", action="store_true", help="skip the resolution-step part")
    ap.add_argument("--runs", type=int, default=5, help="UMBmark runs each way (faults)")
    ap.add_argument("--alarm-runs", type=int, default=20,
                    help="fault-free UMBmark runs each way for the false-alarm rate")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an [estimator] setting for every drive of the families and the "
                         "resolution step (repeatable), e.g. --set calib_linearisation_s=0.1")
    args = ap.parse_args()
    settings = _settings(ap, args.set)
    names = [n for n in args.families.split(",") if n]
    unknown = [n for n in names if n not in FAMILIES]
    if unknown:
        ap.error(f"unknown families: {', '.join(unknown)}")
    seeds = 4 if args.quick else args.seeds
    t0 = time.monotonic()
    if settings:
        print("settings: " + ", ".join(f"{k} = {v}" for k, v in settings))
    results = run_families(names, seeds, args.jobs, args.scheduler, settings)
    for name in names:
        print(family_table(name, results[name]))
    summary, worst = summary_table({n: results[n] for n in names})
    print("\n== Summary (ATE; ratios per drive EKF/thesis) ==")
    print(summary)
    if args.markdown:
        print("\n" + summary_table({n: results[n] for n in names}, markdown=True)[0])
    ratios = {n: np.mean([d.methods["ekf"].ate_mm for d in results[n]])
              / np.mean([d.methods["thesis"].ate_mm for d in results[n]]) for n in names}
    wf = max(ratios, key=ratios.get)
    print(f"worst family: {wf} (mean ATE EKF/thesis {ratios[wf]:.2f})")
    print("worst drives (EKF/thesis), each method's ATE against its own family median: a "
          "high ratio with the EKF at its median is the thesis method's luck, not a collapse")
    for r, fam, seed, a_e, a_t in worst[:5]:
        med = {m: float(np.median([d.methods[m].ate_mm for d in results[fam]]))
               for m in ("ekf", "thesis")}
        print(f"  {fam} seed {seed}: EKF {a_e:.1f} mm ({a_e / med['ekf']:.2f}x its median), "
              f"thesis {a_t:.1f} mm ({a_t / med['thesis']:.2f}x its median): {r:.2f}x")
    def against_median(n: str, d: DriveScore, m: str) -> float:
        return d.methods[m].ate_mm / float(np.median([e.methods[m].ate_mm for e in results[n]]))

    c = max(((against_median(n, d, "ekf"), n, d) for n in names for d in results[n]),
            key=lambda v: v[0])
    print(f"largest EKF ATE against its family median: {c[0]:.2f}x ({c[1]} seed {c[2].seed};"
          f" the thesis method's there: {against_median(c[1], c[2], 'thesis'):.2f}x)")
    print(f"({time.monotonic() - t0:.0f} s for the families)")
    if not args.no_faults:
        main_faults(args.runs, max(args.alarm_runs, args.runs))
    if not args.no_step:
        main_resolution_step(settings)


def umbmark(surface: str, runs: int, faults: FaultConfig | None = None):
    cfg = SimConfig.for_surface(surface)
    if faults is not None:
        cfg = replace(cfg, faults=faults)
    sims = []
    for direction in ("cw", "ccw"):
        for seed in range(runs):
            sim = run_sim(f"umbmark-{direction}", cfg, seed)
            sims.append((direction, sim))
    return sims, {}, {}


def score_umbmark(sims, variants):
    """variants: name -> (method, kwargs). Returns name -> (E_max, mean ATE)."""
    out = {}
    for name, (method, kw) in variants.items():
        cw, ccw, ates = [], [], []
        for direction, sim in sims:
            traj, _, _ = estimate(method, sim, **kw)
            (cw if direction == "cw" else ccw).append(return_error(traj, sim))
            ates.append(ate_mm(traj, sim))
        out[name] = (e_max(cw, ccw), float(np.mean(ates)))
    return out


def _true_frame_counts(sim: Sim, sensor: int) -> np.ndarray:
    """(N, 2) counts each frame would hold from the sensor's true motion (no noise)."""
    st = sim.result.sensors[sensor - 1]
    sp = sim.params.sensors[sensor - 1]
    cum = np.column_stack([st.poll_true_travel_mm[:, 0] / sp.res_x_mm,
                           st.poll_true_travel_mm[:, 1] * sp.y_sign / sp.res_y_mm])
    t0 = np.array([f.t_start_s for f in sim.frames])
    t1 = np.array([f.t_end_s for f in sim.frames])
    return np.column_stack([np.interp(t1, st.poll_times_s, cum[:, a])
                            - np.interp(t0, st.poll_times_s, cum[:, a]) for a in (0, 1)])


def count_noise_by_travel(sim: Sim, sensors: tuple[int, ...]):
    """The count noise as measured: rms per axis of (frame counts - true frame counts) of
    healthy sensors, by the sensor's true travel per frame (it grows with speed: timing,
    surface). Returns a function travel (counts) -> sigma (counts)."""
    travel, err2 = [], []
    counts = np.array([f.counts for f in sim.frames])  # (N, 3, 2)
    for s in sensors:
        true = _true_frame_counts(sim, s)
        travel.append(np.hypot(true[:, 0], true[:, 1]))
        err2.append(np.mean((counts[:, s - 1] - true) ** 2, axis=1))
    travel, err2 = np.concatenate(travel), np.concatenate(err2)
    edges = np.unique(np.quantile(travel[travel > 0.5], np.linspace(0, 1, 11)))
    mids = 0.5 * (edges[1:] + edges[:-1])
    sig = [np.sqrt(np.mean(err2[(travel >= lo) & (travel <= hi)]))
           for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    return lambda d: np.interp(d, mids, sig)


def fault_scores(sim: Sim, sensor: int):
    """Gate scores against the truth: a frame is faulty when the sensor's counts differ
    from its true motion over the frame by more than 5 sigma of the count noise, sigma
    measured per axis on the healthy sensors of the same run at the same travel per frame
    (so |error| > 5 sqrt(2) sigma)."""
    traj, steps, est = estimate(Method.EKF, sim, keep=True)
    healthy = tuple(s for s in (1, 2, 3) if s != sensor)
    sigma = count_noise_by_travel(sim, healthy)
    true = _true_frame_counts(sim, sensor)
    faults = [f for f in sim.result.fault_intervals if f.sensor == sensor]
    fp = sim.params.estimator.frame_period_s
    faulty = detected = named = tested_clean = alarms = 0
    for k, (f, r) in enumerate(zip(sim.frames, steps, strict=True)):
        rec = r.gate
        near = any(iv.t_start_s - 2 * fp < f.t_end_s and f.t_start_s < iv.t_end_s + 2 * fp
                   for iv in faults)
        if near:
            err = np.hypot(*(f.counts[sensor - 1] - true[k]))
            if err > 5.0 * np.sqrt(2.0) * sigma(np.hypot(*true[k])):
                faulty += 1
                if rec.decision not in (Decision.ACCEPT, Decision.IDLE):
                    detected += 1
                    named += rec.sensor == sensor
        elif rec.decision is not Decision.IDLE:
            tested_clean += 1
            alarms += rec.decision is not Decision.ACCEPT
    return faulty, detected, named, tested_clean, alarms, traj


def clean_alarms(sim: Sim) -> tuple[int, int]:
    """(tested frames, alarms) of the parity gate on a fault-free run."""
    _, steps, _ = estimate(Method.EKF, sim, keep=True)
    dec = [r.gate.decision for r in steps if r.gate.decision is not Decision.IDLE]
    return len(dec), sum(d is not Decision.ACCEPT for d in dec)


def main_faults(runs: int, alarm_runs: int = 20) -> None:
    print("\n== Faulty sensor 2 (bursts ~3 % of time + 0.3 s lift-off), flat ==")
    faults = FaultConfig(burst_rate_hz=0.6, burst_mean_s=0.05, sensors=(2,),
                         liftoffs=(Interval(2, 12.0, 12.3),))
    sims_f, _, _ = umbmark("flat", runs, faults)
    sims_0, _, _ = umbmark("flat", runs)
    sc0 = score_umbmark(sims_0, {"ekf": (Method.EKF, {})})
    scf = score_umbmark(sims_f, {
        "ekf gate parity": (Method.EKF, {}),
        "ekf gate none": (Method.EKF, {"gate": Gate.NONE}),
        "lsq gate parity": (Method.LSQ, {}),
        "thesis gate distance": (Method.THESIS, {}),
    })
    tot = np.zeros(5)
    frac_time = []
    for _, sim in sims_f:
        f, d, n, c, a, _ = fault_scores(sim, 2)
        tot += [f, d, n, c, a]
        iv = [x for x in sim.result.fault_intervals if x.sensor == 2]
        frac_time.append(sum(x.t_end_s - x.t_start_s for x in iv) / sim.result.duration_s)
    f, d, n, c, a = tot
    p = sims_f[0][1].params.estimator.gate_false_alarm_prob
    print(f"fault time fraction {np.mean(frac_time) * 100:.1f} %; faulty frames (error > 5"
          f" sigma) {int(f)}: detected {d / max(f, 1) * 100:.2f} %, named right"
          f" {n / max(d, 1) * 100:.2f} %; false alarms {a / max(c, 1):.2e} per frame"
          f" (given {p:.0e}, ratio {a / max(c, 1) / p:.2f}) over {int(c)} frames away from"
          f" faults of the faulty runs")
    # Alarms come in clusters (one awkward manoeuvre), so their rate varies a lot from run
    # to run: measured on alarm_runs runs each way (cheap: the EKF alone), quartiles shown.
    sims_a = sims_0 + [(d, run_sim(f"umbmark-{d}", SimConfig.for_surface("flat"), seed))
                       for d in ("cw", "ccw") for seed in range(runs, alarm_runs)]
    per_run = np.array([clean_alarms(sim) for _, sim in sims_a], dtype=float)
    c0, a0 = per_run.sum(axis=0)
    q1, q3 = np.percentile(per_run[:, 1] / per_run[:, 0], [25, 75]) / p
    print(f"false alarms on fault-free runs {a0 / max(c0, 1):.2e} per frame (given {p:.0e},"
          f" ratio {a0 / max(c0, 1) / p:.2f}; per-run ratio quartiles {q1:.2f}-{q3:.2f}) over"
          f" {int(c0)} frames of {len(sims_a)} runs")
    base = sc0["ekf"][0]
    rows = [["ekf fault-free", f"{base:.1f}", "1.000", f"{sc0['ekf'][1]:.1f}"]]
    for name, (e, at) in scf.items():
        rows.append([name, f"{e:.1f}", f"{e / base:.3f}", f"{at:.1f}"])
    print(table(rows, ["variant", "E_max mm", "/ekf fault-free", "ATE mm"]))



def _settings(ap: argparse.ArgumentParser, items: list[str]) -> tuple:
    """--set KEY=VALUE items as (key, value) pairs (common.parse_settings)."""
    try:
        return tuple(parse_settings(items).items())
    except ValueError as err:
        ap.error(f"--set {err}")


def main_resolution_step(settings: tuple = ()) -> None:
    print("\n== +8 % resolution step of sensor 2 at 20 s, flat, random drive ==")
    rows = []
    step_t = 20.0
    for seed in range(2):
        cfg = replace(SimConfig.for_surface("flat"), faults=FaultConfig(
            resolution_steps=(ResolutionStep(2, step_t, 0.08),)))
        sim = run_sim("random", cfg, 100 + seed)
        true_res = np.array([sim.params.sensors[1].res_x_mm, sim.params.sensors[1].res_y_mm])
        true_after = true_res * 1.08
        sim.params = replace(sim.params, estimator=replace(sim.params.estimator,
                                                           **dict(settings)))
        traj, steps, est = estimate(Method.EKF, sim, keep=True)
        t_conv = None
        for fr, r in zip(sim.frames, steps, strict=True):
            if fr.t_end_s < step_t or r.calibration is None:
                continue
            a = r.calibration[3:5]  # S.res(2): log ratios against the given resolution
            res = true_res / np.exp(a)
            ok = np.all(np.abs(res / true_after - 1.0) < 0.01)
            if ok and t_conv is None:
                t_conv = fr.t_end_s - step_t
            elif not ok:
                t_conv = None
        traj_n, _, _ = estimate(Method.EKF, sim, self_calibration=False)
        a_sc, a_n = ate_mm(traj, sim), ate_mm(traj_n, sim)
        rows.append([str(100 + seed), f"{t_conv:.1f}" if t_conv is not None else "never",
                     str(est.calibration_steps), f"{a_sc:.1f}", f"{a_n:.1f}", f"{a_sc / a_n:.3f}"])
    print(table(rows, ["seed", "s to <1 % (stays)", "steps declared", "ATE selfcal mm",
                       "ATE no-selfcal mm", "ratio"]))


if __name__ == "__main__":
    main()
