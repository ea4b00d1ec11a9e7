"""Opening a file of mouse reports as a source, whichever format it holds.

A reports CSV and a native recording are told apart by their content, not their suffix.
"""

from __future__ import annotations

from pathlib import Path

from trimouse.devices.recording import RecordingSource, is_recording
from trimouse.devices.reports_csv import ReportsCsvSource
from trimouse.devices.source import ReportSource
from trimouse.estimator.errors import InputError


def open_reports(path: str | Path) -> ReportSource:
    """A reports CSV or a native recording as a source, told apart by content (not suffix)."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file")
    return RecordingSource(path) if is_recording(path) else ReportsCsvSource(path)
