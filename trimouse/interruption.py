"""SIGTERM handled as SIGINT is: an exception where the process is, so every ``finally``
and every atomic writer's cleanup runs (temporaries removed, earlier outputs kept), and
the exit status a shell reports for the signal (130 for SIGINT, 143 for SIGTERM)."""

from __future__ import annotations

import signal
import threading
from types import FrameType

EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived; a KeyboardInterrupt, so code that cleans up after Ctrl-C cleans up
    after it too."""


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated


def raise_on_sigterm() -> None:
    """From now on SIGTERM raises :class:`Terminated` (in the main thread, the only one
    that may set a handler)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_terminated)


def exit_status(interruption: KeyboardInterrupt) -> int:
    return EXIT_SIGTERM if isinstance(interruption, Terminated) else EXIT_SIGINT
