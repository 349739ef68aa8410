"""The strain-log simulator (docs/simulator.md) and the built-in FE studies it and the estimator use: truth from
a higher-fidelity model than the estimator's, with sensor and mounting imperfections.

Internal to :mod:`flexbearing.replay` (its ``__init__`` is the entry point); uses ``formats`` only.
"""

__all__: list[str] = []
