"""Estimator settings: the ``[estimator]`` table of the parameters TOML.

Every key is optional; each field's metadata gives its unit and what it does, and the
loader (:mod:`estimator.params_toml`) accepts exactly these keys, so a typo is an error.
Precedence: command-line flag > parameters file > the defaults below.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields


def _setting(default: object, unit: str, doc: str, bounds: tuple[float, float]) -> object:
    """A setting with its unit, what it does, and its physical range [low, high] (closed)."""
    return field(default=default, metadata={"unit": unit, "doc": doc, "range": bounds})


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the framer, the filter and the gate (see each field's ``doc``)."""

    frame_period_s: float = _setting(
        0.008,
        "s",
        "Length of one estimation frame. At least the slowest mouse's report interval "
        "(8 ms for 125 Hz mice, the xHCI default), so every frame holds a report of each "
        "moving mouse.",
        (1e-4, 1.0),
    )
    report_interval_s: float = _setting(
        0.0,
        "s",
        "Report interval of the mice when known (e.g. 0.001 for 1 kHz mice); 0 measures "
        "it per mouse online from the smallest typical gap between reports.",
        (0.0, 1.0),
    )
    # --- measurement noise (estimator.noise) -------------------------------------------
    quantisation_count_rms: float = _setting(
        0.33,
        "count",
        "Quantisation noise of one frame's count on a moving axis. A mouse reports the "
        "integer part of its accumulated motion, so a frame's count is the difference of "
        "two cumulative quantisation errors; the framer interpolates each frame edge "
        "between two reports' whole cumulative counts (each off by U(0,1)), variance "
        "1/18 on average: sqrt(2/18) = 0.33 (0.41 where mice report less often than "
        "frames). On an axis moving less than a count per frame the variance falls to "
        "about the expected count |z| (a count appears in a fraction |z| of the frames).",
        (0.0, 10.0),
    )
    quantisation_persistence_frames: float = _setting(
        20.0,
        "frames",
        "Most frames whose quantisation errors on one axis count as one error. An edge's "
        "error is the fractional part of the mouse's travel there, and from one frame to "
        "the next that part moves by the fractional part of the frame's count and by "
        "what scatters it (the floor's texture, the report times' jitter); the frames it "
        "takes to move through a whole count err alike, so the EKF multiplies each "
        "edge's quantisation variance by their number, at most this many (the filter "
        "would otherwise average one error over many frames and learn it as a "
        "calibration). 1 takes every frame's error as independent.",
        (1.0, 1000.0),
    )
    reversal_dead_band_counts: float = _setting(
        1.0,
        "count",
        "Travel an axis comes back through after its motion reverses before it counts the "
        "other way, beyond a mouse that rounds down: 1 for a mouse that reports its "
        "travel's integer part toward zero (a signed accumulator read by truncation, as "
        "C's integer division does; the simulated mice), 0 for one that rounds down. The "
        "count's error is the remainder the mouse keeps, uniform over a count: the EKF "
        "carries its mean, which moves with the axis's travel through this band (from "
        "+1/2 to -1/2 of a count for 1) and stays at its edge otherwise.",
        (0.0, 1.0),
    )
    reversal_count_rms: float = _setting(
        0.0,
        "count",
        "Uncertainty of that shift, for mice whose rounding is not known: added to the "
        "count residual's variance of an axis whose predicted count rate changed sign. "
        "Unknown rounding: reversal_dead_band_counts 0.5 and this 0.5 (the shift is 0 or "
        "a count).",
        (0.0, 10.0),
    )
    distance_noise_mm_per_sqrt_m: float = _setting(
        0.5,
        "mm/sqrt(m)",
        "White noise of the floor's texture: each sensor axis's reading wanders like a "
        "random walk in the distance that sensor travels, this many mm rms per square root "
        "of a metre (on both of its axes: the radial axis of a spinning sensor still "
        "reads the floor it passes over). A floor property, set by calibrating on the "
        "floor; 0.5 is the simulated flat floor (5 on carpet).",
        (0.0, 100.0),
    )
    report_jitter_s: float = _setting(
        0.0001,
        "s",
        "Timing error of one mouse report: how far the instant its motion was read lies "
        "from its timestamp (the firmware reads the sensor some way before the USB poll; "
        "the kernel stamps the poll). It moves count rate x error across each frame edge: "
        "a noise whose rms is proportional to the speed, jitter / T * |z| per edge, that "
        "does not add up over frames.",
        (0.0, 0.1),
    )
    scale_ripple_rms: float = _setting(
        0.002,
        "1",
        "Floor-height ripple of each sensor's resolution: the counts per mm change with "
        "the height of the floor under the sensor, a slow relative change of both its axes "
        "together, tracked as one state per sensor (a Gauss-Markov process in the "
        "sensor's own travelled distance, this stationary rms) through the parity "
        "relations. A floor property: 0.002 is the simulated flat floor (0.2 % over "
        "0.5 m; carpet 0.03); 0 turns the ripple states off.",
        (0.0, 0.5),
    )
    scale_ripple_length_mm: float = _setting(
        500.0,
        "mm",
        "Correlation length of the floor-height ripple, in each sensor's own travelled "
        "distance.",
        (1.0, 1e6),
    )
    poll_interpolation_gain: float = _setting(
        0.091,
        "1",
        "Error of the framer's interpolation inside a mouse's poll window when the motion "
        "changes: each report's counts are spread evenly over its window, but under an "
        "acceleration the count grows quadratically there, so a frame edge at fraction w "
        "of a window of length T_i is off by w(1 - w)/2 * (T_i / T)^2 * dz, dz the change "
        "of the frame's predicted counts from the previous frame: rms 1/sqrt(120) = 0.091 "
        "of that (w uniform). It matters for mice that poll as slowly as the frames "
        "(125 Hz mice, 8 ms frames); per edge, it does not add up over frames.",
        (0.0, 1.0),
    )
    # --- process model (estimator.ekf.motion_prior) -------------------------------------
    max_accel_mm_s2: float = _setting(
        5000.0,
        "mm/s^2",
        "Largest linear acceleration of the robot (RoboCup-class robots reach several "
        "m/s^2). The body velocity's process noise is this limit over one frame, "
        "(max_accel_mm_s2 * T)^2 per frame: the prior never holds the estimate back from "
        "a real manoeuvre, so the six counts decide each frame's motion; it serves the "
        "gate's isolation and coasting.",
        (1.0, 1e6),
    )
    max_angular_accel_rad_s2: float = _setting(
        40.0,
        "rad/s^2",
        "Largest angular acceleration of the robot: omega's process noise, as "
        "max_accel_mm_s2.",
        (0.01, 1e5),
    )
    max_sensor_speed_mm_s: float = _setting(
        10000.0,
        "mm/s",
        "Largest speed of a sensor over the floor that counts can mean: a sensor whose "
        "counts in a frame, times its resolutions, move it farther than this over the "
        "frame's interval read what no robot carrying it can do (an ADNS-3080 tracks up to "
        "about 1 m/s and reads at random beyond, a fault the gate judges; a corrupt file "
        "or a glitching link gives thousands of m/s). It is left out of that frame as an "
        "unplugged sensor is, the frame is coasted when fewer than two sensors are left, "
        "and both are counted and reported (gate decision implausible). It bounds the turn "
        "rate too: spinning on the spot, max_sensor_speed_mm_s / Ra (167 rad/s at Ra = "
        "60 mm).",
        (1.0, 1e6),
    )
    res_walk_per_sqrt_m: float = _setting(
        1.0e-5,
        "1/sqrt(m)",
        "Random walk of each log resolution state (relative change of counts per mm) per "
        "square root of metre driven; projected onto the observable subspace (the global "
        "scale never receives process noise).",
        (0.0, 1.0),
    )
    misalign_walk_rad_per_sqrt_m: float = _setting(
        1.0e-5,
        "rad/sqrt(m)",
        "Random walk of each misalignment state per square root of metre driven; "
        "projected so that the common orientation of the three sensors stays at its prior.",
        (0.0, 1.0),
    )
    calib_linearisation_s: float = _setting(
        0.1,
        "s",
        "Time constant of the smoothed twist at which the calibration states' Jacobian is "
        "taken; 0 takes the frame's prior twist. A frame's twist carries its counts' "
        "quantisation noise, and the next frame's counts share that noise; taken as the "
        "linearisation point it gives a calibration direction the motion does not excite "
        "(in a straight run, the sensors' scales that read as a turn) information that is "
        "only noise, so that with a loose prior (self-calibration from nominal parameters) "
        "it drifts. The twist is smoothed with its trend (Holt's linear smoothing), so that "
        "the point does not lag a steady acceleration. Chosen on umbmark-flat-nominal "
        "(benchmarks/accuracy.py --set), held on the other families.",
        (0.0, 10.0),
    )
    res_prior_std: float = _setting(
        1.0e-4,
        "1",
        "Prior standard deviation of each log resolution state (relative, 1e-4 = 0.01 %): "
        "the uncertainty of the given (offline-calibrated) parameters. Small on purpose: "
        "a path that does not excite a sensor axis (UMBmark's runs along one body axis) "
        "leaves its state to the prior and the held global scale, and a loose prior lets "
        "it absorb the others' errors (a ratio error between sensors reads as a turn: UMBmark's "
        "E_max doubles at 0.05 %); larger changes are met as steps (below).",
        (0.0, 1.0),
    )
    misalign_prior_std_rad: float = _setting(
        1.0e-4, "rad", "Prior standard deviation of each sensor's misalignment state."
    , (0.0, 1.0))
    twist_prior_std_mm_s: float = _setting(
        5.0, "mm/s", "Prior standard deviation of v_x and v_y at the start (robot at rest)."
    , (0.0, 1e5))
    omega_prior_std_rad_s: float = _setting(
        0.02, "rad/s", "Prior standard deviation of omega at the start."
    , (0.0, 1e3))
    # --- calibration steps (a floor change, a knocked sensor) ------------------------------
    calib_step_window_s: float = _setting(
        0.5,
        "s",
        "Window of the step detector: over it, each sensor's counts are regressed on the "
        "counts predicted for it from the other two sensors (a direct least-squares "
        "similarity: scale and rotation), in five chunks; a step is read when one sensor "
        "explains the whole deviation, consistently over the window.",
        (0.01, 600.0),
    )
    calib_step_max_rel: float = _setting(
        0.3,
        "1",
        "Largest relative resolution change (and misalignment, in rad) read as a "
        "calibration step; beyond it (a lift-off reads as -100 %) the isolation stands.",
        (0.0, 1.0),
    )
    calib_step_scatter: float = _setting(
        0.03,
        "1",
        "Largest scatter (motion-weighted rms) of the per-chunk similarity estimates about "
        "the window's for a step to be declared (random readings scatter).",
        (0.0, 1.0),
    )
    calib_step_res_std: float = _setting(
        0.01,
        "1",
        "Standard deviation of the stepped sensor's log resolution states after a "
        "declared step re-initialises them at the direct estimate (their correlations "
        "reset): what lets the filter refine it in seconds.",
        (0.0, 1.0),
    )
    calib_step_misalign_std_rad: float = _setting(
        0.005, "rad", "As calib_step_res_std, for the stepped sensor's misalignment."
    , (0.0, 1.0))
    # --- the gate (estimator.gate) ------------------------------------------------------
    gate_false_alarm_prob: float = _setting(
        1.0e-3,
        "1/frame",
        "False-alarm probability per fault-free frame of the parity test: its threshold is "
        "the chi-squared quantile with 3 degrees of freedom (2 sensors present: 1).",
        (1e-12, 0.5),
    )
    gate_isolation_prob: float = _setting(
        1.0e-3,
        "1/frame",
        "Isolation: probability with which the four counts of the good sensors fail their "
        "test (innovation with the motion prior, chi-squared, 4 degrees of freedom); the "
        "best leave-one-out hypothesis must also beat the second by 2 ln(1/p). Without a "
        "prior (lsq) the 1-relation parity test at this probability decides.",
        (1e-12, 0.5),
    )
    distance_gate_mm: float = _setting(
        0.5,
        "mm",
        "The thesis's distance rule (--gate distance, the thesis method's default gate): the "
        "largest change of a distance between two sensors over one frame that passes. The "
        "thesis chose 0.5 mm; per frame, so what it means depends on frame_period_s.",
        (1e-6, 1e3),
    )
    gate_memory_frames: float = _setting(
        4.0,
        "frames",
        "Time constant of the filtered leave-one-out parity ratios (PX4-style): ties of the "
        "parity-only isolation and the calibration-step detector; detection itself is "
        "never delayed.",
        (1.0, 1e4),
    )
    # --- standing still -----------------------------------------------------------------
    standstill_frames: int = _setting(
        8,
        "frames",
        "All-zero frames in a row after which, when the twist estimate predicts less than "
        "standstill_counts per sensor axis, the robot is taken as standing: twist held at "
        "zero, pose and covariance unchanged, each further zero frame nearly free.",
        (1, 100000),
    )
    standstill_counts: float = _setting(
        0.05,
        "count",
        "Largest predicted count per axis and frame for the standstill fast path.",
        (0.0, 100.0),
    )
    pd_check_every_frames: int = _setting(
        10,
        "frames",
        "Cholesky positive-definiteness check of P every this many updates (NaN and "
        "diagonal checks run every update).",
        (1, 100000),
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            reason = setting_error(f.name, getattr(self, f.name))
            if reason is not None:
                raise ValueError(f"{f.name}: {reason}")
        if self.report_interval_s > MAX_REPORT_INTERVAL_FRAMES * self.frame_period_s:
            raise ValueError(
                f"report_interval_s = {self.report_interval_s!r} is more than "
                f"{MAX_REPORT_INTERVAL_FRAMES} frames of frame_period_s = "
                f"{self.frame_period_s!r} (the framer holds a silent mouse's frames open "
                "for 1.5 report intervals)"
            )


# A report interval longer than this many frames keeps too many frames open at once
# (the framer holds 4096); real mice report at least once a frame or two.
MAX_REPORT_INTERVAL_FRAMES = 1000


def setting_range(name: str) -> tuple[float, float]:
    """The physical range [low, high] of setting ``name``."""
    return _FIELDS[name].metadata["range"]


def format_range(name: str) -> str:
    """The range of setting ``name`` as its messages and the README state it."""
    low, high = setting_range(name)
    unit = _FIELDS[name].metadata["unit"]
    return f"{low:g}..{high:g}" + ("" if unit in ("", "1") else f" {unit}")


def setting_error(name: str, value: object) -> str | None:
    """Why ``value`` is no value of setting ``name`` (None if it is): the type (an integer
    setting takes whole numbers only), finiteness and the physical range."""
    default = _FIELDS[name].default
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"expected a number, got {value!r}"
    if isinstance(default, int) and not isinstance(value, int):
        return f"expected a whole number, got {value!r}"
    low, high = setting_range(name)
    if not (low <= value <= high):  # NaN fails too
        return f"{value!r} is outside its range {format_range(name)}"
    return None


def describe_settings() -> list[tuple[str, object, str, str]]:
    """(name, default, unit, doc) of every setting, for the README and ``--help``."""
    return [
        (f.name, f.default, f.metadata.get("unit", ""), f.metadata.get("doc", ""))
        for f in fields(EstimatorConfig)
    ]


_FIELDS = {f.name: f for f in fields(EstimatorConfig)}
