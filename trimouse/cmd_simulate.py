"""``trimouse simulate SCENARIO --out DIR``: a simulated three-mouse run and its ground truth.

Writes, each atomically, into DIR:

- ``reports.csv``: the mice's reports (INTERFACES.md section 1; unplug events as comments),
- ``truth.tum``: the true trajectory (TUM, metres) on the reports' clock,
- ``params.toml``: the true parameters the run was made with,
- ``params_nominal.toml``: the nominal parameters they were drawn from,
- ``simulation.json``: scenario, seed, per-sensor true travel and fault intervals (an
  extension: lets gate tuning score detections).

``SCENARIO`` ``calibration`` is dispatched to ``calibration.simulate.simulate_calibration``
when that module exists (it writes a whole calibration set), see :func:`run`.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
from dataclasses import replace
from pathlib import Path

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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", metavar="SCENARIO",
                        choices=[*scenario_names(), CALIBRATION],
                        help=f"one of: {', '.join([*scenario_names(), CALIBRATION])}")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    world = parser.add_argument_group("world")
    world.add_argument("--surface", choices=list(SURFACES), default="flat",
                       help="floor model (default: flat)")
    world.add_argument("--seed", type=int, default=0, metavar="N", help="run seed (default 0)")
    world.add_argument("--robot-seed", type=int, default=None, metavar="N",
                       help="seed of the true robot (default: the run seed); keep it fixed "
                            "to drive the same robot in several runs")
    world.add_argument("--params", metavar="P.toml", default=None,
                       help="nominal parameters (default: the thesis's, 60 mm, 400 CPI)")
    world.add_argument("--speed-mm-s", type=float, default=None, metavar="MM/S",
                       help="cruise speed (default 400)")
    world.add_argument("--turn-deg-s", type=float, default=None, metavar="DEG/S",
                       help="turn rate (default 90)")
    mice = parser.add_argument_group("mice")
    mice.add_argument("--rate", type=float, default=None, metavar="HZ",
                      help="poll rate of all mice (default 1000)")
    mice.add_argument("--rates", default=None, metavar="HZ,HZ,HZ",
                      help="poll rate per mouse, e.g. 125,500,1000")
    mice.add_argument("--jitter-us", type=float, default=None, metavar="US",
                      help="poll jitter, 1 sigma (default 50)")
    mice.add_argument("--latency-us", type=float, default=None, metavar="US",
                      help="USB latency added to report times (default 0)")
    mice.add_argument("--count-limit", type=int, default=None, metavar="N",
                      help="saturation per report (32767 16-bit, 127 8-bit HID)")
    faults = parser.add_argument_group("faults")
    faults.add_argument("--faults", type=float, default=0.0, metavar="HZ",
                        help="rate of random-reading bursts per sensor (default 0)")
    faults.add_argument("--fault-duration-s", type=float, default=0.05, metavar="S",
                        help="mean duration of a burst (default 0.05)")
    faults.add_argument("--fault-sensors", default="1,2,3", metavar="LIST",
                        help="sensors hit by random bursts and lift-offs (default 1,2,3)")
    faults.add_argument("--liftoffs", type=float, default=0.0, metavar="HZ",
                        help="rate of random lift-offs per sensor (default 0)")
    faults.add_argument("--burst", action="append", default=[], metavar="S:T0:T1",
                        help="random readings of sensor S over [T0, T1) s (repeatable)")
    faults.add_argument("--liftoff", action="append", default=[], metavar="S:T0:T1",
                        help="sensor S lifted (zero counts) over [T0, T1) s (repeatable)")
    faults.add_argument("--unplug", action="append", default=[], metavar="S:T0:T1",
                        help="sensor S unplugged over [T0, T1) s (repeatable)")
    faults.add_argument("--res-step", action="append", default=[], metavar="S:T:FRAC",
                        help="sensor S's resolution times 1+FRAC from T s on (repeatable)")


def _bad(option: str, reason: str) -> InputError:
    return InputError(None, reason, field=option)


def _sensor(text: str, option: str) -> int:
    try:
        sid = int(text)
    except ValueError:
        raise _bad(option, f"sensor {text!r} is not 1, 2 or 3") from None
    if sid not in (1, 2, 3):
        raise _bad(option, f"sensor {sid} is not 1, 2 or 3")
    return sid


def _floats(text: str, option: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise _bad(option, f"{text!r} is not a list of numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise _bad(option, f"{text!r} has a non-finite number")
    return values


def _interval(text: str, option: str) -> Interval:
    parts = text.split(":")
    if len(parts) != 3:
        raise _bad(option, f"{text!r} is not S:T0:T1")
    t0, t1 = _floats(f"{parts[1]},{parts[2]}", option)
    if not 0.0 <= t0 < t1:
        raise _bad(option, f"{text!r} needs 0 <= T0 < T1")
    return Interval(_sensor(parts[0], option), t0, t1)


def _res_step(text: str, option: str) -> ResolutionStep:
    parts = text.split(":")
    if len(parts) != 3:
        raise _bad(option, f"{text!r} is not S:T:FRAC")
    t, frac = _floats(f"{parts[1]},{parts[2]}", option)
    if t < 0.0 or frac <= -1.0:
        raise _bad(option, f"{text!r} needs T >= 0 and FRAC > -1")
    return ResolutionStep(_sensor(parts[0], option), t, frac)


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """The :class:`SimConfig` the flags describe (flag > default)."""
    config = SimConfig.for_surface(args.surface, robot_seed=args.robot_seed)
    if args.params is not None:
        from trimouse.estimator.params_toml import load_params

        config = replace(config, nominal=load_params(args.params))
    motion = config.motion
    for value, key, option in ((args.speed_mm_s, "speed_mm_s", "--speed-mm-s"),
                               (args.turn_deg_s, "turn_rate_deg_s", "--turn-deg-s")):
        if value is not None:
            if not (value > 0.0 and math.isfinite(value)):
                raise _bad(option, f"must be positive, got {value}")
            motion = replace(motion, **{key: value})
    config = replace(config, motion=motion)
    if args.rate is not None and args.rates is not None:
        raise _bad("--rates", "give --rate or --rates, not both")
    if args.rate is not None or args.rates is not None:
        rates = [args.rate] * 3 if args.rate is not None else _floats(args.rates, "--rates")
        if len(rates) != 3 or min(rates) <= 0.0:
            raise _bad("--rates", "need three positive rates in Hz")
        config = config.with_rates(rates)
    if args.jitter_us is not None:
        if args.jitter_us < 0.0:
            raise _bad("--jitter-us", "must be >= 0")
        config = config.with_mice(jitter_s=args.jitter_us * 1e-6)
    if args.latency_us is not None:
        if args.latency_us < 0.0:
            raise _bad("--latency-us", "must be >= 0")
        config = config.with_mice(usb_latency_s=args.latency_us * 1e-6)
    if args.count_limit is not None:
        if args.count_limit < 1:
            raise _bad("--count-limit", "must be >= 1")
        config = config.with_mice(count_limit=args.count_limit)
    if args.faults < 0.0 or args.liftoffs < 0.0 or args.fault_duration_s <= 0.0:
        raise _bad("--faults", "rates must be >= 0 and the duration > 0")
    sensors = tuple(_sensor(s, "--fault-sensors") for s in args.fault_sensors.split(","))
    faults = FaultConfig(
        burst_rate_hz=args.faults, burst_mean_s=args.fault_duration_s,
        liftoff_rate_hz=args.liftoffs, sensors=sensors,
        bursts=tuple(_interval(t, "--burst") for t in args.burst),
        liftoffs=tuple(_interval(t, "--liftoff") for t in args.liftoff),
        unplugs=tuple(_interval(t, "--unplug") for t in args.unplug),
        resolution_steps=tuple(_res_step(t, "--res-step") for t in args.res_step),
    )
    return replace(config, faults=faults)


def write_result(out_dir: Path, result: SimulationResult) -> None:
    """Write the run's files into ``out_dir`` (each whole or not at all)."""
    from trimouse.devices.reports_csv import write_reports_csv
    from trimouse.devices.tum import write_tum
    from trimouse.estimator.params_toml import save_params
    from trimouse.output import atomic_write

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


def run(args: argparse.Namespace) -> int:
    _check_files(args)
    config = config_from_args(args)
    out_dir = Path(args.out)
    if args.scenario == CALIBRATION:
        # Hook for the calibration-set simulation (owned by calibration/).
        try:
            module = importlib.import_module("trimouse.calibration.simulate")
        except ModuleNotFoundError as err:
            if err.name not in ("calibration.simulate", "calibration"):
                raise
            raise _bad("SCENARIO", "'calibration' needs calibration.simulate, not built yet") \
                from None
        print(module.simulate_calibration(out_dir, config, args.seed))
        return 0
    result = simulate(args.scenario, config, args.seed)
    write_result(out_dir, result)
    n_reports = sum(1 for _ in result.reports)
    x, y, phi = result.final_pose
    print(f"{result.scenario.name}: {result.duration_s:.2f} s, {n_reports} reports, surface "
          f"{config.surface.name}, seed {args.seed}; final pose x={x:.1f} mm y={y:.1f} mm "
          f"phi={math.degrees(phi):.2f} deg; faults {len(result.fault_intervals)} -> {out_dir}")
    return 0
