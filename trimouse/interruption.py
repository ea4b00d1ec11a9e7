"""SIGTERM handled as SIGINT is: an exception where the process is, so every ``finally``
and every atomic writer's cleanup runs (temporaries removed, earlier outputs kept), and
the exit status a shell reports for the signal (130 for SIGINT, 143 for SIGTERM)."""

from __future__ import annotations

import signal
import threading
from types import FrameType

EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM

_received: list[int] = []  # the signals that interrupted this process


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived; a KeyboardInterrupt, so code that cleans up after Ctrl-C cleans up
    after it too."""


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    _received.append(signum)
    raise Terminated


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    _received.append(signum)
    raise KeyboardInterrupt


def raise_on_sigterm() -> None:
    """From now on SIGTERM raises :class:`Terminated` and SIGINT KeyboardInterrupt (in
    the main thread, the only one that may set a handler), and each is remembered."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_terminated)
        signal.signal(signal.SIGINT, _raise_interrupt)


def interrupted_status() -> int | None:
    """The exit status of the signal that interrupted this process, if one did: an
    interruption that some code turned into another exception (an import interrupted
    fails with ImportError) is still an interruption."""
    return 128 + _received[0] if _received else None


def exit_status(interruption: KeyboardInterrupt) -> int:
    return EXIT_SIGTERM if isinstance(interruption, Terminated) else EXIT_SIGINT
