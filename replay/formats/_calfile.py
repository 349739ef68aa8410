"""The calibration file: a TOML table ``[calibration]`` (:class:`GaugeCalibration`, SI units) and an optional
``[calibration_provenance]`` (the logs and settings it came from), written by ``flexbearing calibrate`` and
read by ``replay --calibration`` and ``[calibration]`` tables of a replay config (docs/calibration.md)."""

from __future__ import annotations

import json
import math
import numbers
from pathlib import Path

import numpy as np

from flexbearing.estimator import GaugeCalibration

from ._atomic import AtomicFile

__all__ = ["calibration_from_table", "read_calibration", "write_calibration"]


def _toml_value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"calibration: cannot write the non-finite value {v}")
        return repr(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"calibration: cannot write {type(v).__name__} to TOML")


def write_calibration(cal: GaugeCalibration, path, provenance: dict | None = None) -> None:
    """Write ``[calibration]`` (and ``[calibration_provenance]``: logs, settings) as TOML, atomically."""
    path = Path(path)
    lines = ["# flexbearing gauge calibration (flexbearing calibrate); SI units: m, rad, m/m.",
             "# Apply with: flexbearing replay LOG --calibration " + path.name, "", "[calibration]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in cal.to_dict().items()]
    if provenance:
        lines += ["", "[calibration_provenance]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in provenance.items()]
    path.parent.mkdir(parents=True, exist_ok=True)
    with AtomicFile(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def read_calibration(path) -> GaugeCalibration:
    """The ``[calibration]`` table of a TOML file (``flexbearing calibrate --out``), its values checked
    (:func:`calibration_from_table`)."""
    from ._config import ConfigError, read_toml

    d = read_toml(path)
    bad = sorted(set(d) - {"calibration", "calibration_provenance"})
    if "calibration" not in d:
        raise ConfigError(f"{path}: no [calibration] table (write one with flexbearing calibrate --out)")
    if bad:
        raise ConfigError(f"{path}: unknown table(s) {bad}; known: [calibration], [calibration_provenance]")
    return calibration_from_table(d["calibration"], path)


def calibration_from_table(table: dict, path) -> GaugeCalibration:
    """A ``[calibration]`` table read from the TOML file ``path``. Every value is checked here, at read
    time, before any filter is built (:class:`GaugeCalibration`: type, finiteness, one per gauge, and the
    bounds of what the fit assumes, e.g. ``|dz_m| <= 2 mm``, ``|interference_m| <= 20 µm``): a
    :class:`ConfigError` of one line naming the file, ``[calibration]``, the key, the gauge, the value and
    the bound (the CLI prints it and exits 2)."""
    from ._config import ConfigError

    try:
        return GaugeCalibration.from_dict(table, where=f"{path}: [calibration]")
    except (ValueError, TypeError) as e:
        msg = " ".join(str(e).split())
        raise ConfigError(msg if str(path) in msg else f"{path}: [calibration]: {msg}") from None
