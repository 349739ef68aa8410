"""State estimators fed by a measurement model from :mod:`flexbearing.model`.

* :mod:`._ukf`: an unscented Kalman filter with batched measurement function, per-gauge masking,
  innovation gating and covariance safeguards; reproduces ``filterpy``'s UKF to round-off (also with
  filterpy's ``residual_z`` / ``z_mean_fn`` hooks); non-finite values raise :class:`NonFiniteError` or are
  recovered and counted (``on_nonfinite``).
* :mod:`._bearing_ukf`: the bearing UKF (loads, cage phases, gauge errors from strain), compiled whole
  step; :func:`run_filterpy_reference` runs the same filter through filterpy.
* :mod:`._fast_h`: the compiled flexible bearing and strain model (numba kernels).
* :mod:`._mhe`: a moving-horizon estimator in CasADi (Gauss–Newton SQP with real-time iteration, or
  Ipopt) with a UKF/EKF-updated arrival cost.
* :mod:`._casadi_model`: the flexible bearing and strain model in CasADi (forward model, exact inverse by
  rootfinder); :mod:`._tangent`: its exact tangent at given loads (compiled).
* :mod:`._bearing_mhe`: the bearing MHE (loads and gauge offsets over a window; cage phases from the UKF).
* :mod:`._tracking`: :class:`BearingTracker` and :class:`MHETracker` run the bearing UKF / MHE over a
  log's blocks (acquisition, re-acquisition after a data gap, restart of a lost filter).
* :mod:`._calibration`: gauge (gain, place) and preload calibration from a run with known loads.

This ``__init__`` is the package's entry point: other packages, tests and docs import from
``flexbearing.estimator``, never from its private modules.
"""

from ._bearing_mhe import BearingMHE, BearingMHEConfig, MHEChunkResult
from ._bearing_ukf import BearingUKF, BearingUKFConfig, BlockResult, StateLayout, UKFCounters, run_filterpy_reference
from ._calibration import CalibrationData, CalibrationPrior, GaugeCalibration, fit_calibration
from ._casadi_model import CasadiBearingModel
from ._fast_h import FastStrainMeasurement
from ._mhe import MHE, MHEEstimate, MHERun, MHESettings, run_mhe, whitening
from ._tangent import tangent_batch
from ._tracking import BearingTracker, MHETracker, TrackedBlock, TrackerStats
from ._ukf import (
    NONFINITE_KINDS,
    UKF,
    FilterRun,
    NonFiniteError,
    UKFSettings,
    predict,
    run_filterpy,
    run_ukf,
    sigma_points,
    sigma_weights,
    update,
    weighted_mean,
    wrap_residual,
)

__all__ = [
    # generic UKF and MHE
    "UKF", "FilterRun", "UKFSettings", "predict", "run_filterpy", "run_ukf", "sigma_points", "sigma_weights",
    "update", "weighted_mean", "wrap_residual", "NonFiniteError", "NONFINITE_KINDS",
    "MHE", "MHEEstimate", "MHERun", "MHESettings", "run_mhe", "whitening",
    # the bearing estimators and their compiled models
    "BearingUKF", "BearingUKFConfig", "BlockResult", "StateLayout", "UKFCounters", "run_filterpy_reference",
    "BearingMHE", "BearingMHEConfig", "MHEChunkResult",
    "CasadiBearingModel", "FastStrainMeasurement", "tangent_batch",
    # trackers over a log's blocks: acquisition, re-acquisition after gaps, restarts
    "BearingTracker", "MHETracker", "TrackedBlock", "TrackerStats",
    # gauge and preload calibration
    "CalibrationData", "CalibrationPrior", "GaugeCalibration", "fit_calibration",
]
