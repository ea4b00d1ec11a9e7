import sys, math, os
sys.path.insert(0, os.getcwd() + "/benchmarks")
from dataclasses import replace
import numpy as np
from families import FAMILIES, drive_config, nominal_given
from trimouse.devices.simulator import simulate
from trimouse.devices.framer import frames_from_items
from trimouse.estimator.methods import Method, make_estimator, default_gate
from trimouse.estimator.state import S
fam = FAMILIES[os.environ.get("FAM", "umbmark-flat-nominal")]; seed = int(sys.argv[1])
res = simulate(fam.scenario(seed), drive_config(fam), seed)
given = nominal_given(res) if fam.nominal_params else res.true_params
frames = list(frames_from_items(res.reports, fam.frame_period_s, res.source().report_interval_s))
params = replace(given, estimator=res.config.nominal.estimator)
truth = res.truth_array()
def run(m):
    est = make_estimator(m, params, gate=default_gate(m))
    out = []
    for f in frames:
        st = est.update(f)
        out.append((st.pose.t_s, st.pose.phi_rad, est.x[S.calib].copy() if m is Method.EKF else None))
    return out
th = run(Method.THESIS); ek = run(Method.EKF)
t = np.array([a[0] for a in th])
ph_true = np.interp(t, truth[:, 0], truth[:, 3])
eth = np.degrees(np.array([a[1] for a in th]) - ph_true)
eek = np.degrees(np.array([a[1] for a in ek]) - ph_true)
w = np.gradient(ph_true, t)
moving_turn = np.abs(w) > 0.2
# segments
seg = np.r_[0, np.flatnonzero(np.diff(moving_turn.astype(int))) + 1, len(t)]
for a, b in zip(seg[:-1], seg[1:]):
    kind = "turn" if moving_turn[a] else "strt"
    c = ek[b - 1][2].reshape(3, 3)
    drot = c[0, 0] - 0.5 * (c[1, 0] + c[2, 0])
    print(f"{kind} {t[a]:6.2f}-{t[b-1]:6.2f}  thesis d {eth[b-1]-eth[a]:+7.2f}  ekf d {eek[b-1]-eek[a]:+7.2f}   ekf tot {eek[b-1]:+7.2f} thesis tot {eth[b-1]:+7.2f}  a_x {c[0,0]*100:+.2f} {c[1,0]*100:+.2f} {c[2,0]*100:+.2f} drot {drot*100:+.2f}")
