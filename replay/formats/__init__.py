"""File formats: strain logs and estimate files (MCAP + protobuf, CSV), FE results and ring models, the
calibration file, bearing and replay TOML, and the one atomic writer and JSON encoder they all use.

Internal to :mod:`flexbearing.replay`, whose ``__init__`` is the entry point (its ``__all__`` lists the public
names of this sub-package); the sub-packages of ``replay/`` depend on each other only downwards:
``formats`` <- ``simulator`` <- ``pipeline`` <- ``views`` <- ``commands``.
"""

__all__: list[str] = []
