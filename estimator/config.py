"""Estimator settings: the ``[estimator]`` table of the parameters TOML.

Every key is optional; each field's metadata gives its unit and what it does, and the
loader (:mod:`estimator.params_toml`) accepts exactly these keys, so a typo is an error.
Precedence: command-line flag > parameters file > the defaults below.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields


def _setting(default: object, unit: str, doc: str) -> object:
    return field(default=default, metadata={"unit": unit, "doc": doc})


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the framer, the filter and the gate (see each field's ``doc``)."""

    frame_period_s: float = _setting(
        0.008,
        "s",
        "Length of one estimation frame. At least the slowest mouse's report interval "
        "(8 ms for 125 Hz mice, the xHCI default), so every frame holds a report of each "
        "moving mouse.",
    )
    report_interval_s: float = _setting(
        0.0,
        "s",
        "Report interval of the mice when known (e.g. 0.001 for 1 kHz mice); 0 measures "
        "it per mouse online from the smallest typical gap between reports.",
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
    )
    distance_noise_count2_per_count: float = _setting(
        0.002,
        "count^2/count",
        "Variance added per count a sensor travels, on both its axes (surface texture, "
        "height): the part of the error proportional to the distance covered, so that "
        "summed over frames it grows like a random walk in distance. The simulated flat "
        "floor's white part is 0.0039 at 400 CPI, part of which scale_noise_rms already "
        "covers at speed: 0.002 puts the parity gate's false alarms on 40 fault-free "
        "simulated UMBmark runs at 0.56x the given probability.",
    )
    report_jitter_s: float = _setting(
        0.0001,
        "s",
        "Timing error of one mouse report: how far the instant its motion was read lies "
        "from its timestamp (the firmware reads the sensor some way before the USB poll; "
        "the kernel stamps the poll). It moves count rate x error across each frame edge: "
        "a noise whose rms is proportional to the speed, jitter / T * |z| per edge, that "
        "does not add up over frames.",
    )
    scale_noise_rms: float = _setting(
        0.018,
        "1",
        "Relative error of a frame's counts that adds up over frames: the slow ripple of "
        "the resolution with the floor's height under each sensor (the simulated flat "
        "floor's 0.2 % over 0.5 m). Process noise on the count residual, (s * |z|)^2 per "
        "frame; it keeps the pose covariance honest (without it the simulated UMBmark "
        "pose NEES is 12, 3 expected).",
    )
    asynchrony_gain: float = _setting(
        0.3,
        "1",
        "Asynchrony of separate USB mice: a frame's counts of one mouse stand for a window "
        "shifted by up to its report interval T_i relative to the others, so when the "
        "motion changes the count error is about gain * (T_i / T) * |dz| with dz the "
        "change of the predicted counts since the previous frame (1/sqrt(12) = 0.29 for a "
        "shift uniform over one interval).",
    )
    # --- process model (estimator.ekf) --------------------------------------------------
    accel_psd_mm2_s3: float = _setting(
        2.0e3,
        "mm^2/s^3",
        "White-noise acceleration of the body velocity (v_x, v_y): its power spectral "
        "density; the velocity's variance grows by this times dt per frame.",
    )
    angular_accel_psd_rad2_s3: float = _setting(
        0.1,
        "rad^2/s^3",
        "White-noise angular acceleration of omega: spectral density, as accel_psd_mm2_s3.",
    )
    res_walk_per_sqrt_m: float = _setting(
        1.0e-5,
        "1/sqrt(m)",
        "Random walk of each log resolution state (relative change of counts per mm) per "
        "square root of metre driven; projected onto the observable subspace (the global "
        "scale never receives process noise).",
    )
    misalign_walk_rad_per_sqrt_m: float = _setting(
        1.0e-5,
        "rad/sqrt(m)",
        "Random walk of each misalignment state per square root of metre driven; "
        "projected so that the common orientation of the three sensors stays at its prior.",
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
    )
    misalign_prior_std_rad: float = _setting(
        1.0e-4, "rad", "Prior standard deviation of each sensor's misalignment state."
    )
    twist_prior_std_mm_s: float = _setting(
        5.0, "mm/s", "Prior standard deviation of v_x and v_y at the start (robot at rest)."
    )
    omega_prior_std_rad_s: float = _setting(
        0.02, "rad/s", "Prior standard deviation of omega at the start."
    )
    # --- calibration steps (a floor change, a knocked sensor) ------------------------------
    calib_step_window_s: float = _setting(
        0.5,
        "s",
        "Window of the step detector: over it, each sensor's counts are regressed on the "
        "counts predicted for it from the other two sensors (a direct least-squares "
        "similarity: scale and rotation), in five chunks; a step is read when one sensor "
        "explains the whole deviation, consistently over the window.",
    )
    calib_step_max_rel: float = _setting(
        0.3,
        "1",
        "Largest relative resolution change (and misalignment, in rad) read as a "
        "calibration step; beyond it (a lift-off reads as -100 %) the isolation stands.",
    )
    calib_step_scatter: float = _setting(
        0.03,
        "1",
        "Largest scatter (motion-weighted rms) of the per-chunk similarity estimates about "
        "the window's for a step to be declared (random readings scatter).",
    )
    calib_step_res_std: float = _setting(
        0.01,
        "1",
        "Standard deviation of the stepped sensor's log resolution states after a "
        "declared step re-initialises them at the direct estimate (their correlations "
        "reset): what lets the filter refine it in seconds.",
    )
    calib_step_misalign_std_rad: float = _setting(
        0.005, "rad", "As calib_step_res_std, for the stepped sensor's misalignment."
    )
    # --- the gate (estimator.gate) ------------------------------------------------------
    gate_false_alarm_prob: float = _setting(
        1.0e-3,
        "1/frame",
        "False-alarm probability per fault-free frame of the parity test: its threshold is "
        "the chi-squared quantile with 3 degrees of freedom (2 sensors present: 1).",
    )
    gate_isolation_prob: float = _setting(
        1.0e-3,
        "1/frame",
        "Isolation: probability with which the four counts of the good sensors fail their "
        "test (innovation with the motion prior, chi-squared, 4 degrees of freedom); the "
        "best leave-one-out hypothesis must also beat the second by 2 ln(1/p). Without a "
        "prior (lsq) the 1-relation parity test at this probability decides.",
    )
    gate_memory_frames: float = _setting(
        4.0,
        "frames",
        "Time constant of the filtered leave-one-out parity ratios (PX4-style): ties of the "
        "parity-only isolation and the calibration-step detector; detection itself is "
        "never delayed.",
    )
    # --- standing still -----------------------------------------------------------------
    standstill_frames: int = _setting(
        8,
        "frames",
        "All-zero frames in a row after which, when the twist estimate predicts less than "
        "standstill_counts per sensor axis, the robot is taken as standing: twist held at "
        "zero, pose and covariance unchanged, each further zero frame nearly free.",
    )
    standstill_counts: float = _setting(
        0.05,
        "count",
        "Largest predicted count per axis and frame for the standstill fast path.",
    )
    pd_check_every_frames: int = _setting(
        10,
        "frames",
        "Cholesky positive-definiteness check of P every this many updates (NaN and "
        "diagonal checks run every update).",
    )

    def __post_init__(self) -> None:
        for name in ("gate_false_alarm_prob", "gate_isolation_prob"):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {value}")
        if self.frame_period_s <= 0.0:
            raise ValueError(f"frame_period_s must be positive, got {self.frame_period_s}")
        if self.pd_check_every_frames < 1:
            raise ValueError("pd_check_every_frames must be at least 1")


def describe_settings() -> list[tuple[str, object, str, str]]:
    """(name, default, unit, doc) of every setting, for the README and ``--help``."""
    return [
        (f.name, f.default, f.metadata.get("unit", ""), f.metadata.get("doc", ""))
        for f in fields(EstimatorConfig)
    ]
