"""How much of the EKF's over-confidence with nominal parameters are the sensors' positions?

    .venv/bin/python benchmarks/position_consider.py [--families F,...] [--seeds 20]
                                                     [--jobs N] [--set KEY=VALUE ...]

The filter holds the sensors' positions as given (the mice cannot tell them from a
calibration change, docs/model.md), and its pose covariance leaves out what their errors
make of the pose. A Schmidt ("consider") filter would carry that share: the sensitivity J
of the estimate to the positions it was given, with their uncertainty Sigma_p, adds
J Sigma_p J^T to the pose covariance. This measures it before such a filter is built:
per drive, J by finite differences (each sensor's given radius moved by its mounting
tolerance, then its angle, the drive replayed each time: seven replays a drive), Sigma_p
the simulated mount's tolerances (radius and angle, per sensor, independent), and the
final pose's NEES with the filter's covariance alone and with J Sigma_p J^T added. Where
the consider term brings the mean NEES inside its 95 % bounds, a consider treatment of the
positions makes the covariance honest; where it does not, something else is over-confident.
The ATE is not changed by it (the estimate is the same).

Then how strongly each method's final heading depends on the given positions: the change of
the final heading when one sensor's given radius moves by its tolerance (its magnitude,
the largest over the sensors, the median over the drives), for the thesis method, the EKF
and the EKF without self-calibration. A method whose heading moves by tens of degrees for
half a millimetre is not uncertain but ill-conditioned: a consider term cannot make its
covariance honest.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
from multiprocessing import Pool  # noqa: E402

import numpy as np  # noqa: E402
from common import parse_settings, table  # noqa: E402
from families import FAMILIES, nees_bounds, simulate_drive  # noqa: E402
from trimouse.devices.simulator import MOUNT_TYPICAL  # noqa: E402
from trimouse.estimator.factory import default_gate, make_estimator  # noqa: E402
from trimouse.estimator.method_types import Method  # noqa: E402
from trimouse.estimator.params import RobotParams  # noqa: E402

DEFAULT_FAMILIES = ("umbmark-flat-nominal", "umbmark-carpet-nominal", "agile-nominal",
                    "umbmark-flat-nominal-exact-positions", "umbmark-flat")


# (name, method, self-calibration) whose heading sensitivity is measured
SENSITIVITY_OF = (("thesis", Method.THESIS, True), ("EKF", Method.EKF, True),
                  ("EKF, no self-calibration", Method.EKF, False))


def final_pose(params: RobotParams, frames: list, method: Method = Method.EKF,
               self_calibration: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """A method's final pose (x mm, y mm, phi rad) and its covariance (None: thesis)."""
    est = make_estimator(method, params, gate=default_gate(method),
                         self_calibration=self_calibration)
    pose = None
    for f in frames:
        pose = est.update(f).pose
    assert pose is not None
    cov = None if pose.covariance is None else np.asarray(pose.covariance)
    return np.array([pose.x_mm, pose.y_mm, pose.phi_rad]), cov


def moved(params: RobotParams, sensor: int, radius_mm: float, angle_rad: float) -> RobotParams:
    """``params`` with one sensor's position moved out by ``radius_mm`` and turned about
    the robot's centre by ``angle_rad``."""
    s = params.sensors[sensor - 1]
    r, delta = math.hypot(s.x_mm, s.y_mm), math.atan2(s.y_mm, s.x_mm)
    r, delta = r + radius_mm, delta + angle_rad
    return params.with_sensor(sensor, x_mm=r * math.cos(delta), y_mm=r * math.sin(delta))


def drive_nees(args: tuple[str, int, dict]) -> list[float]:
    """[NEES with the filter's covariance, with the positions' consider term added, the
    consider term's share of the heading variance] of one drive's final pose, then per
    method of :data:`SENSITIVITY_OF` the largest |change of its final heading| (deg) over
    the sensors when one sensor's given radius moves by its tolerance."""
    family_name, seed, settings = args
    family = FAMILIES[family_name]
    result, params, frames = simulate_drive(family, seed, settings)
    # the tolerance a builder would state: the typical mount's (the simulated drives'),
    # also where the drive's sensors sit exactly (the filter is not told that)
    radius_std, angle_std = MOUNT_TYPICAL.radius_std_mm, MOUNT_TYPICAL.delta_std_rad
    pose0, cov = final_pose(params, frames)
    assert cov is not None
    columns, variances = [], []
    for sensor in (1, 2, 3):
        for dr, dd, var in ((radius_std, 0.0, radius_std**2), (0.0, angle_std, angle_std**2)):
            pose, _ = final_pose(moved(params, sensor, dr, dd), frames)
            step = dr or dd
            columns.append((pose - pose0) / step)
            variances.append(var)
    jac = np.array(columns).T  # (3, 6)
    consider = jac @ np.diag(variances) @ jac.T
    err = pose0 - result.final_pose
    err[2] = math.remainder(err[2], 2 * math.pi)
    plain = float(err @ np.linalg.solve(cov, err))
    with_positions = float(err @ np.linalg.solve(cov + consider, err))
    share = float(consider[2, 2] / (cov[2, 2] + consider[2, 2]))

    def heading_change_deg(method: Method, calibrating: bool) -> float:
        if method is Method.EKF and calibrating:  # J's radius columns: replayed above
            return math.degrees(float(np.max(np.abs(jac[2, 0::2])))) * radius_std
        base, _ = final_pose(params, frames, method, calibrating)
        heading = [final_pose(moved(params, k, radius_std, 0.0), frames, method, calibrating)[0][2]
                   for k in (1, 2, 3)]
        return math.degrees(float(np.max(np.abs(np.array(heading) - base[2]))))

    sensitivity = [heading_change_deg(method, calib) for _, method, calib in SENSITIVITY_OF]
    return [plain, with_positions, share, *sensitivity]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--families", default=",".join(DEFAULT_FAMILIES))
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an [estimator] setting for the EKF (repeatable)")
    args = ap.parse_args()
    families = [f for f in args.families.split(",") if f]
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        ap.error(f"unknown family {unknown[0]!r}; known: {', '.join(FAMILIES)}")
    try:
        settings = parse_settings(args.set)
    except ValueError as err:
        ap.error(str(err))
    rows = []
    with Pool(args.jobs) as pool:
        for name in families:
            parts = np.array(pool.map(drive_nees, [(name, s, settings) for s in range(args.seeds)]))
            lo, hi = nees_bounds(len(parts))
            rows.append([name, str(len(parts)), f"{parts[:, 0].mean():.2f}",
                         f"{parts[:, 1].mean():.2f}", f"[{lo:.2f}, {hi:.2f}]",
                         f"{np.median(parts[:, 2]) * 100:.0f} %",
                         *(f"{np.median(parts[:, 3 + m]):.2f}" for m in range(3))])
    print(table(rows, ["family", "drives", "EKF NEES", "with the positions considered",
                       "95 % bounds", "positions' share of heading var. (median)",
                       *(f"{name}: heading change deg (median)" for name, _, _ in SENSITIVITY_OF)]))


if __name__ == "__main__":
    main()
