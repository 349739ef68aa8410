"""Import of rig and vehicle data (CSV, ASAM MDF4) into the strain-log format (docs/log-format.md).

A test rig or a vehicle data logger records the strain gauges, the shaft and, on a rig, the applied loads as
channels of a CSV file or an ASAM MDF4 file. :func:`import_log` maps those channels onto the documented MCAP
topics (``/strain``, ``/shaft``, ``/truth/loads`` for the known loads) with the instrumented bearing's gauge
layout in the metadata, converting every channel to SI units from its stated unit. A channel whose unit is
missing or not a unit of its quantity is an error naming the file and the channel: a strain in µε read as
m/m is a factor 10^6, a load in kN read as N a factor 10^3, neither a warning's worth.

Channel map (TOML, docs/log-format.md "Importing rig data")::

    [channels]                     # quantity -> channel name in the file
    time = "t"                     # CSV only (MDF4: each channel's own time stamps)
    shaft_speed = "n_shaft"        # required
    shaft_angle = "phi_shaft"      # optional; else the speed integrated from 0
    Fx = "F_x"                     # optional known loads (all five or none)
    ...
    [channels.strain]              # gauge name of the bearing's [gauges] -> channel
    "outboard@0" = "SG01"
    ...
    [units]                        # optional: channel -> unit, for files that do not state it
    SG01 = "um/m"

Without a map the channel names are the quantity names (``time``, ``shaft_speed``, ``shaft_angle``,
``Fx`` ... ``My``) and the gauge names. A CSV states units in its header as ``name [unit]``; MDF4 channels
carry their own unit; ``[units]`` overrides both.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._log import STRAIN_UNITS, Gauge, LogMetadata, StrainLogWriter

__all__ = ["LogImportError", "ImportReport", "import_log", "read_channel_map", "UNITS"]

#: Accepted units per quantity -> factor to SI.
UNITS = {
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9},
    "strain": STRAIN_UNITS,
    "angle": {"rad": 1.0, "deg": math.pi / 180.0, "°": math.pi / 180.0, "rev": 2.0 * math.pi},
    "speed": {"rad/s": 1.0, "rpm": 2.0 * math.pi / 60.0, "1/min": 2.0 * math.pi / 60.0, "deg/s": math.pi / 180.0,
              "rev/s": 2.0 * math.pi, "hz": 2.0 * math.pi},
    "force": {"n": 1.0, "kn": 1e3, "mn": 1e6},
    "moment": {"n m": 1.0, "nm": 1.0, "n*m": 1.0, "n.m": 1.0, "kn m": 1e3, "knm": 1e3, "kn*m": 1e3, "kn.m": 1e3},
}
_LOADS = ("Fx", "Fy", "Fz", "Mx", "My")
_QUANTITY = {"time": "time", "shaft_speed": "speed", "shaft_angle": "angle", **{k: "force" for k in _LOADS[:3]},
             **{k: "moment" for k in _LOADS[3:]}}
_HEADER = re.compile(r"^\s*(.*?)\s*\[(.*)\]\s*$")


class LogImportError(ValueError):
    """The input file or the channel map cannot be imported; the message names the file and the channel."""


@dataclass
class ImportReport:
    """What :func:`import_log` wrote."""

    #: Output log [path].
    out: str
    #: Input file and its format ("csv" or "mdf4").
    source: str
    format: str
    #: Strain samples written, gauges, nominal sample rate [Hz] (median interval), duration [s].
    n_samples: int
    n_gauges: int
    sample_rate_hz: float
    duration_s: float
    #: Whether known loads were written to ``/truth/loads``.
    has_loads: bool
    #: Input channel and unit per quantity, as used.
    channels: dict
    #: Notes on documented recoveries (e.g. the shaft angle integrated from the speed).
    warnings: list

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def read_channel_map(path) -> dict:
    """The channel map TOML (module docstring): ``{"channels": {...}, "strain": {gauge: channel}, "units": {}}``;
    errors name the file and the key."""
    from ._config import read_toml

    d = read_toml(path)
    bad = sorted(set(d) - {"channels", "units"})
    if bad:
        raise LogImportError(f"{path}: unknown table(s) {bad}; known: [channels], [channels.strain], [units]")
    ch = dict(d.get("channels", {}))
    strain = ch.pop("strain", {})
    for k, v in ch.items():
        if k not in _QUANTITY:
            raise LogImportError(f"{path}: channels.{k}: unknown quantity; known: {', '.join(_QUANTITY)}, strain")
        if not isinstance(v, str):
            raise LogImportError(f"{path}: channels.{k}: must be a channel name (string)")
    if not isinstance(strain, dict) or not all(isinstance(v, str) for v in strain.values()):
        raise LogImportError(f"{path}: channels.strain: must map gauge names to channel names")
    units = d.get("units", {})
    if not isinstance(units, dict) or not all(isinstance(v, str) for v in units.values()):
        raise LogImportError(f"{path}: units: must map channel names to unit strings")
    return {"channels": ch, "strain": dict(strain), "units": dict(units)}


def _factor(path, channel: str, unit: str | None, quantity: str) -> float:
    if unit is None or not unit.strip():
        raise LogImportError(f"{path}: channel {channel!r}: no unit stated; state it (CSV header '{channel} "
                           f"[unit]', or the map's [units]); accepted for {quantity}: "
                           f"{', '.join(UNITS[quantity])}")
    table = UNITS[quantity]
    key = unit.strip() if quantity == "strain" else unit.strip().lower()
    if key not in table:
        raise LogImportError(f"{path}: channel {channel!r}: unit {unit!r} is not a unit of {quantity}; accepted: "
                           f"{', '.join(table)}")
    return table[key]


class _Source:
    """Channels of the input file: ``get(name) -> (t [s] or None, values, unit or None)``."""

    def __init__(self, path: Path, fmt: str, time_channel: str | None, units: dict):
        self.path, self.fmt = path, fmt
        if fmt == "csv":
            self._read_csv(time_channel, units)
        else:
            self._open_mdf()

    def _read_csv(self, time_channel, units):
        with open(self.path, newline="") as f:
            rows = list(csv.reader(f))
        if not rows:
            raise LogImportError(f"{self.path}: empty file")
        self.cols, self.units = {}, {}
        names = []
        for cell in rows[0]:
            m = _HEADER.match(cell)
            name, unit = (m.group(1), m.group(2)) if m else (cell.strip(), None)
            if name in self.units:
                raise LogImportError(f"{self.path}: column {name!r} appears twice in the header")
            names.append(name)
            self.units[name] = unit
        try:
            data = np.array(rows[1:], dtype=float)
        except ValueError as e:
            raise LogImportError(f"{self.path}: not a numeric table below the header: {e}") from None
        if data.ndim != 2 or data.shape[0] < 2 or data.shape[1] != len(names):
            raise LogImportError(f"{self.path}: expected at least 2 rows of {len(names)} numbers")
        for k, n in enumerate(names):
            self.cols[n] = data[:, k]
        tc = time_channel or "time"
        if tc not in self.cols:
            raise LogImportError(f"{self.path}: no time column {tc!r} (columns: {', '.join(names)})")
        self.t = self.cols[tc] * _factor(self.path, tc, units.get(tc, self.units[tc]), "time")
        self.time_channel = tc

    def _open_mdf(self):
        try:
            from asammdf import MDF
        except ImportError:
            raise LogImportError(f"{self.path}: reading MDF4 needs asammdf (pip install 'flexbearing[mdf]')") from None
        try:
            self.mdf = MDF(str(self.path))
        except Exception as e:  # asammdf raises many kinds for a file that is not MDF
            raise LogImportError(f"{self.path}: not a readable MDF file: {e}") from None
        self.names = set(self.mdf.channels_db)

    def get(self, name: str):
        if self.fmt == "csv":
            if name not in self.cols:
                raise LogImportError(f"{self.path}: no column {name!r} (columns: {', '.join(self.cols)})")
            return self.t, self.cols[name], self.units[name]
        if name not in self.names:
            raise LogImportError(f"{self.path}: no channel {name!r} (channels: {', '.join(sorted(self.names))})")
        sig = self.mdf.get(name)
        unit = sig.unit if isinstance(sig.unit, str) and sig.unit.strip() else None
        return np.asarray(sig.timestamps, float), np.asarray(sig.samples, float), unit

    def close(self):
        if self.fmt != "csv":
            self.mdf.close()


def import_log(path, out, bearing, channel_map: dict | None = None, *, strain_units_out: str = "m/m") -> ImportReport:
    """Convert the CSV or MDF4 file ``path`` into the strain log ``out`` (MCAP, written atomically) for the
    instrumented ``bearing`` (its gauge layout, name and content hash go into the metadata).

    The strain channels set the time base: their sample times (a CSV's time column; an MDF4 file's first
    strain channel, which every strain channel must share) are written per sample; the shaft and the loads
    are interpolated linearly onto them where they were sampled otherwise. ``channel_map``: see
    :func:`read_channel_map` (None: the default names).
    """
    from flexbearing.model import bearing_hash

    path, out = Path(path), Path(out)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    if out.resolve() == path.resolve():
        raise LogImportError(f"{out}: is the input file; write the log to another path")
    suffix = path.suffix.lower()
    fmt = {".csv": "csv", ".mf4": "mdf4", ".mdf": "mdf4"}.get(suffix)
    if fmt is None:
        raise LogImportError(f"{path}: unknown input format {suffix!r}; use .csv or .mf4 (ASAM MDF4)")
    cmap = channel_map or {"channels": {}, "strain": {}, "units": {}}
    ch, units = cmap["channels"], cmap["units"]
    lay = bearing.gauges
    strain_ch = {g: cmap["strain"].get(g, g) for g in lay.names}
    unknown = sorted(set(cmap["strain"]) - set(lay.names))
    if unknown:
        raise LogImportError(f"channel map: channels.strain: gauge(s) {unknown} are not gauges of bearing "
                           f"{bearing.name!r} ({', '.join(lay.names)})")
    warnings: list[str] = []
    used: dict[str, dict] = {}
    src = _Source(path, fmt, ch.get("time"), units)
    try:
        cols, t_ref = [], None
        for g in lay.names:
            c = strain_ch[g]
            t, v, unit = src.get(c)
            f = _factor(path, c, units.get(c, unit), "strain")
            if t_ref is None:
                t_ref = t
            elif t.shape != t_ref.shape or np.max(np.abs(t - t_ref)) > 1e-9:
                raise LogImportError(f"{path}: strain channel {c!r} is not sampled at the same times as "
                                   f"{strain_ch[lay.names[0]]!r}; the strain gauges must share one raster")
            cols.append(v * f)
            used[g] = {"channel": c, "unit": units.get(c, unit)}
        t = np.asarray(t_ref, float)
        dt = np.diff(t)
        if t.size < 2 or not np.all(dt > 0):
            raise LogImportError(f"{path}: the strain time stamps must increase strictly "
                               f"(first non-increasing at sample {int(np.argmax(dt <= 0)) + 1})")
        strain = np.column_stack(cols)

        def quantity(key, required):
            c = ch.get(key, key)
            try:
                tq, v, unit = src.get(c)
            except LogImportError:
                if required:
                    raise
                return None
            f = _factor(path, c, units.get(c, unit), _QUANTITY[key])
            used[key] = {"channel": c, "unit": units.get(c, unit)}
            v = v * f
            if tq is not t and (tq.shape != t.shape or np.max(np.abs(tq - t)) > 1e-9):
                if tq[0] > t[0] + 1e-9 or tq[-1] < t[-1] - 1e-9:
                    warnings.append(f"{path}: channel {c!r} covers {tq[0]:.6g}..{tq[-1]:.6g} s, the strain "
                                    f"{t[0]:.6g}..{t[-1]:.6g} s: held at its end values outside")
                v = np.interp(t, tq, v)
            return v

        speed = quantity("shaft_speed", True)
        angle = quantity("shaft_angle", False)
        if angle is None:
            angle = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt)])
            warnings.append(f"{path}: no shaft angle channel: the shaft speed integrated from 0 rad (the cage "
                            f"phase is estimated; only its rate needs the shaft)")
        loads = [quantity(k, False) for k in _LOADS]
        have = [k for k, v in zip(_LOADS, loads) if v is not None]
        if have and len(have) != 5:
            missing = [k for k in _LOADS if k not in have]
            raise LogImportError(f"{path}: known loads {have} without {missing}: give all five (Fx, Fy, Fz [N], "
                               f"Mx, My [N m]) or none")
    finally:
        src.close()

    rate = 1.0 / float(np.median(dt))
    gauges = tuple(Gauge(azimuth_rad=float(lay.azimuth[k]), row=int(lay.row[k]), axial_m=float(lay.z[k]),
                         gauge_factor=float(lay.gauge_factor[k]), name=lay.names[k]) for k in range(lay.n))
    meta = LogMetadata(bearing=bearing.name, sample_rate_hz=rate, gauges=gauges, strain_units=strain_units_out,
                       bearing_hash=bearing_hash(bearing.bearing),
                       extra={"imported_from": path.name, "import_format": fmt})
    t0 = t - t[0]
    with StrainLogWriter(out, meta) as w:
        w.write_strain(0.0, strain, sample_times_s=t0)
        w.write_shaft(0.0, angle, speed, sample_times_s=t0)
        if have:
            w.write_loads(0.0, np.column_stack(loads), sample_times_s=t0)
    return ImportReport(out=str(out), source=str(path), format=fmt, n_samples=int(t.size), n_gauges=lay.n,
                        sample_rate_hz=rate, duration_s=float(t[-1] - t[0]), has_loads=bool(have),
                        channels=used, warnings=warnings)
