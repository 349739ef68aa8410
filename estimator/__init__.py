"""State estimators fed by a measurement model from :mod:`flexbearing.model`.

* :mod:`._ukf`: an unscented Kalman filter with batched measurement function, per-gauge masking,
  innovation gating and covariance safeguards; reproduces ``filterpy``'s UKF to round-off.
* :mod:`._mhe`: a moving-horizon estimator in CasADi (Gauss–Newton SQP with real-time iteration, or
  Ipopt) with a UKF/EKF-updated arrival cost.
"""

from ._mhe import MHE, MHEEstimate, MHERun, MHESettings, run_mhe
from ._ukf import UKF, FilterRun, UKFSettings, predict, run_filterpy, run_ukf, update

__all__ = ["MHE", "MHEEstimate", "MHERun", "MHESettings", "run_mhe", "UKF", "FilterRun", "UKFSettings",
           "predict", "run_filterpy", "run_ukf", "update"]
