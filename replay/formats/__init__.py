"""File formats: strain logs and estimate files (MCAP + protobuf, CSV), FE results and ring models, the
calibration file, bearing and replay TOML, and the one atomic writer and JSON encoder they all use.

Internal to :mod:`flexbearing.replay`, whose ``__init__`` is the entry point (its ``__all__`` lists the public
names of this sub-package); the sub-packages of ``replay/`` depend on each other only downwards:
``formats`` <- ``simulator`` <- ``pipeline`` <- ``views`` <- ``commands``.

The names below (the bad-input handling of issue 17) are also exported here, lazily (PEP 562) so that
importing one format does not load the others (MCAP, NumPy).
"""

from __future__ import annotations

import importlib as _importlib

#: Public name -> (submodule, attribute).
_EXPORTS: dict[str, tuple[str, str]] = {
    **{n: ("._log", n) for n in ("MissingMetadataError", "TooFewSamplesError", "MAX_SHAFT_SPEED_RAD_S",
                                 "RecoveryInfo", "CrcMismatchError", "LogError")},
    "read_estimates_csv": ("._estimates", "read_estimates_csv"),
    **{n: ("._atomic", n) for n in ("remove_stale_partials", "partial_prefix")},
}

__all__: list[str] = sorted(_EXPORTS)


def __getattr__(name: str):
    """Import the submodule that defines ``name`` on first use."""
    try:
        module, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(_importlib.import_module(module, __name__), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
