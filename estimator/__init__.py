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
