"""usage: variants.py FAMILY SEEDS name:k=v,k=v ..."""
import sys, math, os
sys.path.insert(0, __import__("os").getcwd() + "/benchmarks")
from dataclasses import replace
import numpy as np
from multiprocessing import Pool
from families import FAMILIES, drive_config, nominal_given, _ate_mm
from trimouse.devices.simulator import simulate
from trimouse.devices.framer import frames_from_items
from trimouse.estimator.methods import Method, make_estimator, default_gate
from trimouse.estimator.state import S

fam = FAMILIES[sys.argv[1]]
seeds = [int(s) for s in sys.argv[2].split(",")]
variants = [("base", {})]
for spec in sys.argv[3:]:
    name, _, kv = spec.partition(":")
    d = {}
    for item in filter(None, kv.split(",")):
        k, v = item.split("=")
        d[k] = float(v)
    variants.append((name, d))

def one(seed):
    cfg0 = drive_config(fam)
    if os.environ.get("TM_MOUNT"):
        from trimouse.devices.simulator import MountErrors
        r, d, a = (float(v) for v in os.environ["TM_MOUNT"].split(","))
        cfg0 = replace(cfg0, mount=MountErrors(r, d, a))
    res = simulate(fam.scenario(seed), cfg0, seed)
    given = nominal_given(res) if fam.nominal_params else res.true_params
    base_cfg = replace(res.config.nominal.estimator, frame_period_s=fam.frame_period_s, **fam.floor)
    frames = list(frames_from_items(res.reports, fam.frame_period_s, res.source().report_interval_s))
    truth = res.truth_array()
    out = {}
    for m in (Method.THESIS,):
        est = make_estimator(m, replace(given, estimator=base_cfg), gate=default_gate(m))
        traj = np.array([[p.t_s, p.x_mm, p.y_mm, p.phi_rad] for p in (est.update(f).pose for f in frames)])
        out["thesis"] = (_ate_mm(traj, truth), math.degrees(traj[-1, 3] - res.final_pose[2]))
    for name, d in variants:
        cfg = replace(base_cfg, **d)
        from trimouse.estimator.ekf import EkfOdometry
        est = EkfOdometry(replace(given, estimator=cfg), gate=default_gate(Method.EKF), backend=os.environ.get("TM_BACKEND", "auto"))
        traj = np.array([[p.t_s, p.x_mm, p.y_mm, p.phi_rad] for p in (est.update(f).pose for f in frames)])
        out[name] = (_ate_mm(traj, truth), math.degrees(traj[-1, 3] - res.final_pose[2]))
    return seed, out

with Pool(int(__import__("os").environ.get("JOBS", "2"))) as pool:
    allr = pool.map(one, seeds)
names = ["thesis"] + [n for n, _ in variants]
print("seed  " + "  ".join(f"{n:>16s}" for n in names))
for seed, out in allr:
    print(f"{seed:4d}  " + "  ".join(f"{out[n][0]:8.1f} {out[n][1]:+6.1f}" for n in names))
ates = {n: np.array([o[n][0] for _, o in allr]) for n in names}
th = ates["thesis"]
print("mean  " + "  ".join(f"{ates[n].mean():8.1f}       " for n in names))
print("r/th  " + "  ".join(f"med {np.median(ates[n]/th):4.2f} max {np.max(ates[n]/th):4.2f}" for n in names))
