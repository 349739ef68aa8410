"""Estimation of strain logs: the replay configuration, the estimation stream behind ``flexbearing.estimate``
and every command, the one accuracy scorer, calibration, comparison and validation against the paper.

Internal to :mod:`flexbearing.replay` (its ``__init__`` is the entry point); uses ``formats`` and
``simulator``.
"""

__all__: list[str] = []
