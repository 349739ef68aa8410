"""What a reviewer looks at: Rerun recordings (.rrd) of ring deformation and load distribution, and their
headless inspection.

Internal to :mod:`flexbearing.replay` (its ``__init__`` is the entry point); uses ``formats`` and ``pipeline``.
"""

__all__: list[str] = []
