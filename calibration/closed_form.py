r"""The thesis's closed-form calibration (section 5, eqs. 1-10), as the baseline.

The OCR of the equations is garbled; they are restated here from the geometry of the
thesis's model (sensor i on a circle of radius :math:`Ra_i` at :math:`\theta_i - \delta_i`,
its x axis tangential, its y axis radial; :mod:`estimator.params`), which is what the
surviving fragments (``1000 sin(delta_i) / sum s_y,i``, the perimeter argument) show.

Experiment i: D = 1000 mm straight along sensor i's nominal x axis (body direction
:math:`\alpha_i = \theta_i - 90°`), five runs. :math:`S^{(i)}_{x,j}, S^{(i)}_{y,j}` are
the sums of sensor j's counts over the run, in its right-handed frame (flip_y applied);
the runs of one experiment are averaged.

.. math::
    (1)\ \ \delta_i = \arctan\big(S^{(i)}_{y,i} / S^{(i)}_{x,i}\big) \qquad
    (2)\ \ r_{x,i} = D\cos\delta_i / S^{(i)}_{x,i} \qquad
    (3)\ \ r_{y,i} = D\sin\delta_i / S^{(i)}_{y,i}

(4)-(9), the same for the other sensors j of experiment i, whose x axis makes the angle
:math:`\gamma_{ij} = \alpha_i - \alpha_j + \delta_j` with the motion:
:math:`r_{x,j} = D\cos\gamma_{ij}/S^{(i)}_{x,j}`, :math:`r_{y,j} = D\sin\gamma_{ij}/S^{(i)}_{y,j}`.
Each resolution is the mean of its estimates over the three experiments, except that
:math:`r_{y,i}` from experiment i (eq. 3, a tiny :math:`S_y`) is left out, as the thesis
advises. The rotation (5 x 360 deg about the reference point, total angle A):

.. math:: (10)\ \ Ra_i = r_{x,i}\,|S^{rot}_{x,i}| / |A|

(the perimeter travelled divided by the angle). The "+-" of Table II is the spread of the
per-run values; here the standard error of the mean over runs.

What the formulas neglect (where the least-squares calibrator does better):

- eq. 1 takes the direction of the counts as the direction of the motion: it assumes
  :math:`r_x = r_y`. With resolutions 12 % apart the disorientation is wrong by about
  12 % of itself (:math:`\tan\delta' = (r_y/r_x)\tan\delta`), e.g. 0.18 deg of 1.5 deg;
- the thesis's model ties a sensor's axes to its position angle (one :math:`\delta` for
  both): an axis glued off tangential (the simulator's axis remainder) cannot be
  represented, and the position angle then takes the axis error;
- eqs. 2-9 assume the body does not turn during a translation and moves exactly along
  the nominal direction; eq. 10 assumes a perfect rotation about the reference point,
  uses only the tangential count (drops :math:`S_y`, i.e. any radial component from an
  off-tangential axis or an off-centre rotation) and the translation runs' resolution;
- no weighting by information (the ill-conditioned estimates are averaged in with the
  good ones), no run-to-run floor effects, no uncertainty propagation beyond the spread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from trimouse.calibration import plausibility
from trimouse.calibration.manifest import Manifest, Run, iter_reports
from trimouse.estimator.errors import InputError
from trimouse.estimator.params import (
    NOMINAL_ANGLE_RAD,
    RobotParams,
    ThesisSensor,
    from_thesis_view,
)
from trimouse.estimator.records import N_SENSORS, Report

DIRECTION_MATCH_DEG = 10.0
# body direction of experiment i: along sensor i's nominal x axis
_ALPHA = [NOMINAL_ANGLE_RAD[i] - math.pi / 2.0 for i in range(N_SENSORS)]


@dataclass(frozen=True)
class ClosedFormResult:
    params: RobotParams
    values: np.ndarray  # physical: res_x, res_y, psi, x, y per sensor (as lsq.param_vector)
    std: np.ndarray
    thesis: tuple[tuple[float, float, float, float], ...]  # Ra mm, delta rad, rx, ry
    thesis_std: tuple[tuple[float, float, float, float], ...]
    warnings: tuple[str, ...]


def run_sums(run: Run) -> np.ndarray:
    """Sum of raw counts per sensor over a run, shape (3, 2)."""
    out = np.zeros((N_SENSORS, 2))
    for item in iter_reports(run.file):
        if isinstance(item, Report):
            out[item.sensor - 1, 0] += item.dx
            out[item.sensor - 1, 1] += item.dy
    return out


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _mean_se(values: list[float]) -> tuple[float, float]:
    arr = np.asarray(values, dtype=float)
    if arr.size == 0:
        return math.nan, math.nan
    se = float(arr.std(ddof=1) / math.sqrt(arr.size)) if arr.size > 1 else math.nan
    return float(arr.mean()), se


def calibrate_closed_form(
    manifest: Manifest, sums: dict[int, np.ndarray] | None = None
) -> ClosedFormResult:
    """The thesis's eqs. 1-10 on the manifest's translation and rotation runs.

    ``sums``: optional precomputed :func:`run_sums` by run index (1-based).
    """
    with np.errstate(divide="ignore", invalid="ignore"):  # a zero sum: refused below
        return _calibrate(manifest, sums)


Experiments = dict[int, list[tuple[np.ndarray, float]]]
Rotations = list[tuple[np.ndarray, float]]
ThesisRows = list[tuple[float, float, float, float]]


def _calibrate(manifest: Manifest, sums: dict[int, np.ndarray] | None) -> ClosedFormResult:
    nom = manifest.params
    experiments, rotations, warnings = _sort_runs(manifest, sums)
    thesis, thesis_std = _thesis_equations(experiments, rotations)
    params, values, std = _general_view(thesis, thesis_std, nom)
    _check_finite(thesis, manifest)
    warnings.extend(plausibility.far_from_start(params, nom))
    return ClosedFormResult(
        params=params,
        values=np.array(values),
        std=np.array(std),
        thesis=tuple(thesis),
        thesis_std=tuple(thesis_std),
        warnings=tuple(warnings),
    )


def _sort_runs(
    manifest: Manifest, sums: dict[int, np.ndarray] | None
) -> tuple[Experiments, Rotations, list[str]]:
    """Each run's count sums in right-handed sensor frames, sorted into the experiments
    (by the sensor whose x axis it runs along) and the rotations; refusals as warnings."""
    nom = manifest.params
    signs = nom.y_signs()
    experiments: Experiments = {i: [] for i in range(N_SENSORS)}
    rotations: Rotations = []
    warnings: list[str] = []
    for run in manifest.runs:
        raw = (sums or {}).get(run.index)
        if raw is None:
            raw = run_sums(run)
        s = raw * np.stack([np.ones(N_SENSORS), signs], axis=1)  # right-handed sensor frames
        if not np.any(s):
            warnings.append(plausibility.refused(run, "no counts: the file holds no motion"))
            continue
        contradiction = plausibility.contradicted_truth(run, raw.reshape(6), nom)
        if contradiction is not None:
            warnings.append(contradiction)
        if run.kind == "translation":
            match = [
                i
                for i in range(N_SENSORS)
                if abs(_wrap_deg((run.direction_deg or 0.0) - math.degrees(_ALPHA[i])))
                < DIRECTION_MATCH_DEG
            ]
            if not match:
                warnings.append(
                    plausibility.refused(run, "direction not along a sensor's x axis")
                )
                continue
            experiments[match[0]].append((s, float(run.distance_mm or 0.0)))
        elif run.kind == "rotation":
            rotations.append((s, math.radians(float(run.angle_deg or 0.0))))
        else:
            warnings.append(
                plausibility.refused(run, "pose runs are not part of the thesis's method")
            )
    missing = [f"experiment {i + 1}" for i in range(N_SENSORS) if not experiments[i]]
    if missing or not rotations:
        what = ", ".join(missing + ([] if rotations else ["a rotation run"]))
        raise InputError(
            manifest.path,
            f"the thesis's closed form needs translation runs along each sensor's x axis and "
            f"a rotation; missing: {what}",
            field="run",
        )
    return experiments, rotations, warnings


def _thesis_equations(
    experiments: Experiments, rotations: Rotations
) -> tuple[ThesisRows, ThesisRows]:
    """Eqs. 1-10: per sensor (Ra, delta, rx, ry) and their standard errors."""
    # eq. 1 per run of experiment i
    delta_runs = {
        i: [math.atan2(s[i, 1], s[i, 0]) for s, _ in experiments[i]] for i in range(N_SENSORS)
    }
    delta = [_mean_se(delta_runs[i])[0] for i in range(N_SENSORS)]
    rx_est: dict[int, list[float]] = {j: [] for j in range(N_SENSORS)}
    ry_est: dict[int, list[float]] = {j: [] for j in range(N_SENSORS)}
    for i in range(N_SENSORS):
        for s, dist in experiments[i]:
            for j in range(N_SENSORS):
                gamma = _ALPHA[i] - _ALPHA[j] + delta[j]  # eqs. 2, 4-9 (delta_i if j == i)
                rx_est[j].append(dist * math.cos(gamma) / s[j, 0])
                if j != i:  # eq. 3 (the perpendicular axis) is left out, as the thesis advises
                    ry_est[j].append(dist * math.sin(gamma) / s[j, 1])
    rx = [_mean_se(rx_est[j]) for j in range(N_SENSORS)]
    ry = [_mean_se(ry_est[j]) for j in range(N_SENSORS)]
    ra_runs = {
        j: [rx[j][0] * abs(s[j, 0]) / abs(angle) for s, angle in rotations]
        for j in range(N_SENSORS)
    }
    ra = [_mean_se(ra_runs[j]) for j in range(N_SENSORS)]
    thesis, thesis_std = [], []
    for j in range(N_SENSORS):
        d_mean, d_se = _mean_se(delta_runs[j])
        # Ra's error also carries r_x's (eq. 10 multiplies by it)
        ra_se = math.sqrt(
            (ra[j][1] if np.isfinite(ra[j][1]) else 0.0) ** 2
            + (ra[j][0] * rx[j][1] / rx[j][0]) ** 2
        )
        thesis.append((ra[j][0], d_mean, rx[j][0], ry[j][0]))
        thesis_std.append((ra_se, d_se, rx[j][1], ry[j][1]))
    return thesis, thesis_std


def _general_view(
    thesis: ThesisRows, thesis_std: ThesisRows, nom: RobotParams
) -> tuple[RobotParams, list[float], list[float]]:
    """The parameters of the thesis's rows, with their stds, and the physical values and
    stds in :func:`lsq.param_vector`'s order."""
    params = from_thesis_view(
        tuple(ThesisSensor(*row) for row in thesis),  # type: ignore[arg-type]
        flip_y=True,
        estimator=nom.estimator,
        name=f"{nom.name or 'robot'}-thesis-calibrated",
    )
    values, std = [], []
    for j, s in enumerate(params.sensors):
        ra_v, d_v, rx_v, ry_v = thesis[j]
        ra_s, d_s, rx_s, ry_s = thesis_std[j]
        ang = NOMINAL_ANGLE_RAD[j] - d_v
        sx = math.hypot(math.cos(ang) * ra_s, ra_v * math.sin(ang) * d_s)
        sy = math.hypot(math.sin(ang) * ra_s, ra_v * math.cos(ang) * d_s)
        values += [s.res_x_mm, s.res_y_mm, s.orientation_rad, s.x_mm, s.y_mm]
        std += [rx_s, ry_s, d_s, sx, sy]
    params = replace(
        params,
        sensors=tuple(
            replace(
                s,
                flip_y=n.flip_y,
                device=n.device,
                res_x_mm_std=_finite(std[5 * j]),
                res_y_mm_std=_finite(std[5 * j + 1]),
                orientation_rad_std=_finite(std[5 * j + 2]),
                x_mm_std=_finite(std[5 * j + 3]),
                y_mm_std=_finite(std[5 * j + 4]),
            )
            for j, (s, n) in enumerate(zip(params.sensors, nom.sensors, strict=True))
        ),
    )
    return params, values, std


def _check_finite(thesis: ThesisRows, manifest: Manifest) -> None:
    problem = next(
        (
            f"sensor[{j + 1}]: {name} not finite"
            for j in range(N_SENSORS)
            for name, value in zip(("Ra", "delta", "rx", "ry"), thesis[j], strict=True)
            if not math.isfinite(value)
        ),
        None,
    )
    if problem is not None:
        raise InputError(
            manifest.path,
            f"the closed form has no solution for these runs ({problem}: a sensor's "
            "counts sum to zero in an experiment)",
            field="run",
        )


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None
