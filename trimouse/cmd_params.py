"""``trimouse params nominal --radius-mm R --cpi N --out P.toml``: the thesis's geometry;
``params show``, ``params settings``; ``params rounding LOG... --params P``: which way the
mice round, measured from drives (trimouse.calibration.rounding)."""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace

from trimouse import options
from trimouse.calibration.rounding import measure_rounding
from trimouse.estimator.config import describe_settings, setting_range
from trimouse.estimator.params import nominal, to_thesis_view
from trimouse.estimator.params_toml import load_params, params_to_toml, save_params
from trimouse.output import check_outputs
from trimouse.pipeline import log_frames

NAME = "params"
HELP = "write nominal parameters, or show a parameters file in both views"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="params_command", metavar="ACTION", required=True)
    nom = sub.add_parser("nominal", help="sensors 120 deg apart on one radius, x tangential")
    nom.add_argument("--radius-mm", type=options.number(1.0, 5000.0, "mm"), required=True,
                     metavar="MM", help="radius of the sensors' circle (1..5000 mm)")
    nom.add_argument("--cpi", type=options.number(2.54, 254000.0, "CPI"), required=True,
                     metavar="N", help="counts per inch (2.54..254000)")
    nom.add_argument("--no-flip-y", action="store_true", help="raw y grows away from the user")
    nom.add_argument("--name", type=options.one_line_text(), default="nominal",
                     help="the robot's name (one line)")
    nom.add_argument("--no-std", action="store_true",
                     help="write no *_std keys (the estimator then takes the values for a "
                          "calibration, known to its res_prior_std)")
    nom.add_argument("--out", metavar="P.toml", help="file to write (default: stdout)")
    show = sub.add_parser("show", help="print a parameters file in the general and thesis views")
    show.add_argument("file", metavar="P.toml")
    sub.add_parser("settings", help="the [estimator] settings with unit and default (Markdown)")
    rounding = sub.add_parser(
        "rounding",
        help="measure which way the mice round (reversal_dead_band_counts) from drives "
        "with turns and reversals",
    )
    rounding.add_argument("log", metavar="LOG", nargs="+",
                          help="reports CSV or native recording of a drive (pooled)")
    rounding.add_argument("--params", required=True, metavar="P.toml",
                          help="the robot's parameters (geometry, resolutions, floor)")
    rounding.add_argument("--out", metavar="P.toml",
                          help="write the parameters with the measured setting (nothing "
                          "when undecided)")


def settings_markdown() -> str:
    """The table of every ``[estimator]`` setting, as the README carries it."""
    rows = ["| key | default | unit | range | what it does |", "|---|---|---|---|---|"]
    for name, default, unit, doc in describe_settings():
        low, high = setting_range(name)
        rows.append(
            f"| `{name}` | {default!r} | {unit} | {low:g}..{high:g} | {' '.join(doc.split())} |"
        )
    return "\n".join(rows) + "\n"


def run(args: argparse.Namespace) -> int:
    if args.params_command == "nominal":
        check_outputs([("--out", args.out)])
        params = nominal(args.radius_mm, args.cpi, flip_y=not args.no_flip_y, name=args.name,
                         with_std=not args.no_std)
        comment = f"nominal: radius {args.radius_mm} mm, {args.cpi} CPI (trimouse params nominal)"
        if args.out:
            save_params(args.out, params, comment=comment)
        else:
            sys.stdout.write(params_to_toml(params, comment=comment))
        return 0
    if args.params_command == "settings":
        sys.stdout.write(settings_markdown())
        return 0
    if args.params_command == "rounding":
        return _run_rounding(args)
    params = load_params(args.file)
    view = to_thesis_view(params)
    print(
        f"{'sensor':>6} {'x_mm':>9} {'y_mm':>9} {'orient_deg':>10} {'Ra_mm':>8} "
        f"{'delta_deg':>9} {'rx_mm':>9} {'ry_mm':>9} {'axis_rem_deg':>12}"
    )
    for i, (s, t) in enumerate(zip(params.sensors, view.sensors, strict=True), start=1):
        print(
            f"{i:>6} {s.x_mm:9.3f} {s.y_mm:9.3f} {math.degrees(s.orientation_rad):10.4f} "
            f"{t.radius_mm:8.3f} {math.degrees(t.delta_rad):9.4f} {t.res_x_mm:9.6f} "
            f"{t.res_y_mm:9.6f} {math.degrees(view.axis_remainder_rad[i - 1]):12.6f}"
        )
    return 0


def _run_rounding(args: argparse.Namespace) -> int:
    check_outputs([("--out", args.out)], [("LOG", log) for log in args.log]
                  + [("--params", args.params)])
    params = load_params(args.params)
    measured = measure_rounding([log_frames(log, params) for log in args.log], params)
    print(measured.summary())
    assumed = params.estimator.reversal_dead_band_counts
    if measured.setting is not None and measured.setting != assumed:
        print(f"{args.params} assumes reversal_dead_band_counts = {assumed:g}: set it to "
              f"{measured.setting:g} under [estimator]", file=sys.stderr)
    if args.out is None:
        return 0
    if measured.setting is None:
        print(f"trimouse params rounding: undecided: {args.out} not written", file=sys.stderr)
        return 0
    estimator = replace(params.estimator, reversal_dead_band_counts=measured.setting)
    save_params(args.out, replace(params, estimator=estimator),
                comment=f"{args.params} with the {measured.summary()}")
    return 0
