r"""Least-squares calibration over any set of runs with known ground truth.

Formulation (variable projection, random run effects)
----------------------------------------------------
Unknowns: per sensor :math:`\theta_i = (\ln k_{x,i}, \ln k_{y,i}, \psi_i, x_i, y_i)`
(15; counts per mm as logs, so that relative resolution errors are the natural unit) and,
per run r and sensor i, a scale :math:`g_{r,i}` multiplying both of that sensor's
resolutions over that run (floor height and surface change a mouse's resolution on both
axes together, run by run: without it the run-to-run spread of the thesis's Table II
would be read as information and the standard deviations would be far too small).

Per frame f of a run the body twist is unknown. Given the parameters, it is eliminated by
weighted least squares on the frame's six counts through the estimator's exact count model
(:func:`estimator.kinematics.twist_jacobian`, imported): :math:`\hat\xi_f =
\arg\min \|W_f^{1/2}(z_f - H(\theta, g_r)\,\xi)\|^2` (variable projection). The residuals are

1. the per-frame count residuals :math:`W_f^{1/2}(z_f - H\hat\xi_f)`: three parity-like
   redundancies per frame, which carry the relative geometry (ratios of resolutions,
   relative orientations, positions relative to each other in rotations);
2. per run, the known truth minus the SE(2) path integrated from :math:`\hat\xi_f`:
   translation: along-track distance, cross-track offset (the direction) and the end
   heading (unchanged); rotation: the total angle and the reference point's translation
   summed over the run in the body frame, which must vanish (this *defines* the reference
   point as the point the robot rotated about; summed in the body frame rather than
   integrated in the field frame, because a resolution drifting with the floor height
   within the run would otherwise look like an off-centre rotation); pose: the end pose.
   Each is divided by the quadrature sum of the manifest's truth uncertainty and the
   count noise propagated along the path;
3. :math:`g_{r,i}/\sigma_g` (the run effects are random with spread :math:`\sigma_g`,
   estimated from the data by iterating), and a weak prior towards the starting
   parameters (0.5 in ln k, 20 deg, 100 mm) that only keeps directions the runs do not
   determine where they started; such directions are found and named (below).

Count weights: variance :math:`c_r\,\sigma^2`, :math:`\sigma^2` the estimator's count
noise (:mod:`estimator.noise`) with the settings of the starting parameters'
``[estimator]``: quantisation and the floor's texture over each sensor's travel
(:mod:`.weights`), with :math:`c_r` per run from the residuals (three degrees of freedom
per frame) and inflated by the lag-one autocorrelation of the residuals,
:math:`(1+\rho)/(1-\rho)`, since neighbouring frames share floor and timing errors.
Standard deviations: :math:`(J^\top J)^{-1}` at the optimum, times the residual
variance, marginalised over the run effects.

Gauge freedoms: from the mice alone the global scale, the common orientation and the
reference point are not observable (docs/model.md, "Observability"). Here the translation
runs' known distance fixes the scale, their known direction in the body frame the common
orientation, and the rotation run fixes the reference point (the point that stays still)
and, with the scale, the radii. The minimum run set that determines all twelve (fifteen)
parameters: translation runs along at least two non-parallel directions (each sensor then
sees two independent directions, giving both of its resolutions and its orientation) plus
one rotation about the reference point (or a pose run that turns with a known end position,
not a whole number of turns). Without a rotation the positions are undetermined; with one
direction of translation each sensor's (k_x, k_y, psi) are tied together.

Undetermined parameters (data information, run effects marginalised, below 1/10 of the
tolerances 0.3 %, 0.1 deg, 0.5 mm squared) are named, held at the start in a last solve,
and returned without std. Solver: MINPACK Levenberg-Marquardt for the linear loss.

Robust loss (``loss="soft_l1"``), against wild frames (random readings, a burst of a
sensor): estimating each run's noise scale from its own residuals inside the fit lets an
outlier merely lower its run's weight, and a median inside the residual function makes trf
diverge. So: (1) two linear passes give a start; (2) a robust pass at the current solution
fixes, per run, the noise scale :math:`c_r` from the MAD of the leverage-standardised count
residuals and the correlation from residuals clipped at 3, and per count an IRLS weight
(soft_l1's :math:`\rho'`), with which each frame's twist is solved; a sensor whose two
counts the other two sensors clearly contradict is isolated in that frame first (as the
estimator's parity gate does: soft_l1 alone cannot, the frame's problem is convex and can
trade a wild sensor for a wrong rotation spread over the good ones); (3) least_squares
(trf) with soft_l1, ``f_scale`` 1 on the residuals normalised by those fixed scales (the
run effects and the prior stay quadratic: a callable loss); (2)-(3) three times, the
scales and weights refreshed only between solves. Standard deviations at the optimum with
the robust weights (Huber's: :math:`(J^\top \mathrm{diag}(\psi') J)^{-1}\,
\sum\psi^2 / (m-n) / \overline{\psi'}`), so an outlier neither tightens nor inflates them.
Deterministic: no random numbers; forward differences with fixed steps.

The modules: :mod:`.data` (a run framed), :mod:`.unknowns` (the parameter vector),
:mod:`.residuals` (the residual vector and its Jacobian), :mod:`.weights` (count weights,
truth stds), :mod:`.robust` (soft_l1), :mod:`.uncertainty` (covariance, undetermined
directions), :mod:`.result` (the result and its warnings), :mod:`.solve` (the stages).
"""

from trimouse.calibration.lsq.data import DEFAULT_FRAME_S, RunData, frame_run
from trimouse.calibration.lsq.residuals import integrate_path
from trimouse.calibration.lsq.result import MINIMUM_RUN_SET, LsqResult, RunResidual
from trimouse.calibration.lsq.solve import calibrate_lsq
from trimouse.calibration.lsq.unknowns import N_MAIN, PARAM_NAMES, param_vector

__all__ = [
    "DEFAULT_FRAME_S",
    "MINIMUM_RUN_SET",
    "N_MAIN",
    "PARAM_NAMES",
    "LsqResult",
    "RunData",
    "RunResidual",
    "calibrate_lsq",
    "frame_run",
    "integrate_path",
    "param_vector",
]
