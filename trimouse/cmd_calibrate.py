"""``trimouse calibrate MANIFEST --out P.toml``: the twelve parameters from calibration runs.

``--method lsq`` (default): the least-squares calibrator (:mod:`calibration.lsq`), with
standard deviations and warnings for what the runs leave undetermined. ``--method
thesis``: the thesis's closed form, eqs. 1-10 (:mod:`calibration.closed_form`). Writes the
parameters TOML with ``*_std`` keys (atomically), prints a table like the thesis's Table II
(value +- %), and with ``--report DIR`` the residuals per run (PNG and SVG) and a text report.
Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from trimouse import options
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.errors import InputError
from trimouse.estimator.params import RobotParams, to_thesis_view
from trimouse.estimator.params_toml import params_to_toml, parse_params, save_params
from trimouse.output import check_output_directory, check_outputs
from trimouse.plot_style import figure_paths, label_axes, pyplot, save_figure
from trimouse.progress import bar

if TYPE_CHECKING:
    from trimouse.calibration.manifest import Manifest

NAME = "calibrate"
HELP = "calibrate the sensors' geometry and resolutions from runs with known truth"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("manifest", metavar="MANIFEST", help="calibration manifest TOML")
    parser.add_argument("--out", required=True, metavar="P.toml", help="parameters to write")
    parser.add_argument("--method", choices=("lsq", "thesis"), default="lsq")
    parser.add_argument("--report", metavar="DIR", help="write residuals.png/.svg and report.txt")
    parser.add_argument("--loss", choices=("linear", "soft_l1"), default="linear",
                        help="robust loss of the least squares (soft_l1 against outliers)")
    low, high, _ = options.CALIBRATION_FRAME_S
    parser.add_argument("--frame-period-s", type=options.number(*options.CALIBRATION_FRAME_S),
                        default=None, metavar="S",
                        help=f"frame length for the calibration (default 0.1; {low:g}..{high:g} s)")


def _progress(msg: str) -> None:
    # through tqdm, so a progress bar on the terminal stays below the lines
    tqdm.write(f"trimouse calibrate: {msg}", file=sys.stderr)


def _pct(std: float | None, value: float) -> str:
    if std is None or not math.isfinite(std):
        return "  undetermined"
    return f"+- {100.0 * std / abs(value):6.3f} %" if value else f"+- {std:.3g}"


def table(params: RobotParams) -> str:
    """Table II of the thesis (Ra, delta, rx, ry with +-) plus the general view."""
    view = to_thesis_view(params)
    lines = ["Parameters (thesis view, Table II):"]
    for i, (s, t) in enumerate(zip(params.sensors, view.sensors, strict=True), 1):
        ra_std = None
        if s.x_mm_std is not None and s.y_mm_std is not None and t.radius_mm > 0:
            ra_std = math.hypot(s.x_mm * s.x_mm_std, s.y_mm * s.y_mm_std) / t.radius_mm
        lines.append(f"  Ra{i}   {t.radius_mm:9.3f} mm        {_pct(ra_std, t.radius_mm)}")
    for i, (s, t) in enumerate(zip(params.sensors, view.sensors, strict=True), 1):
        d_std = None
        if s.x_mm_std is not None and s.y_mm_std is not None and t.radius_mm > 0:
            d_std = math.hypot(s.y_mm * s.x_mm_std, s.x_mm * s.y_mm_std) / t.radius_mm**2
        std_txt = "  undetermined" if d_std is None else f"+- {math.degrees(d_std):.4f} deg"
        lines.append(
            f"  delta{i} {t.delta_rad:9.5f} rad ({math.degrees(t.delta_rad):+.3f} deg) {std_txt}"
        )
    for i, s in enumerate(params.sensors, 1):
        lines.append(f"  rx{i}   {s.res_x_mm:9.6f} mm/count  {_pct(s.res_x_mm_std, s.res_x_mm)}")
        lines.append(f"  ry{i}   {s.res_y_mm:9.6f} mm/count  {_pct(s.res_y_mm_std, s.res_y_mm)}")
    lines.append("General view (x, y mm; orientation deg; +- 1 sigma):")
    for i, s in enumerate(params.sensors, 1):
        def pm(v: float | None, scale: float = 1.0) -> str:
            return "undetermined" if v is None else f"{v * scale:.4f}"

        lines.append(
            f"  sensor {i}: x {s.x_mm:9.3f} +- {pm(s.x_mm_std)}  y {s.y_mm:9.3f} +- "
            f"{pm(s.y_mm_std)}  orientation {math.degrees(s.orientation_rad):9.4f} +- "
            f"{pm(s.orientation_rad_std, 180.0 / math.pi)}"
        )
    rem = [math.degrees(r) for r in view.axis_remainder_rad]
    lines.append(
        "  axis remainder beyond the thesis model (deg): " + ", ".join(f"{r:+.4f}" for r in rem)
    )
    return "\n".join(lines)


def _plot_residuals(result: object, path: Path) -> None:
    import numpy as np

    runs = result.runs  # type: ignore[attr-defined]
    names = [r.name for r in runs]
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(max(6, 0.45 * len(runs) + 2), 9))
    try:
        x = np.arange(len(runs))
        axes[0].bar(x, [r.count_rms for r in runs], color="tab:blue")
        label_axes(axes[0], "run", "count residual rms (counts)", categories_x=True)
        e = np.array([r.end_error for r in runs]).reshape(-1, 3)
        axes[1].bar(x - 0.2, e[:, 0], 0.4, label="x")
        axes[1].bar(x + 0.2, e[:, 1], 0.4, label="y")
        label_axes(axes[1], "run", "truth - integrated (mm)", categories_x=True)
        axes[1].legend()
        axes[2].bar(x, e[:, 2], color="tab:green")
        label_axes(axes[2], "run", "heading: truth - integrated (deg)", categories_x=True)
        for ax in axes:
            ax.set_xticks(x)
            ax.set_xticklabels(names, rotation=60, fontsize=7)
            ax.axhline(0.0, color="0.5", lw=0.8)
        fig.suptitle("calibration residuals per run")
        fig.tight_layout()
        save_figure(fig, path)
    finally:
        plt.close(fig)


def _calibrate(args: argparse.Namespace, manifest: Manifest) -> tuple[object, str]:
    """The chosen method's result (``params``, ``warnings``) and its summary line."""
    if args.method == "thesis":
        from trimouse.calibration.closed_form import calibrate_closed_form

        result = calibrate_closed_form(manifest)
        return result, "method: thesis closed form (eqs. 1-10); +- is the standard error over runs"
    from trimouse.calibration.lsq import calibrate_lsq

    with bar("calibrate: framing", total=len(manifest.runs), unit="run") as framing:
        lsq = calibrate_lsq(
            manifest, loss=args.loss, frame_period_s=args.frame_period_s,
            progress=_progress, run_framed=framing.update,
        )  # fmt: skip
    summary = (
        f"method: least squares ({lsq.message}); run-effect spread "
        f"{100 * lsq.sigma_g:.2f} %"
    )
    return lsq, summary


def _write_report(
    report: Path, result: object, method: str, summary: str, text: str,
    warnings: tuple[str, ...],
) -> None:
    """``report.txt`` (the summary, the table, per run its residuals, the warnings) and,
    for the least squares, ``residuals.png``."""
    report.mkdir(parents=True, exist_ok=True)
    lines = [summary, "", text, ""]
    if method == "lsq":
        lines.append(f"{'run':<20} {'kind':<12} {'frames':>6} {'count_rms':>9} "
                     f"{'ex_mm':>8} {'ey_mm':>8} {'ephi_deg':>9}  run scale per sensor")
        for r in result.runs:  # type: ignore[attr-defined]
            lines.append(
                f"{r.name:<20} {r.kind:<12} {r.frames:>6} {r.count_rms:9.3f} "
                f"{r.end_error[0]:8.3f} {r.end_error[1]:8.3f} {r.end_error[2]:9.4f}  "
                + " ".join(f"{s:.4f}" for s in r.scale)
            )
        _plot_residuals(result, report / "residuals.png")
    lines += ["", *warnings]
    with atomic_write(report / "report.txt") as handle:
        handle.write("\n".join(lines) + "\n")


def run(args: argparse.Namespace) -> int:
    from trimouse.calibration.manifest import load_manifest

    manifest = load_manifest(args.manifest)
    outputs = [("--out", args.out)]
    if args.report:
        check_output_directory("--report", args.report)
        names = ("report.txt", *(p.name for p in figure_paths("residuals.png")))
        outputs += [("--report", Path(args.report) / n) for n in names]
    inputs = [("MANIFEST", args.manifest), ("the manifest's params", manifest.params_path)]
    inputs += [(f"run {run.name}", run.file) for run in manifest.runs]
    check_outputs(outputs, inputs)
    _progress(f"{len(manifest.runs)} runs from {manifest.path}; method {args.method}")
    result, summary = _calibrate(args, manifest)
    params: RobotParams = result.params  # type: ignore[attr-defined]
    warnings: tuple[str, ...] = result.warnings  # type: ignore[attr-defined]
    comment = f"calibrated by trimouse calibrate {Path(args.manifest).name}\n{summary}"
    if warnings:
        comment += "\n" + "\n".join(warnings)
    try:  # what is written must read back: a result outside the physical ranges is none
        parse_params(params_to_toml(params, comment=comment), args.out)
    except InputError as err:
        raise InputError(
            manifest.path, f"the calibrated parameters are not physical ({err.reason})",
            field=err.field,
        ) from None
    save_params(args.out, params, comment=comment)
    text = table(params)
    print(text)
    print(summary)
    for w in warnings:
        print(w, file=sys.stderr)
    if args.report:
        _write_report(Path(args.report), result, args.method, summary, text, warnings)
        _progress(f"report in {Path(args.report)}")
    _progress(f"wrote {args.out}")
    return 0
