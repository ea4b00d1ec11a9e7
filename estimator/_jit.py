"""numba, set up once for every compiled kernel of the package.

The cache folder is chosen before numba is imported (numba reads ``NUMBA_CACHE_DIR``
once, see :func:`estimator.numba_cache_usable`), and numba's numpy support is loaded
without its BLAS check (:func:`estimator.load_numba_numpy_support`). Kernels decorate
with ``@njit(cache=CACHE)``.

numba caches a kernel keyed on the file that defines it alone, with the kernels it calls
compiled in: after editing a kernel that others call, clear ``estimator/__pycache__/*.nb[ci]``
(and ``devices/__pycache__/*.nb[ci]``).
"""

from __future__ import annotations

from trimouse.estimator import load_numba_numpy_support, numba_cache_usable

CACHE = numba_cache_usable()  # before numba is imported: it reads NUMBA_CACHE_DIR once

from numba import njit  # noqa: E402

load_numba_numpy_support()  # no BLAS check: half a second of every start (estimator)

__all__ = ["CACHE", "njit"]
