"""trimouse estimator: the core (parameters, records, kinematics, filters, gates).

This package imports nothing else of trimouse; ``devices``, ``calibration`` and the
``trimouse`` application build on it.
"""

from __future__ import annotations

import os
import sys
import tempfile


def numba_cache_usable(package_dir: str | None = None, home: str | None = None) -> bool:
    """Make sure numba can cache the EKF kernels, or say that it cannot.

    numba caches compiled code beside the source or in the user's cache folder; on a
    robot's read-only system image neither is writable and ``@njit(cache=True)`` then
    refuses to compile ("no locator available"). In that case the cache goes to a
    writable temporary folder (``NUMBA_CACHE_DIR``); with none at all, False: the kernels
    are compiled without a cache (a few seconds at each start). An explicit
    ``NUMBA_CACHE_DIR`` is respected.
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return True
    package_dir = package_dir or os.path.dirname(os.path.abspath(__file__))
    home = home or os.path.expanduser("~")
    user_cache = os.path.join(home, ".cache")
    if os.access(package_dir, os.W_OK):
        return True
    if os.access(user_cache if os.path.isdir(user_cache) else home, os.W_OK):
        return True
    try:
        folder = os.path.join(tempfile.gettempdir(), f"trimouse-numba-{os.getuid()}")
        os.makedirs(folder, exist_ok=True)
    except (OSError, FileNotFoundError):
        return False
    os.environ["NUMBA_CACHE_DIR"] = folder
    if "numba" in sys.modules:  # numba read its settings already
        sys.modules["numba"].config.CACHE_DIR = folder
    return True


def load_numba_numpy_support() -> None:
    """Load numba's numpy support (its CPU target's registries) without its BLAS check.

    The check imports scipy.linalg (and through it numpy.f2py) to find BLAS for ``np.dot``
    in compiled code, at the first compile or cache load of every process: about half a
    second of every command's start. The kernels here use no BLAS (plain loops), so the
    check is made to fail for that one import; where scipy.linalg is loaded already,
    numba finds it as usual. Called by the kernel modules before their first compile.
    """
    if "numba.np.arraymath" in sys.modules:
        return
    key = "scipy.linalg.cython_blas"
    hide = key not in sys.modules
    if hide:
        sys.modules[key] = None  # type: ignore[assignment]  # an import of it now fails
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        if hide and sys.modules.get(key, 0) is None:
            del sys.modules[key]
