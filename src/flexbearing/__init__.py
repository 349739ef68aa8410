"""flexbearing: model-based bearing load monitoring.

The estimation API (all names load lazily, PEP 562: ``import flexbearing`` imports neither numba nor CasADi)::

    import flexbearing as fb
    bearing = fb.load_bearing("my-bearing.toml")          # or fb.hbu3(), the built-in default
    cal = fb.calibrate(bearing, ["recordings/calibration.mcap"])
    est = fb.estimate("recordings/rig-case-1.mcap", bearing, calibration=cal, estimator="ukf")
    est.t, est.loads, est.covariance, est.summary, est.to_pandas()
    for block in fb.estimate_blocks("long.mcap", bearing, calibration=cal):   # bounded memory
        ...

Sub-packages
------------
flexbearing.model
    Pure physics over arrays: bearing geometry, Hertz contact, rigid and flexible bearing model,
    FE study, compliance fit, strain observation model. No file I/O, no CLI, no Rerun.
flexbearing.estimator
    State estimators (UKF, MHE) fed by a measurement model from ``flexbearing.model``.
flexbearing.replay
    The outside world: configuration files, MCAP logs, simulator, estimation pipeline, recordings, CLI.
"""

import importlib as _importlib
import os as _os

# The estimators' linear algebra is on small matrices (5 to 25 states, 8 gauges, banded windows): a
# multi-threaded BLAS only adds thread start-up and, on a loaded machine, contention (measured: the MHE's
# banded Cholesky of a 520 x 26 band took 46 ms with OpenBLAS threads beside another process, 0.3 ms with
# one). Unless the user chose otherwise, BLAS runs on one thread; this only takes effect when flexbearing is
# imported before NumPy (the command line always is).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
del _var

__version__ = "0.1.0"

#: Public name -> (public module, attribute).
_EXPORTS = {
    # bearings
    "Bearing": ("flexbearing.model", "Bearing"),
    "hbu3": ("flexbearing.model", "hbu3"),
    "InstrumentedBearing": ("flexbearing.model", "InstrumentedBearing"),
    "load_bearing": ("flexbearing.replay", "load_instrumented_bearing"),
    "import_log": ("flexbearing.replay", "import_log"),
    # calibration
    "calibrate": ("flexbearing.replay", "calibrate_bearing"),
    "GaugeCalibration": ("flexbearing.estimator", "GaugeCalibration"),
    "read_calibration": ("flexbearing.replay", "read_calibration"),
    "write_calibration": ("flexbearing.replay", "write_calibration"),
    # estimation
    "estimate": ("flexbearing.replay", "estimate"),
    "estimate_blocks": ("flexbearing.replay", "estimate_blocks"),
    "Estimate": ("flexbearing.replay", "Estimate"),
    "EstimateStream": ("flexbearing.replay", "EstimateStream"),
    "EstimateChunk": ("flexbearing.replay", "EstimateChunk"),
    "ReplayConfig": ("flexbearing.replay", "ReplayConfig"),
    "load_replay_config": ("flexbearing.replay", "load_replay_config"),
    # logs
    "open_log": ("flexbearing.replay", "open_log"),
}
_SUBPACKAGES = ("model", "estimator", "replay")

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str):
    """PEP 562: import what defines ``name`` on first use, then keep it here."""
    if name in _SUBPACKAGES:
        value = _importlib.import_module(f"{__name__}.{name}")
    else:
        try:
            module, attr = _EXPORTS[name]
        except KeyError:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
        value = getattr(_importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__) | set(_SUBPACKAGES))
