"""Is the count noise model honest? The parity statistic against the sensors' speed.

    .venv/bin/python benchmarks/noise_consistency.py [--family agile] [--seeds 3] [--jobs N]
                                                     [--set KEY=VALUE ...]

The parity statistic tests only the count noise model (the three parity relations do not
depend on the motion, so neither the motion prior nor the twist's uncertainty enters it):
under an honest model its mean per degree of freedom is 1 at every speed, and the share of
fault-free frames above the gate's threshold is the gate's false-alarm probability. Each
tested frame with all three mice's reports is put in a bin of the mean speed of the three
sensor points over it (from the true twist); per bin: the share of frames, the mean
statistic per degree of freedom, and the alarm rate against ``gate_false_alarm_prob``. A
ratio that changes with speed says which noise term is off (quantisation at low speed; the
floor's texture and the report-time jitter grow with it); a flat ratio below 1 says the
model is conservative as a whole; a mean near 1 with alarms well above the probability
says the noise has a heavier tail than the model's Gaussian.

Then the statistic's autocorrelation, frame to frame: a consistent filter's innovations
are white, so the statistic of one frame says nothing of the next and its correlation
with itself ``lag`` frames later is 0 at every lag (within about 2/sqrt(frames)). A
positive correlation over many frames is an error the model takes for white that
persists: slow in the parity relations, where only the calibration and the floor's
ripple can follow it. Where the family gives the true parameters (each calibration
state's truth is then 0), what the calibration made of it: each drive's largest
excursion of a resolution state and of a misalignment state, and the largest ratio of a
state's excursion to the filter's own standard deviation of it (a consistent filter
rarely passes 3 or 4). ``--set`` changes the EKF's settings (e.g. ``--set
distance_noise_mm_per_sqrt_m=0.35``).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
from multiprocessing import Pool  # noqa: E402

import numpy as np  # noqa: E402
from common import lag_autocorrelation, parse_settings, table  # noqa: E402
from families import FAMILIES, simulate_drive  # noqa: E402
from trimouse.estimator.factory import default_gate, make_estimator  # noqa: E402
from trimouse.estimator.method_types import Decision, Method  # noqa: E402
from trimouse.estimator.state import S  # noqa: E402

SPEED_EDGES_MM_S = (0.0, 50.0, 150.0, 300.0, 500.0, 700.0, 900.0, np.inf)
LAGS_FRAMES = (1, 2, 5, 10, 50)


def sensor_speed_mm_s(twists: np.ndarray, positions_mm: np.ndarray) -> np.ndarray:
    """The mean over the sensors of |v + omega J p_i| (N,), twists (N, 3) in the body frame."""
    jp = np.stack([-positions_mm[:, 1], positions_mm[:, 0]], axis=1)  # J p
    u = twists[:, None, :2] + twists[:, None, 2:3] * jp[None, :, :]
    return np.hypot(u[..., 0], u[..., 1]).mean(axis=1)


_CALIB_GROUPS = (("resolution", np.array(S.calib_res_offsets())),
                 ("misalignment", np.array(S.calib_misalign_offsets())))


def drive_statistics(args: tuple[str, int, dict]) -> tuple[np.ndarray, float, np.ndarray,
                                                           np.ndarray | None]:
    """((speed mm/s, parity statistic per dof, alarm) of each tested frame of one drive,
    the gate's false-alarm probability, the statistic's autocorrelation at
    :data:`LAGS_FRAMES`, and per calibration group of :data:`_CALIB_GROUPS` the drive's
    largest |state| and largest |state| / its standard deviation (None where the family
    gives nominal parameters: the states' truth is not 0 then))."""
    family_name, seed, settings = args
    family = FAMILIES[family_name]
    result, params, frames = simulate_drive(family, seed, settings)
    est = make_estimator(Method.EKF, params, gate=default_gate(Method.EKF))
    watch_calib = not family.nominal_params
    excursion = np.zeros((len(_CALIB_GROUPS), 2))
    rows, tested = [], []
    for k, f in enumerate(frames):
        gate = est.update(f).gate
        if watch_calib:
            calib = est.state[S.calib]
            sd = np.sqrt(np.diag(est.covariance)[S.calib])
            for g, (_, idx) in enumerate(_CALIB_GROUPS):
                off, known = np.abs(calib[idx]), sd[idx] > 0.0  # a held state has sd 0
                excursion[g, 0] = max(excursion[g, 0], float(off.max()))
                if known.any():
                    ratio = float((off[known] / sd[idx][known]).max())
                    excursion[g, 1] = max(excursion[g, 1], ratio)
        if gate is None or gate.decision is Decision.IDLE or not bool(np.all(f.present)):
            continue
        rows.append((0.5 * (f.t_start_s + f.t_end_s), gate.statistic / 3.0,
                     gate.decision is not Decision.ACCEPT))
        tested.append(k)
    out = np.array(rows, dtype=float).reshape(-1, 3)
    autocorr = lag_autocorrelation(np.array(tested), out[:, 1], LAGS_FRAMES)
    twists = np.asarray(result.plan.twist_at(out[:, 0]), dtype=float)
    out[:, 0] = sensor_speed_mm_s(twists, result.true_params.positions_mm())
    return (out, params.estimator.gate_false_alarm_prob, autocorr,
            excursion if watch_calib else None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--family", default="agile", choices=list(FAMILIES))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an [estimator] setting for the EKF (repeatable)")
    args = ap.parse_args()
    try:
        settings = parse_settings(args.set)
    except ValueError as err:
        ap.error(str(err))
    with Pool(args.jobs) as pool:
        parts = pool.map(drive_statistics, [(args.family, s, settings) for s in range(args.seeds)])
    data = np.concatenate([p[0] for p in parts])
    prob = parts[0][1]
    edges = SPEED_EDGES_MM_S
    bins = [(f"{lo:g}-{hi:g}", (data[:, 0] >= lo) & (data[:, 0] < hi))
            for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    rows = []
    for name, m in [*bins, ("all", np.ones(len(data), dtype=bool))]:
        if m.any():
            rows.append([name, f"{m.mean() * 100:.1f}", f"{data[m, 1].mean():.3f}",
                         f"{data[m, 2].mean():.1e}", f"{data[m, 2].mean() / prob:.2f}"])
    shown = ", ".join(f"{k}={v}" for k, v in settings.items()) or "the defaults"
    print(f"== {args.family}: {args.seeds} drives, {len(data)} tested frames, {shown}; "
          f"false-alarm probability {prob:g} ==")
    print(table(rows, ["sensor speed mm/s", "% frames", "parity NIS/dof", "alarms/frame",
                       "alarms / probability"]))
    autocorr = np.array([p[2] for p in parts])
    band = 2.0 / np.sqrt(len(data) / args.seeds)  # a white drive's 95 % band
    print(f"\nthe statistic's autocorrelation (white: 0 within +-{band:.3f} a drive)")
    print(table([[str(lag), f"{np.nanmean(autocorr[:, i]):+.3f}",
                  f"{np.nanmin(autocorr[:, i]):+.3f} .. {np.nanmax(autocorr[:, i]):+.3f}"]
                 for i, lag in enumerate(LAGS_FRAMES)],
                ["lag frames", "mean over drives", "range"]))
    excursions = [p[3] for p in parts if p[3] is not None]
    if excursions:
        ex = np.array(excursions)  # (drives, groups, 2)
        print("\nthe calibration states, whose truth is 0 (the true parameters given): "
              "each drive's largest excursion, and its largest in the filter's own "
              "standard deviations")
        print(table([[name, f"{ex[:, g, 0].mean():.1e}", f"{ex[:, g, 0].max():.1e}",
                      f"{ex[:, g, 1].mean():.1f}", f"{ex[:, g, 1].max():.1f}"]
                     for g, (name, _) in enumerate(_CALIB_GROUPS)],
                    ["states", "largest, mean over drives", "max", "in sd, mean", "max"]))


if __name__ == "__main__":
    main()
