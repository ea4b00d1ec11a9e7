"""Independent jobs (one log each, one simulated drive each) spread over the machine's
cores in processes, with a progress bar: several logs in one ``trimouse replay``, and
the benchmarks' drives. One job runs in this process, without a pool.

:func:`open_pool` gives the same ``map`` either on this machine's cores or on a Dask
cluster (``dask.distributed``, the optional ``dask`` extra) at a scheduler's address, so
a command's jobs take one code path wherever they run."""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from contextlib import contextmanager
from types import FrameType
from typing import Protocol, TypeVar

from tqdm import tqdm

from trimouse.estimator.atomic import interruptions_deferred
from trimouse.interruption import Terminated, exit_status

T = TypeVar("T")
R = TypeVar("R")


def available_cores() -> int:
    """The cores this process may run on (its affinity, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def map_in_processes(
    fn: Callable[[T], R],
    jobs: Sequence[T],
    *,
    workers: int | None = None,
    desc: str = "",
    unit: str = "job",
) -> list[R]:
    """``[fn(job) for job in jobs]``, in up to ``workers`` processes (default: the
    available cores), in the jobs' order. A progress bar on stderr counts the jobs done
    (tqdm; hidden when stderr is not a terminal). The first exception a job raises is
    raised here, the jobs not yet started cancelled."""
    n = len(jobs)
    workers = max(1, min(workers or available_cores(), n))
    with tqdm(total=n, desc=desc, unit=unit, disable=None, file=sys.stderr) as bar:
        if workers == 1:
            out = []
            for job in jobs:
                out.append(fn(job))
                bar.update()
            return out
        with ProcessPoolExecutor(workers, initializer=_worker_signals) as pool:
            futures: list = []
            pending: set = set()
            try:
                with interruptions_deferred():  # the workers start with them held
                    futures = [pool.submit(_Interruptible(fn), job) for job in jobs]
                pending = set(futures)
                while pending:
                    done, pending = wait(pending, return_when=FIRST_EXCEPTION)
                    bar.update(len(done))
                    for future in done:
                        if future.exception() is not None:
                            for other in pending:
                                other.cancel()
                            raise future.exception()  # type: ignore[misc]
            except KeyboardInterrupt:
                # the workers may not have had the signal (SIGTERM to this process
                # alone): each removes its temporaries and exits
                for other in futures:
                    other.cancel()
                for child in multiprocessing.active_children():
                    child.terminate()
                raise
            return [f.result() for f in futures]


_job_running = False
_worker_received: list[int] = []


def _worker_signals() -> None:
    """A worker's handlers, set before the signals held since its fork are let through
    (the parent's handler it inherited would print a traceback)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _worker_interrupted)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})


def _worker_interrupted(signum: int, frame: FrameType | None) -> None:
    """In a job: an exception, so its writers clean up; between jobs: exit at once."""
    if not _job_running:
        os._exit(128 + signum)
    _worker_received.append(signum)
    raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt


class _Interruptible:
    """A job in a worker process: interrupted, it cleans up and the worker exits with
    the signal's status (the pool's loop would otherwise report the exception as the
    job's result and take the next job)."""

    def __init__(self, fn: Callable) -> None:
        self.fn = fn

    def __call__(self, job: object) -> object:
        global _job_running
        _job_running = True
        try:
            return self.fn(job)
        except KeyboardInterrupt as err:
            os._exit(exit_status(err))
        except BaseException:
            if _worker_received:  # an interruption turned into another error
                os._exit(128 + _worker_received[0])
            raise
        finally:
            _job_running = False


class Pool(Protocol):
    """Where a command's jobs run: ``map`` is ``[fn(job) for job in jobs]`` in order."""

    def map(self, fn: Callable[[T], R], jobs: Sequence[T], *, desc: str = "",
            unit: str = "job") -> list[R]: ...  # fmt: skip


class LocalPool:
    """Up to ``workers`` processes on this machine (default: the available cores)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers

    def map(self, fn: Callable[[T], R], jobs: Sequence[T], *, desc: str = "",
            unit: str = "job") -> list[R]:  # fmt: skip
        return map_in_processes(fn, jobs, workers=self.workers, desc=desc, unit=unit)


class DaskPool:
    """The workers of a Dask cluster through a ``dask.distributed.Client``. ``fn`` and the
    jobs are pickled to the workers, so they need trimouse installed (the same version)
    and the logs at the same paths (a shared file system)."""

    def __init__(self, client: object) -> None:
        self.client = client

    def map(self, fn: Callable[[T], R], jobs: Sequence[T], *, desc: str = "",
            unit: str = "job") -> list[R]:  # fmt: skip
        from dask.distributed import as_completed

        if not jobs:
            return []
        # pure=False: a job is run even when an equal one ran before (the logs may change)
        futures = self.client.map(fn, list(jobs), pure=False)  # type: ignore[attr-defined]
        with tqdm(total=len(jobs), desc=desc, unit=unit, disable=None, file=sys.stderr) as bar:
            for future in as_completed(futures):
                if future.status == "error":
                    for other in futures:
                        if other is not future:
                            other.cancel()
                    future.result()  # raises the job's own exception
                bar.update()
        return self.client.gather(futures)  # type: ignore[attr-defined]


class SchedulerError(Exception):
    """The Dask scheduler cannot be used (dask missing, or no scheduler at the address)."""


@contextmanager
def open_pool(workers: int | None = None, scheduler: str | None = None) -> Iterator[Pool]:
    """A :class:`LocalPool` of ``workers``, or with ``scheduler`` (an address such as
    ``tcp://host:8786``) a :class:`DaskPool` on that cluster, closed on exit."""
    if scheduler is None:
        yield LocalPool(workers)
        return
    try:
        from dask.distributed import Client
    except ImportError:
        raise SchedulerError(
            "dask.distributed is not installed (pip install 'trimouse[dask]')"
        ) from None
    try:
        client = Client(scheduler, timeout=5)
    except (OSError, TimeoutError, ValueError) as err:
        raise SchedulerError(f"no Dask scheduler at {scheduler} ({err})") from None
    try:
        yield DaskPool(client)
    finally:
        client.close()
