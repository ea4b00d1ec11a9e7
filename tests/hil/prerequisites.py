"""What the HIL rig needs on this host, and where its files lie.

The guest is the Debian 12 kernel with a busybox initramfs (``tests/hil/setup.sh`` builds
both into ``tests/hil/cache``); it mounts the host's ``/`` read-only over virtio-9p and its
workdir writable, so it runs this very checkout with the interpreter that runs the tests
(:func:`guest_python`), which must therefore lie where the guest sees the host.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

HIL_DIR = Path(__file__).resolve().parent
REPO = HIL_DIR.parent.parent
CACHE = Path(os.environ.get("TRIMOUSE_HIL_CACHE", HIL_DIR / "cache"))

# The guest mounts its own tmpfs over these host folders (tests/hil/init): what lies below
# them is not the host's, except the checkout itself, which init binds back.
GUEST_OWN_FOLDERS = (Path("/tmp"), Path("/run"))


class RigUnavailable(RuntimeError):
    """The guest booted but lacks a prerequisite (its console says which): a skip."""


def guest_python() -> str:
    """The interpreter the guest runs trimouse with: the one running the tests, or
    ``TRIMOUSE_HIL_PYTHON``. Not resolved: a venv's ``bin/python`` link finds its venv."""
    return os.environ.get("TRIMOUSE_HIL_PYTHON") or sys.executable


def _hidden_in_guest(path: Path) -> bool:
    path = Path(os.path.abspath(path))
    if path.is_relative_to(REPO):
        return False
    return any(path.is_relative_to(folder) for folder in GUEST_OWN_FOLDERS)


def unreachable_interpreter(python: str) -> str | None:
    """Why the guest cannot run ``python`` with this checkout (None when it can): the
    interpreter, its target, its prefixes must lie where the guest sees the host."""
    if not os.path.isabs(python) or any(c.isspace() for c in python):
        return f"guest interpreter {python!r}: needs an absolute path without spaces"
    folders = " or ".join(map(str, GUEST_OWN_FOLDERS))
    for path in (python, os.path.realpath(python)):
        if _hidden_in_guest(Path(path)):
            return (f"guest interpreter {python}: {path} is below {folders}, which the "
                    "guest replaces by its own tmpfs (set TRIMOUSE_HIL_PYTHON)")
    if not os.access(python, os.X_OK):
        return f"guest interpreter {python} is not an executable file"
    probe = "import sys, numpy, trimouse; print(sys.prefix); print(sys.base_prefix)"
    try:
        proc = subprocess.run([python, "-c", probe], cwd=REPO, capture_output=True,
                              text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"guest interpreter {python} does not run: {err}"
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return f"guest interpreter {python} cannot import the project: {last}"
    for prefix in proc.stdout.splitlines():
        if _hidden_in_guest(Path(prefix)):
            return (f"guest interpreter {python}: its prefix {prefix} is below {folders}, "
                    "which the guest replaces by its own tmpfs (set TRIMOUSE_HIL_PYTHON)")
    return None


def missing_prerequisite(python: str | None = None) -> str | None:
    """Why the rig cannot run here (None when it can); ``python`` is the guest's
    interpreter (default :func:`guest_python`)."""
    why = unreachable_interpreter(python or guest_python())
    if why:
        return why
    if shutil.which("qemu-system-x86_64") is None:
        return "qemu-system-x86_64 not installed (run tests/hil/setup.sh)"
    for f in ("vmlinuz", "initrd.gz"):
        if not (CACHE / f).is_file():
            return f"kernel cache missing: {CACHE / f} (run tests/hil/setup.sh)"
    return None
