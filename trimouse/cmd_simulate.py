"""``trimouse simulate SCENARIO --out DIR``: a simulated three-mouse run and its ground truth.

Writes, each atomically, into DIR:

- ``reports.csv``: the mice's reports (docs/formats.md section 1; unplug events as comments),
- ``truth.tum``: the true trajectory (TUM, metres) on the reports' clock, by default at the
  estimator's frame times (``--truth-rate``), so that evo matches every estimated pose to
  a true one of the same time,
- ``params.toml``: the true parameters the run was made with,
- ``params_nominal.toml``: the nominal parameters they were drawn from,
- ``simulation.json``: scenario, seed, per-sensor true travel and fault intervals (an
  extension: lets gate tuning score detections).

``SCENARIO`` ``calibration`` writes a whole calibration set instead
(:func:`calibration.simulated.write_calibration_set`): runs, manifest, nominal and the
hidden true parameters.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

from trimouse import options
from trimouse.devices.simulator import (
    SURFACES,
    FaultConfig,
    Interval,
    ResolutionStep,
    SimConfig,
    SimulationResult,
    scenario_names,
    simulate,
)
from trimouse.estimator.errors import InputError
from trimouse.output import check_output_directory, check_outputs

NAME = "simulate"
HELP = "simulate a three-mouse robot run: reports.csv, truth.tum, params.toml"
CALIBRATION = "calibration"
SPEED_MM_S = (1.0, 5000.0, "mm/s")
TURN_DEG_S = (1.0, 3600.0, "deg/s")
FAULT_RATE_HZ = (0.0, 100.0, "Hz")  # per sensor: a burst every 10 ms at most


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", metavar="SCENARIO",
                        choices=[*scenario_names(), CALIBRATION],
                        help=f"one of: {', '.join([*scenario_names(), CALIBRATION])}")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    world = parser.add_argument_group("world")
    world.add_argument("--surface", choices=list(SURFACES), default="flat",
                       help="floor model (default: flat)")
    world.add_argument("--seed", type=options.integer(*options.SEED), default=0, metavar="N",
                       help="run seed (default 0)")
    world.add_argument("--robot-seed", type=options.integer(*options.SEED), default=None,
                       metavar="N",
                       help="seed of the true robot (default: the run seed); keep it fixed "
                            "to drive the same robot in several runs")
    world.add_argument("--params", type=options.existing_file, metavar="P.toml", default=None,
                       help="nominal parameters (default: the thesis's, 60 mm, 400 CPI)")
    world.add_argument("--speed-mm-s", type=options.number(*SPEED_MM_S), default=None,
                       metavar="MM/S", help="cruise speed (default 400; 1..5000)")
    world.add_argument("--turn-deg-s", type=options.number(*TURN_DEG_S), default=None,
                       metavar="DEG/S", help="turn rate (default 90; 1..3600)")
    world.add_argument("--truth-rate", type=options.number(0.01, 10000.0, "Hz"), default=None,
                       metavar="HZ",
                       help="rate of truth.tum (default: one pose per estimator frame, "
                            "1 / frame_period_s of the nominal parameters)")
    mice = parser.add_argument_group("mice")
    rates = mice.add_mutually_exclusive_group()
    rates.add_argument("--rate", type=options.number(*options.RATE_HZ), default=None,
                       metavar="HZ", help="poll rate of all mice (default 1000; 1..20000)")
    rates.add_argument("--rates", type=options.numbers(*options.RATE_HZ, count=3), default=None,
                       metavar="HZ,HZ,HZ", help="poll rate per mouse, e.g. 125,500,1000")
    mice.add_argument("--jitter-us", type=options.number(0.0, 10000.0, "us"), default=None,
                      metavar="US", help="poll jitter, 1 sigma (default 50; 0..10000)")
    mice.add_argument("--latency-us", type=options.number(0.0, 1e6, "us"), default=None,
                      metavar="US", help="USB latency added to report times (default 0)")
    mice.add_argument("--count-limit", type=options.integer(1, 32767), default=None,
                      metavar="N", help="saturation per report (32767 16-bit, 127 8-bit HID)")
    mice.add_argument("--round-down", action="store_true",
                      help="the mice report their travel's integer part rounded down "
                      "(default: toward zero, so that a reversal comes back through a "
                      "dead band of one count)")
    faults = parser.add_argument_group("faults")
    faults.add_argument("--faults", type=options.number(*FAULT_RATE_HZ), default=0.0,
                        metavar="HZ",
                        help="rate of random-reading bursts per sensor (default 0)")
    faults.add_argument("--fault-duration-s", type=options.number(0.001, 10.0, "s"),
                        default=0.05, metavar="S",
                        help="mean duration of a burst (default 0.05)")
    faults.add_argument("--fault-sensors", type=options.sensors, default="1,2,3",
                        metavar="LIST",
                        help="sensors hit by random bursts and lift-offs (default 1,2,3)")
    faults.add_argument("--liftoffs", type=options.number(*FAULT_RATE_HZ), default=0.0,
                        metavar="HZ",
                        help="rate of random lift-offs per sensor (default 0)")
    faults.add_argument("--burst", action="append", default=[], metavar="S:T0:T1",
                        type=options.sensor_interval,
                        help="random readings of sensor S over [T0, T1) s (repeatable)")
    faults.add_argument("--liftoff", action="append", default=[], metavar="S:T0:T1",
                        type=options.sensor_interval,
                        help="sensor S lifted (zero counts) over [T0, T1) s (repeatable)")
    faults.add_argument("--unplug", action="append", default=[], metavar="S:T0:T1",
                        type=options.sensor_interval,
                        help="sensor S unplugged over [T0, T1) s (repeatable)")
    faults.add_argument("--res-step", action="append", default=[], metavar="S:T:FRAC",
                        type=options.sensor_step,
                        help="sensor S's resolution times 1+FRAC from T s on (repeatable)")


def _bad(option: str, reason: str) -> InputError:
    return InputError(None, reason, field=option)


def _truth_rate(args: argparse.Namespace, config: SimConfig) -> float:
    """The truth's rate in Hz: ``--truth-rate`` or the frame rate, checked to be a whole
    number of the simulator's fine steps per truth pose (else the poses would fall off
    the frame times)."""
    rate = args.truth_rate
    if rate is None:
        rate = 1.0 / config.nominal.estimator.frame_period_s
    elif not (rate > 0.0 and math.isfinite(rate)):
        raise _bad("--truth-rate", f"must be positive, got {rate}")
    steps = 1.0 / (rate * config.fine_step_s)
    if steps < 1.0 - 1e-9 or abs(steps - round(steps)) > 1e-6 * steps:
        raise _bad("--truth-rate", f"1 / {rate:g} Hz is not a whole number of the simulator's "
                                   f"{config.fine_step_s * 1e3:g} ms steps")
    return rate


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """The :class:`SimConfig` the flags describe (flag > default)."""
    config = SimConfig.for_surface(args.surface, robot_seed=args.robot_seed)
    if args.params is not None:
        from trimouse.estimator.params_toml import load_params

        config = replace(config, nominal=load_params(args.params))
    # the ranges are checked as the arguments are parsed (trimouse.options)
    motion = config.motion
    for value, key in ((args.speed_mm_s, "speed_mm_s"), (args.turn_deg_s, "turn_rate_deg_s")):
        if value is not None:
            motion = replace(motion, **{key: value})
    config = replace(config, motion=motion, truth_rate_hz=_truth_rate(args, config))
    if args.rate is not None or args.rates is not None:
        config = config.with_rates([args.rate] * 3 if args.rate is not None else args.rates)
    if args.jitter_us is not None:
        config = config.with_mice(jitter_s=args.jitter_us * 1e-6)
    if args.latency_us is not None:
        config = config.with_mice(usb_latency_s=args.latency_us * 1e-6)
    if args.count_limit is not None:
        config = config.with_mice(count_limit=args.count_limit)
    if args.round_down:
        config = config.with_mice(rounds_down=True)
    faults = FaultConfig(
        burst_rate_hz=args.faults, burst_mean_s=args.fault_duration_s,
        liftoff_rate_hz=args.liftoffs, sensors=args.fault_sensors,
        bursts=tuple(Interval(*t) for t in args.burst),
        liftoffs=tuple(Interval(*t) for t in args.liftoff),
        unplugs=tuple(Interval(*t) for t in args.unplug),
        resolution_steps=tuple(ResolutionStep(*t) for t in args.res_step),
    )
    return replace(config, faults=faults)


def write_result(out_dir: Path, result: SimulationResult) -> None:
    """Write the run's files into ``out_dir`` (each whole or not at all)."""
    from trimouse.devices.reports_csv import write_reports_csv
    from trimouse.devices.tum import write_tum
    from trimouse.estimator.atomic import atomic_write
    from trimouse.estimator.params_toml import save_params

    header = (f"trimouse simulate {result.scenario.name} surface={result.config.surface.name} "
              f"seed={result.seed}")
    out_dir.mkdir(parents=True, exist_ok=True)
    write_reports_csv(out_dir / "reports.csv", result.reports, comment=header)
    write_tum(out_dir / "truth.tum", result.truth, comment=header)
    save_params(out_dir / "params.toml", result.true_params, comment=f"{header}: true parameters")
    save_params(out_dir / "params_nominal.toml", result.nominal_params,
                comment=f"{header}: nominal parameters")
    meta = {
        "scenario": result.scenario.name,
        "description": result.scenario.description,
        "surface": result.config.surface.name,
        "seed": result.seed,
        "duration_s": result.duration_s,
        "final_pose": {"x_mm": result.final_pose[0], "y_mm": result.final_pose[1],
                       "phi_deg": math.degrees(result.final_pose[2])},
        "sensors": [
            {
                "sensor": s.sensor,
                "rate_hz": 1.0 / s.report_interval_s,
                "true_travel_mm": s.true_travel_mm.tolist(),
                "measured_counts": s.measured_counts.tolist(),
                "reported_counts": s.reported_counts.tolist(),
                "lost_counts": s.lost_counts.tolist(),
            }
            for s in result.sensors
        ],
        "faults": [
            {"sensor": f.sensor, "t_start_s": f.t_start_s, "t_end_s": f.t_end_s,
             "kind": f.kind.value}
            for f in result.fault_intervals
        ],
    }
    with atomic_write(out_dir / "simulation.json") as handle:
        json.dump(meta, handle, indent=1)
        handle.write("\n")


RESULT_FILES = ("reports.csv", "truth.tum", "params.toml", "params_nominal.toml",
                "simulation.json")


def _check_files(args: argparse.Namespace) -> None:
    check_output_directory("--out", args.out)
    if args.scenario == CALIBRATION:
        from trimouse.calibration.simulated import MANIFEST_FILE, NOMINAL_FILE, TRUTH_FILE

        names: tuple[str, ...] = (MANIFEST_FILE, NOMINAL_FILE, TRUTH_FILE)
    else:
        names = RESULT_FILES
    check_outputs([("--out", Path(args.out) / n) for n in names], [("--params", args.params)])


def _write_calibration_set(out_dir: Path, config: SimConfig, seed: int) -> str:
    """A simulated calibration set of the surface and nominal parameters of ``config``;
    returns a one-line summary."""
    from trimouse.calibration.simulated import TRUTH_FILE, write_calibration_set

    surface = config.surface.name or "flat"
    result = write_calibration_set(out_dir, seed, surface, nominal_params=config.nominal)
    return (
        f"calibration set (seed {seed}, surface {surface}) -> {result.manifest}; "
        f"hidden truth in {result.out_dir / TRUTH_FILE}"
    )


def run(args: argparse.Namespace) -> int:
    _check_files(args)
    config = config_from_args(args)
    out_dir = Path(args.out)
    if args.scenario == CALIBRATION:
        print(_write_calibration_set(out_dir, config, args.seed))
        return 0
    result = simulate(args.scenario, config, args.seed)
    write_result(out_dir, result)
    n_reports = sum(1 for _ in result.reports)
    x, y, phi = result.final_pose
    print(f"{result.scenario.name}: {result.duration_s:.2f} s, {n_reports} reports, surface "
          f"{config.surface.name}, seed {args.seed}; final pose x={x:.1f} mm y={y:.1f} mm "
          f"phi={math.degrees(phi):.2f} deg; faults {len(result.fault_intervals)} -> {out_dir}")
    return 0
