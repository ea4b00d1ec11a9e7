"""``trimouse convert REC --out reports.csv``: a native recording to reports CSV.

The reports are rebuilt from the raw events exactly as the live reader made them (one per
SYN_REPORT); unplugs, replugs and drops are kept as comment lines. A recording cut off by a
kill (no footer) converts up to its last complete record, and says so.
"""

from __future__ import annotations

import argparse
import sys

from trimouse.devices.recording import RecordingSource, is_recording
from trimouse.devices.reports_csv import write_reports_csv
from trimouse.estimator.errors import InputError
from trimouse.output import check_outputs

NAME = "convert"
HELP = "convert a native recording to reports CSV (t,sensor,dx,dy)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="REC", help="native recording (MCAP)")
    parser.add_argument("--out", required=True, metavar="reports.csv")


def run(args: argparse.Namespace) -> int:
    check_outputs([("--out", args.out)], [("REC", args.recording)])
    if not is_recording(args.recording):
        raise InputError(args.recording, "not a trimouse recording (no MCAP magic)")
    source = RecordingSource(args.recording)
    rows = write_reports_csv(
        args.out, source, comment=f"converted from {args.recording} (trimouse recording)"
    )
    note = (
        " (recording has no footer: read up to its last complete record)"
        if source.truncated
        else ""
    )
    print(f"trimouse convert: {rows} reports -> {args.out}{note}", file=sys.stderr)
    return 0
