import sys, math
sys.path.insert(0, __import__("os").getcwd() + "/benchmarks")
from dataclasses import replace
import numpy as np
from families import FAMILIES, drive_config, nominal_given, _ate_mm
from trimouse.devices.simulator import simulate
from trimouse.devices.framer import frames_from_items
from trimouse.estimator.methods import Method, make_estimator, default_gate
from trimouse.estimator.state import S
fam = FAMILIES["umbmark-flat-nominal"]; seed = int(sys.argv[1]) if len(sys.argv) > 1 else 3
res = simulate(fam.scenario(seed), drive_config(fam), seed)
given = nominal_given(res)
frames = list(frames_from_items(res.reports, fam.frame_period_s, res.source().report_interval_s))
params = replace(given, estimator=res.config.nominal.estimator)
est = make_estimator(Method.EKF, params, gate=default_gate(Method.EKF))
rows = []
truth = res.truth_array()
for k, f in enumerate(frames):
    st = est.update(f)
    x = est.x
    rows.append(np.r_[st.pose.t_s, st.pose.phi_rad, x[S.twist], x[S.calib], np.sqrt(np.diag(est.P)[S.calib])])
A = np.array(rows)
np.save("/tmp/m/drift.npy", A)
t = A[:, 0]
for tt in np.arange(0, t[-1], 2.0):
    i = np.searchsorted(t, tt)
    r = A[i]
    j = np.searchsorted(truth[:, 0], r[0]); ph = truth[min(j, len(truth)-1), 3]
    print(f"{tt:5.1f} dphi {np.degrees(r[1]-ph):+7.2f} v {r[2]:6.1f} w {r[4]:5.2f} | a " + " ".join(f"{v*100:+6.2f}" for v in r[5:14]) + " | sd " + " ".join(f"{v*100:5.2f}" for v in r[14:23]))
print("calibration_steps", est.calibration_steps, "health", est.health_failures)
