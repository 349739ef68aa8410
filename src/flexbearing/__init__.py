"""flexbearing: model-based bearing load monitoring.

Sub-packages
------------
flexbearing.model
    Pure physics over arrays: bearing geometry, Hertz contact, rigid and flexible bearing model,
    FE study, compliance fit, strain observation model. No file I/O, no CLI, no Rerun.
flexbearing.estimator
    State estimators (UKF, MHE) fed by a measurement model from ``flexbearing.model``.
flexbearing.replay
    The outside world: configuration files, MCAP logs, simulator, replay loop, recordings, CLI.
"""

__version__ = "0.1.0"
