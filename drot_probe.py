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
est = make_estimator(Method.EKF, params, gate=default_gate(Method.EKF))
truth = res.truth_array()
c0 = S.calib.start
def drot(x):
    c = x[S.calib].reshape(3, 3)
    return c[0, 0] - 0.5 * (c[1, 0] + c[2, 0])
prev = 0.0
acc = []
for k, f in enumerate(frames):
    st = est.update(f)
    d = drot(est.x)
    j = min(np.searchsorted(truth[:, 0], st.pose.t_s), len(truth) - 1)
    acc.append((st.pose.t_s, d - prev, d, st.gate.decision.value if st.gate else "-", np.degrees(st.pose.phi_rad - truth[j, 3]), est.x[S.omega]))
    prev = d
    if st.pose.t_s > float(sys.argv[2]): break
A = acc
tot = sum(abs(a[1]) for a in A)
print("total |d drot|", tot, "net", A[-1][2])
big = sorted(A, key=lambda a: -abs(a[1]))[:15]
for a in sorted(big): print(f"t {a[0]:.3f} dd {a[1]*100:+.3f}% drot {a[2]*100:+.2f}% gate {a[3]} dphi {a[4]:+.2f} w {a[5]:+.3f}")
# cumulative by 0.25 s
for tt in np.arange(0, float(sys.argv[2]), 0.25):
    sel = [a for a in A if tt <= a[0] < tt + 0.25]
    if sel: print(f"{tt:5.2f} sum dd {sum(a[1] for a in sel)*100:+.3f}%  n {len(sel)} alarms {sum(a[3] not in ('accept','idle','-') for a in sel)} dphi {sel[-1][4]:+.2f} w {sel[-1][5]:+.4f}")
