"""Small dense linear algebra for the EKF's numpy path, on numpy's raw LAPACK gufuncs."""

from __future__ import annotations

import numpy as np

try:  # the public wrappers cost ~10 us per 6x6 call
    from numpy.linalg import _umath_linalg as _ul

    def inv(a: np.ndarray) -> np.ndarray:
        return _ul.inv(a, signature="d->d")

    def cholesky(a: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            out = _ul.cholesky_lo(a, signature="d->d")
        if not np.isfinite(out).all():
            raise np.linalg.LinAlgError("not positive definite")
        return out
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
    inv = np.linalg.inv
    cholesky = np.linalg.cholesky
