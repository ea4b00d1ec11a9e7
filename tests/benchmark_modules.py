"""The benchmarks' own modules for the tests, loaded by path: benchmarks/ on sys.path
would shadow packages (its ``common`` and ``families`` are plain names)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

_BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load_benchmark(file: str) -> ModuleType:
    """benchmarks/``file`` as a module of its own name ``_bench_<stem>``, loaded once."""
    name = f"_bench_{Path(file).stem}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, _BENCHMARKS / file)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module
