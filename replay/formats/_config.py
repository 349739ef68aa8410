"""Reading configuration files (TOML) at the edge of the package; the physics never reads files."""

from __future__ import annotations

import tomllib
from pathlib import Path

from flexbearing.model import Bearing, ConfigError, bearing_from_dict, hbu3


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
