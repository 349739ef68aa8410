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
