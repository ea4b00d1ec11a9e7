"""Taking the startup heap out of the garbage collector's reach before the mice are read.

CPython's full (oldest-generation) collection walks every tracked object, and it holds the
interpreter lock while it does: the modules, numba's compiled kernels and scipy make a heap
of ~110 000 objects by the time the estimator is warm, a walk of tens of ms on the
development machine (``benchmarks/live_pauses.py``) and far longer on a slow CPU (the QEMU
rig's emulated one runs the live loop about 100 times slower). The reader thread cannot read
for that long, and the kernel keeps only 128 events per mouse (evdev's per-client buffer for a
USB mouse: about 42 reports of one that moves both axes, 42 ms at 1 kHz): a collection in
motion overflows it (``SYN_DROPPED``) and its counts are lost. Frozen objects are never
walked again, so what a collection walks is only what the run itself allocates.
"""

from __future__ import annotations

import gc


def freeze_startup_heap() -> int:
    """Collect what start-up left as garbage, then freeze every object that is left
    (:func:`gc.freeze`); the number of frozen objects. Called once by the commands that read
    mice, after their imports and the estimator's warm-up, before the mice are opened."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
