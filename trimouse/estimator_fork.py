"""An estimator forked mid-log: an independent copy of it, and its parity gate's
false-alarm probability set in place, its state untouched."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import is_dataclass, replace

import numpy as np

from trimouse.estimator._ekf_batch_kernel import CF_THR3
from trimouse.estimator._ekf_kernels import C_THR3
from trimouse.estimator._lsq_kernel import N_THR3
from trimouse.estimator.chi2 import chi2_upper_quantile
from trimouse.estimator.gate import ParityGate
from trimouse.estimator.method_types import FrameEstimator


def copy_estimator(estimator: FrameEstimator) -> FrameEstimator:
    """An independent copy of ``estimator``, state and all (``copy.deepcopy``), sharing
    what never changes: its frozen dataclasses (the parameters) and read-only arrays (a
    writable copy of those would also be another type to the compiled kernels, a second
    compilation)."""
    memo: dict[int, object] = {}
    _share_immutable(estimator, memo, depth=3)
    return copy.deepcopy(estimator, memo)


def _share_immutable(value: object, memo: dict[int, object], depth: int) -> None:
    if isinstance(value, np.ndarray):
        if not value.flags.writeable:
            memo[id(value)] = value
        return
    if is_dataclass(value) and not isinstance(value, type) and value.__dataclass_params__.frozen:
        memo[id(value)] = value
        return
    if depth == 0:
        return
    if isinstance(value, tuple | list):
        items: Sequence[object] = value
    elif hasattr(value, "__dict__") and not isinstance(value, type):
        items = list(vars(value).values())
    else:
        return
    for item in items:
        _share_immutable(item, memo, depth - 1)


def set_false_alarm_prob(estimator: FrameEstimator, pfa: float) -> None:
    """Make ``estimator`` (the EKF or lsq, with the parity gate) test at false-alarm
    probability ``pfa`` from its next frame on, its state untouched: every value the
    probability sets at construction (``ParityGate.__init__``, the kernels' constants)
    as a fresh estimator at ``pfa`` has them (``tests/trimouse/test_gate_sweep.py`` compares the
    two attribute by attribute)."""
    gate = getattr(estimator, "_gate", None)
    if type(gate) is not ParityGate:
        raise TypeError(f"{type(estimator).__name__}: no parity gate to set")
    gate.threshold3 = chi2_upper_quantile(3, pfa)
    gate.threshold1_detect = chi2_upper_quantile(1, pfa)
    config = getattr(estimator, "config", None)
    if config is not None:
        estimator.config = replace(config, gate_false_alarm_prob=pfa)  # type: ignore[attr-defined]
        estimator.params = replace(estimator.params, estimator=estimator.config)  # type: ignore[attr-defined]
    kernel_config = getattr(estimator, "_kcfg", None)  # the EKF's (its _k_args hold it too)
    if kernel_config is not None:
        kernel_config[C_THR3] = gate.threshold3
        kept = getattr(estimator, "_batch_constants", None)  # built at its first batch
        if kept is not None:
            kept[0][CF_THR3] = gate.threshold3
    kernel_args = getattr(estimator, "_kernel_args", None)  # lsq's
    if kernel_args is not None:
        kernel_args[1][N_THR3] = gate.threshold3
