"""numba kernels of the small dense linear algebra the compiled filters share: the
Cholesky factor and the inverse of a symmetric positive definite matrix, in plain loops
(no BLAS, no LAPACK call overhead on matrices of 3 x 3 to 6 x 6)."""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator._jit import CACHE, njit


@njit(cache=CACHE)
def cholesky_into(a, n, low):
    """The lower Cholesky factor of SPD a (n x n) into ``low`` (zeroed); False if not PD."""
    for j in range(n):
        for i in range(n):
            low[j, i] = 0.0
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        low[j, j] = d
        for i in range(j + 1, n):
            v = a[i, j]
            for k in range(j):
                v -= low[i, k] * low[j, k]
            low[i, j] = v / d
    return True


@njit(cache=CACHE)
def cholesky_inverse_into(a, n, out):
    """out = a^{-1} for SPD a (n x n) via Cholesky; False if not PD."""
    low = np.empty((n, n))
    if not cholesky_into(a, n, low):
        return False
    # inverse of the lower factor
    li = np.zeros((n, n))
    for j in range(n):
        li[j, j] = 1.0 / low[j, j]
        for i in range(j + 1, n):
            v = 0.0
            for k in range(j, i):
                v -= low[i, k] * li[k, j]
            li[i, j] = v / low[i, i]
    for i in range(n):
        for j in range(i, n):
            v = 0.0
            for k in range(j, n):
                v += li[k, i] * li[k, j]
            out[i, j] = v
            out[j, i] = v
    return True


@njit(cache=CACHE)
def quadratic_form(v, m, n):
    """v^T m v over the first ``n`` entries, summed row by row (a test statistic, a NIS)."""
    total = 0.0
    for a in range(n):
        for b in range(n):
            total += v[a] * m[a, b] * v[b]
    return total
