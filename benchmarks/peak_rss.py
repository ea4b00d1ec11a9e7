"""Run a command and print its wall time and peak RSS, as JSON on stdout.

    python benchmarks/peak_rss.py CMD [ARG ...]

A fresh, small interpreter launches the command, so the command's peak RSS is its own:
Linux keeps a process's peak across exec, so a command forked straight from a large
process (a benchmark holding its data) would report that process's size instead.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time


def main() -> int:
    cmd = sys.argv[1:]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    out = {
        "wall_s": wall,
        "peak_rss_mb": usage.ru_maxrss / 1024.0,
        "rc": os.waitstatus_to_exitcode(status),
        "stderr": err[-2000:],
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
