"""Independent jobs (one log each, one simulated drive each) spread over the machine's
cores in processes, with a progress bar: several logs in one ``trimouse replay``, and
the benchmarks' drives. One job runs in this process, without a pool."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from typing import TypeVar

from tqdm import tqdm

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
        with ProcessPoolExecutor(workers) as pool:
            futures = [pool.submit(fn, job) for job in jobs]
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_EXCEPTION)
                bar.update(len(done))
                for future in done:
                    if future.exception() is not None:
                        for other in pending:
                            other.cancel()
                        raise future.exception()  # type: ignore[misc]
            return [f.result() for f in futures]
