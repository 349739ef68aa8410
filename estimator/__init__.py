"""State estimators fed by a measurement model from :mod:`flexbearing.model`.

* :mod:`._ukf`: an unscented Kalman filter with batched measurement function, per-gauge masking,
  innovation gating and covariance safeguards; reproduces ``filterpy``'s UKF to round-off.
* :mod:`._bearing_ukf`: the bearing UKF (loads, cage phases, gauge errors from strain), compiled whole
  step; :func:`run_filterpy_reference` runs the same filter through filterpy.
* :mod:`._fast_h`: the compiled flexible bearing and strain model (numba kernels).
* :mod:`._mhe`: a moving-horizon estimator in CasADi (Gauss–Newton SQP with real-time iteration, or
  Ipopt) with a UKF/EKF-updated arrival cost.
* :mod:`._casadi_model`: the flexible bearing and strain model in CasADi (forward model, exact inverse by
  rootfinder); :mod:`._tangent`: its exact tangent at given loads (compiled).
* :mod:`._bearing_mhe`: the bearing MHE (loads and gauge offsets over a window; cage phases from the UKF).
"""

from ._bearing_mhe import BearingMHE, BearingMHEConfig, MHEChunkResult
from ._bearing_ukf import BearingUKF, BearingUKFConfig, BlockResult, StateLayout, run_filterpy_reference
from ._casadi_model import CasadiBearingModel
from ._mhe import MHE, MHEEstimate, MHERun, MHESettings, run_mhe
from ._ukf import UKF, FilterRun, UKFSettings, predict, run_filterpy, run_ukf, update

__all__ = ["BearingMHE", "BearingMHEConfig", "MHEChunkResult", "CasadiBearingModel", "BearingUKF", "BearingUKFConfig", "BlockResult", "StateLayout", "run_filterpy_reference", "MHE", "MHEEstimate", "MHERun", "MHESettings", "run_mhe", "UKF", "FilterRun", "UKFSettings",
           "predict", "run_filterpy", "run_ukf", "update"]
