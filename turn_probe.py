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
t0, t1 = float(sys.argv[2]), float(sys.argv[3])
res = simulate(fam.scenario(seed), drive_config(fam), seed)
given = nominal_given(res) if fam.nominal_params else res.true_params
frames = list(frames_from_items(res.reports, fam.frame_period_s, res.source().report_interval_s))
params = replace(given, estimator=res.config.nominal.estimator)
truth = res.truth_array()
est = make_estimator(Method.EKF, params, gate=default_gate(Method.EKF))
for k, f in enumerate(frames):
    st = est.update(f)
    t = st.pose.t_s
    if t0 <= t <= t1 and k % int(os.environ.get("EVERY", "3")) == 0:
        ph = np.interp(t, truth[:, 0], truth[:, 3]); ph0 = np.interp(t - 0.008, truth[:, 0], truth[:, 3])
        c = est.x[S.calib].reshape(3, 3)
        print(f"{t:7.3f} w {est.x[S.omega]:+.3f} true {(ph-ph0)/0.008:+.3f} dphi {np.degrees(st.pose.phi_rad-ph):+7.2f} gate {st.gate.decision.value if st.gate else '-':8s} a_x {c[0,0]*100:+.2f} {c[1,0]*100:+.2f} {c[2,0]*100:+.2f} b {c[0,2]*1e3:+.1f} {c[1,2]*1e3:+.1f} {c[2,2]*1e3:+.1f} z {f.counts.ravel() if hasattr(f,'counts') else ''}")
    if t > t1: break
