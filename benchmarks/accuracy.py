"""Accuracy benchmark: EKF beside lsq and the thesis method, same simulated data, same run.

    .venv/bin/python benchmarks/accuracy.py [--runs 5] [--alarm-runs 20]
                                            [--faults-only | --step-only]

Prints ratios against the thesis baseline: UMBmark E_max (Borenstein: 5 cw + 5 ccw runs,
E_max = max(|r_cg,cw|, |r_cg,ccw|)) and ATE on flat and carpet (true parameters given);
then a faulty sensor (random bursts ~3 % of the time + a 0.3 s lift-off): gate detection,
isolation, false alarms (on the frames of fault-free runs, the issue's definition, over
``--alarm-runs`` runs each way; also on the frames away from faults of the faulty runs),
E_max with gate vs none; then a +8 % resolution step of one sensor mid-run: time to
within 1 %, ATE with and without self-calibration.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
from common import (
    METHODS,
    Sim,
    ate_mm,
    e_max,
    estimate,
    return_error,
    run_sim,
    table,
)

from devices.simulator import FaultConfig, Interval, ResolutionStep, SimConfig
from estimator.methods import Decision, Gate, Method


def umbmark(surface: str, runs: int, faults: FaultConfig | None = None):
    cfg = SimConfig.for_surface(surface)
    if faults is not None:
        cfg = replace(cfg, faults=faults)
    errs: dict = {}
    ates: dict = {}
    sims = []
    for direction in ("cw", "ccw"):
        for seed in range(runs):
            sim = run_sim(f"umbmark-{direction}", cfg, seed)
            sims.append((direction, sim))
    return sims, errs, ates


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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5, help="UMBmark runs each way")
    ap.add_argument("--faults-only", action="store_true", help="only the faulty-sensor part")
    ap.add_argument("--step-only", action="store_true", help="only the resolution-step part")
    ap.add_argument("--alarm-runs", type=int, default=20,
                    help="fault-free UMBmark runs each way for the false-alarm rate")
    args = ap.parse_args()
    runs = args.runs
    if args.step_only:
        main_resolution_step()
        return
    if not args.faults_only:
        main_umbmark(runs)
    main_faults(runs, max(args.alarm_runs, runs))
    if not args.faults_only:
        main_resolution_step()


def main_umbmark(runs: int) -> None:
    variants = {m.value: (m, {}) for m in METHODS}
    variants["ekf no-self-cal"] = (Method.EKF, {"self_calibration": False})

    print("== UMBmark, true parameters given (ratios against the thesis method) ==")
    rows = []
    for surface in ("flat", "carpet"):
        sims, _, _ = umbmark(surface, runs)
        sc = score_umbmark(sims, variants)
        base_e, base_a = sc["thesis"]
        for name, (e, a) in sc.items():
            rows.append([surface, name, f"{e:.1f}", f"{e / base_e:.3f}", f"{a:.1f}",
                         f"{a / base_a:.3f}"])
    print(table(rows, ["surface", "method", "E_max mm", "E_max/thesis", "ATE mm", "ATE/thesis"]))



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



def main_resolution_step() -> None:
    print("\n== +8 % resolution step of sensor 2 at 20 s, flat, random drive ==")
    rows = []
    step_t = 20.0
    for seed in range(2):
        cfg = replace(SimConfig.for_surface("flat"), faults=FaultConfig(
            resolution_steps=(ResolutionStep(2, step_t, 0.08),)))
        sim = run_sim("random", cfg, 100 + seed)
        true_res = np.array([sim.params.sensors[1].res_x_mm, sim.params.sensors[1].res_y_mm])
        true_after = true_res * 1.08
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
