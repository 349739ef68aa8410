"""Reading configuration files (TOML) at the edge of the package; the physics never reads files."""

from __future__ import annotations

import tomllib
from pathlib import Path

from flexbearing.model import (Bearing, ConfigError, InstrumentedBearing, bearing_from_dict, hbu3, instrument,
                               instrumented_from_dict, instrumented_hbu3)


def read_toml(path: str | Path) -> dict:
    """Parse a TOML file; a missing file or a syntax error is a :class:`ConfigError` naming the file."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not a text file: {e}") from None


def load_bearing(path: str | Path | None) -> Bearing:
    """The bearing described by the TOML file ``path`` (docs/bearing-config.md); ``None`` is the HBU3."""
    if path is None:
        return hbu3()
    return bearing_from_dict(read_toml(path), source=str(path))


def load_instrumented_bearing(path: str | Path | None) -> InstrumentedBearing:
    """The instrumented bearing (bearing, outer ring, gauges; docs/bearing-config.md) of the TOML file
    ``path``, what ``--bearing FILE`` reads; ``None`` is the built-in HBU3. The optional ``[outer_ring]`` and
    ``[gauges]`` tables are derived from the rows of a double-row bearing without them."""
    if path is None:
        return instrumented_hbu3()
    ib = instrumented_from_dict(read_toml(path), source=str(path))
    if ib.fe_results:  # relative to the bearing file's folder
        import dataclasses

        p = Path(ib.fe_results)
        p = p if p.is_absolute() else Path(path).resolve().parent / p
        if not p.is_file():
            raise ConfigError(f"{path}: fe.results: {p}: no such file")
        ib = dataclasses.replace(ib, fe_results=str(p))
    return ib


def as_instrumented(bearing, source: str = "bearing") -> InstrumentedBearing:
    """``bearing`` as an instrumented bearing: an :class:`InstrumentedBearing` as is, a :class:`Bearing` with
    its ring and gauges derived from the rows, a TOML path read by :func:`load_instrumented_bearing`, None the
    built-in HBU3."""
    if bearing is None or isinstance(bearing, (str, Path)):
        return load_instrumented_bearing(bearing)
    if isinstance(bearing, InstrumentedBearing):
        return bearing
    if isinstance(bearing, Bearing):
        if bearing == hbu3():
            return instrumented_hbu3()
        return instrument(bearing, source=source)
    raise TypeError(f"bearing must be a Bearing, an InstrumentedBearing, a bearing TOML path or None, got "
                    f"{type(bearing).__name__}")
