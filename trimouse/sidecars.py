"""The replay's sidecar files, written from a chunk of steps' columns (trimouse.pipeline):
the covariance CSV and the gate log (JSON Lines), each row as the per-frame path wrote it."""

from __future__ import annotations

import json
from typing import TextIO

import numpy as np

from trimouse.devices.tum import NonFiniteOutput, tum_rows
from trimouse.estimator.method_types import Decision
from trimouse.estimator.step_batch import ACCEPT_PLAIN, DECISION_CODE, StepBatch

COVARIANCE_HEADER = "t,xx_mm2,xy_mm2,xphi_mm_rad,yy_mm2,yphi_mm_rad,phiphi_rad2\n"
_COVARIANCE_ROW = "%.9f," + ",".join(["%.9g"] * 6) + "\n"
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_ROWS_PER_FORMAT = 4096


def write_tum_rows(out: TextIO, t_s: np.ndarray, pose: np.ndarray) -> None:
    for text in tum_rows(t_s, pose):
        out.write(text)


def write_covariance_rows(out: TextIO, t_s: np.ndarray, cov: np.ndarray) -> None:
    """t and the upper triangle of cov(x_mm, y_mm, phi_rad) per row (NaN where unknown:
    a method without covariance, all six; the command refuses --covariance for those).
    A row partly NaN, or infinite, is refused (:class:`devices.tum.NonFiniteOutput`)."""
    table = np.column_stack([t_s] + [cov[:, a, b] for a, b in _UPPER])
    finite = np.isfinite(table[:, 1:])
    good = finite.all(axis=1) | (np.isnan(table[:, 1:]).all(axis=1) & np.isfinite(table[:, 0]))
    if not good.all():
        raise NonFiniteOutput(float(t_s[np.argmin(good)]), "the pose covariance")
    for start in range(0, len(table), _ROWS_PER_FORMAT):
        block = table[start : start + _ROWS_PER_FORMAT]
        out.write((_COVARIANCE_ROW * len(block)) % tuple(block.ravel().tolist()))


_IDLE, _ACCEPT = DECISION_CODE[Decision.IDLE], DECISION_CODE[Decision.ACCEPT]


def write_gate_rows(out: TextIO, steps: StepBatch) -> None:
    """One JSON line per frame with a gate record (GateRecord.to_json_dict), as
    ``json.dumps`` writes it: the columns' rows from a template, the others whole."""
    if steps.gate is None:
        return
    name = json.dumps(steps.gate)
    accept = '{"t": %r, "gate": ' + name + ', "statistic": %r, "threshold": %r, '
    accept += '"decision": "accept", "sensor": null, "nis": %r}\n'
    idle = '{"t": %r, "gate": ' + name + ', "statistic": %r, "threshold": %r, '
    idle += '"decision": "idle", "sensor": null}\n'
    t, stat, thr, nis = (steps.t_s.tolist(), steps.statistic.tolist(),
                         steps.threshold.tolist(), steps.nis.tolist())  # fmt: skip
    decision, healthy = steps.decision.tolist(), steps.health_ok.tolist()
    if steps.distance_change_mm is not None:  # the distance gate: its changes' detail
        accept = accept.replace('"nis": %r}', '"distance_change_mm": [%r, %r, %r]}')
        nis = steps.distance_change_mm.tolist()
    elif steps.accept_detail == ACCEPT_PLAIN:  # lsq: no detail
        accept = accept.replace(', "nis": %r}', "}")
        nis = [[] for _ in t]
    lines = []
    for j in range(len(t)):
        rec = steps.records.get(j)
        plain = np.isfinite(stat[j]) and np.isfinite(thr[j]) and (
            decision[j] == _IDLE or (healthy[j] and np.all(np.isfinite(nis[j])))
        )
        if rec is not None or not plain:
            lines.append(json.dumps(steps.record(j).to_json_dict()) + "\n")  # type: ignore[union-attr]
        elif decision[j] == _ACCEPT:
            lines.append(accept % (t[j], stat[j], thr[j], *np.atleast_1d(nis[j]).tolist()))
        elif decision[j] == _IDLE:
            lines.append(idle % (t[j], stat[j], thr[j]))
        else:
            lines.append(json.dumps(steps.record(j).to_json_dict()) + "\n")  # type: ignore[union-attr]
    out.write("".join(lines))
