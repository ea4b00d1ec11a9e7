"""Error budget by motion phase: where each method's error is made, frame by frame.

    .venv/bin/python benchmarks/diagnosis.py [--family agile] [--seeds 6] [--jobs N]
                                             [--set key=value ...] [--variant NAME:key=value,...]

Each frame of each drive is put in one motion phase by the true twist and its change over
the frame (first match): standstill; start (the first 0.25 s after a standstill);
acceleration (|d|v|/dt| > 200 mm/s^2 or |d omega/dt| > 1 rad/s^2); turn in place (|v| <
20 mm/s); straight (|omega| < 0.05 rad/s); arc (the rest). A drive is then cut into
segments, each a run of frames of one phase, and each method's error is measured over
every segment: the error of the segment's heading change (mrad) and of its translation
in the body frame at the segment's start (mm), each trajectory from its own pose, so
that error made before the segment does not count and the quantisation of single frames
(which cancels over frames) does not either. Per method and phase: the share of time,
the rms of those errors per segment, each phase's share of all segments' summed squared
errors (what the drift is made of), the mean signed heading error per second (a bias),
the gate's alarm rate there, and for the EKF the rms per segment of the heading its
updates moved directly (through the pose's covariance with the counts' residual), apart
from what its pose steps turned with the posterior turn rate. The truth is sampled at
1 kHz so that every frame edge of the 8 ms grid is on it.

``--set`` changes the EKF's settings for every row; ``--variant`` adds EKF rows with
other settings (e.g. ``--variant gentle:max_accel_mm_s2=500,max_angular_accel_rad_s2=2``)
so that one run shows which part of the model makes an excess.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
from dataclasses import replace  # noqa: E402
from multiprocessing import Pool  # noqa: E402

import numpy as np  # noqa: E402
from common import parse_settings, table  # noqa: E402
from families import FAMILIES, drive_config, simulate_drive  # noqa: E402
from trimouse.estimator.factory import default_gate, make_estimator  # noqa: E402
from trimouse.estimator.method_types import Decision, Method  # noqa: E402
from trimouse.estimator.state import S  # noqa: E402

PHASES = ("standstill", "start", "acceleration", "turn in place", "straight", "arc")
_START_S = 0.25
_ACCEL_MM_S2, _ALPHA_RAD_S2 = 200.0, 1.0


def classify(t0: np.ndarray, t1: np.ndarray, twist_at) -> np.ndarray:
    """Phase index (into PHASES) of each frame (t0, t1]."""
    a, b = twist_at(t0), twist_at(t1)
    mid = twist_at(0.5 * (t0 + t1))
    dt = t1 - t0
    speed = np.hypot(mid[:, 0], mid[:, 1])
    acc = np.abs(np.hypot(b[:, 0], b[:, 1]) - np.hypot(a[:, 0], a[:, 1])) / dt
    alpha = np.abs(b[:, 2] - a[:, 2]) / dt
    still = (speed < 1.0) & (np.abs(mid[:, 2]) < 0.01)
    last_still = -np.inf
    since = np.empty(t0.size)
    for k in range(t0.size):
        if still[k]:
            last_still = t1[k]
        since[k] = t0[k] - last_still
    phase = np.full(t0.size, 5)
    phase[np.abs(mid[:, 2]) < 0.05] = 4
    phase[(speed < 20.0) & (np.abs(mid[:, 2]) >= 0.05)] = 3
    phase[(acc > _ACCEL_MM_S2) | (alpha > _ALPHA_RAD_S2)] = 2
    phase[(since >= 0.0) & (since < _START_S)] = 1
    phase[still] = 0
    return phase


def segments(phase: np.ndarray) -> list[tuple[int, int, int]]:
    """(phase, first frame, last frame + 1) of each run of one phase."""
    cut = np.flatnonzero(np.diff(phase)) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [phase.size]])
    return [(int(phase[a]), int(a), int(b)) for a, b in zip(starts, ends, strict=True)]


def segment_errors(poses: np.ndarray, true_poses: np.ndarray,
                   segs: list[tuple[int, int, int]]) -> np.ndarray:
    """Per segment: (heading error rad, translation error mm); poses at frame edges (n+1, 3)."""
    out = np.empty((len(segs), 2))
    for j, (_, a, b) in enumerate(segs):
        d = []
        for pp in (poses, true_poses):
            c, s = math.cos(pp[a, 2]), math.sin(pp[a, 2])
            dx, dy = pp[b, 0] - pp[a, 0], pp[b, 1] - pp[a, 1]
            d.append((c * dx + s * dy, -s * dx + c * dy, pp[b, 2] - pp[a, 2]))
        out[j] = (d[0][2] - d[1][2], math.hypot(d[0][0] - d[1][0], d[0][1] - d[1][1]))
    return out


def drive_budget(args: tuple[str, int, dict, dict[str, dict]]) -> dict:
    family_name, seed, common_set, variants = args
    family = FAMILIES[family_name]
    cfg = replace(drive_config(family), truth_rate_hz=1000.0)
    result, given, frames = simulate_drive(family, seed, config=cfg)
    base = given.estimator
    t0 = np.array([f.t_start_s for f in frames])
    t1 = np.array([f.t_end_s for f in frames])
    phase = classify(t0, t1, result.plan.twist_at)
    truth = result.truth_array()
    edges = np.concatenate([t0[:1], t1])
    true_pose = np.stack([np.interp(edges, truth[:, 0], truth[:, k]) for k in (1, 2, 3)], 1)
    segs = segments(phase)
    rows = {"thesis": (Method.THESIS, {}), "lsq": (Method.LSQ, {}),
            "ekf": (Method.EKF, common_set)}
    rows.update({f"ekf {n}": (Method.EKF, {**common_set, **kw}) for n, kw in variants.items()})
    seg_phase = np.array([g[0] for g in segs])
    seg_time = np.array([t1[b - 1] - t0[a] for _, a, b in segs])
    out = {"phase": phase, "seg_phase": seg_phase, "seg_time": seg_time}
    for name, (method, settings) in rows.items():
        params = replace(given, estimator=replace(base, **settings))
        est = make_estimator(method, params, gate=default_gate(method))
        poses = np.zeros((len(frames) + 1, 3))
        alarm = np.zeros(len(frames), dtype=bool)
        turned = np.full(len(frames), np.nan)  # the EKF's pose step's turn, each frame
        for k, f in enumerate(frames):
            r = est.update(f)
            poses[k + 1] = (r.pose.x_mm, r.pose.y_mm, r.pose.phi_rad)
            alarm[k] = r.gate is not None and r.gate.decision not in (Decision.ACCEPT,
                                                                       Decision.IDLE)
            if method is Method.EKF:
                turned[k] = pose_step_turn(est, f.dt_s)
        by_update = np.diff(poses[:, 2]) - turned  # the update's own correction of the heading
        out[name] = (segment_errors(poses, true_pose, segs), alarm,
                     np.array([np.sum(by_update[a:b]) for _, a, b in segs]))
    return out


def pose_step_turn(est, dt_s: float) -> float:
    """The heading the EKF's pose step added this frame: its posterior turn rate at the
    counts' common scale (docs/model.md, One frame, step 4; the filter's own pose step,
    recomputed from the state it left); the rest of the frame's change of heading is the
    update's correction of the pose through its covariance."""
    new_pose, _, _, _ = est._pose_step(dt_s)
    return float(new_pose[S.heading] - est.state[S.heading])


def _parse_settings(text: str) -> dict:
    return parse_settings([item for item in text.split(",") if item])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--family", default="agile", choices=list(FAMILIES))
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--set", default="", metavar="KEY=VALUE,...",
                    help="EKF settings for every EKF row")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                    help="an extra EKF row with these settings (repeatable)")
    args = ap.parse_args()
    common_set = _parse_settings(args.set)
    variants = {}
    for v in args.variant:
        name, _, kv = v.partition(":")
        variants[name] = _parse_settings(kv)
    jobs = [(args.family, s, common_set, variants) for s in range(args.seeds)]
    with Pool(args.jobs) as pool:
        parts = pool.map(drive_budget, jobs)
    phase = np.concatenate([p["phase"] for p in parts])
    seg_phase = np.concatenate([p["seg_phase"] for p in parts])
    seg_time = np.concatenate([p["seg_time"] for p in parts])
    names = [k for k in parts[0] if k not in ("phase", "seg_phase", "seg_time")]
    print(f"== {args.family}: {args.seeds} drives, {phase.size} frames, "
          f"{seg_phase.size} segments ==")
    for name in names:
        err = np.concatenate([p[name][0] for p in parts])
        al = np.concatenate([p[name][1] for p in parts])
        upd = np.concatenate([p[name][2] for p in parts])
        h2, t2 = float(np.sum(err[:, 0] ** 2)), float(np.sum(err[:, 1] ** 2))
        rows = []
        for i, ph in enumerate([*PHASES, "all"]):
            m = seg_phase == i if ph != "all" else np.ones(seg_phase.size, dtype=bool)
            fm = phase == i if ph != "all" else np.ones(phase.size, dtype=bool)
            if not m.any():
                continue
            e = err[m]
            rows.append([ph, f"{fm.mean() * 100:.1f}", str(int(m.sum())),
                         f"{math.sqrt(np.mean(e[:, 0] ** 2)) * 1e3:.2f}",
                         f"{math.sqrt(np.mean(e[:, 1] ** 2)):.3f}",
                         f"{np.sum(e[:, 0] ** 2) / h2 * 100:.1f}",
                         f"{np.sum(e[:, 1] ** 2) / t2 * 100:.1f}",
                         f"{np.sum(e[:, 0]) / np.sum(seg_time[m]) * 1e3:+.3f}",
                         f"{al[fm].mean():.1e}",
                         "-" if np.isnan(upd[m]).all()
                         else f"{math.sqrt(np.mean(upd[m] ** 2)) * 1e3:.2f}"])
        print(f"\n-- {name} --")
        print(table(rows, ["phase", "time %", "segments", "heading rms mrad",
                           "transl. rms mm", "share heading^2 %", "share transl.^2 %",
                           "heading bias mrad/s", "alarms/frame",
                           "heading by update rms mrad"]))


if __name__ == "__main__":
    main()
