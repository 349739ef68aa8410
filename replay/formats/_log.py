"""The MCAP strain-log format: writer, streaming reader, bad-log handling, info and CSV export.

The format is specified in ``docs/log-format.md``; the protobuf schema lives in
:mod:`flexbearing.replay.formats._proto`. In short:

* ``/strain`` (``StrainBlock``) carries blocks of about 100 samples x ``n_gauges``; ``/shaft``
  (``ShaftBlock``) the shaft angle [rad] and speed [rad/s] per sample or per block; simulated logs
  add ``/truth/loads``, ``/truth/displacement``, ``/truth/element_loads`` and ``/truth/cage``.
* Every message is a block stamped with the time of its first sample (``start_time_ns`` = MCAP
  ``log_time``) and a sample period, or optional per-sample offsets.
* An MCAP metadata record named ``"flexbearing"`` holds bearing, gauge layout, units, sample rate
  and, for simulated logs, scenario, seed and truth model.
* Strain is stored in the unit named by the ``/strain`` channel metadata ``units`` (``m/m`` by
  default, ``microstrain`` accepted) and converted to strain [m/m] when read.

Reading (:func:`open_log`) streams chunk by chunk in log-time order with a heap over the chunk
index, so memory stays bounded by a few chunks whatever the log duration. CRCs are checked by
default (a bit flip must not replay as data). Bad data is either rejected with a one-line
:class:`LogError` naming the file and topic/field, or handled as documented in :func:`open_log`
and logged on the ``"flexbearing.replay.log"`` logger.
"""

from __future__ import annotations

import csv
import dataclasses
import heapq
import io
import json
import logging
import math
import os
import struct
import zlib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, NamedTuple

import numpy as np
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk
from mcap.data_stream import ReadDataStream
from mcap.writer import CompressionType, Writer

from . import _proto
from ._atomic import AtomicFile, AtomicWriter, CommitOnExit  # noqa: F401 (CommitOnExit: re-exported)
from ._proto import TOPICS

logger = logging.getLogger("flexbearing.replay.log")

__all__ = [
    "CorruptLogError", "CrcMismatchError", "DEFAULT_SATURATION_STRAIN", "Gap", "Gauge",
    "GaugeCountError", "LogError", "LogInfo", "LogMetadata", "METADATA_NAME", "MAX_SHAFT_SPEED_RAD_S",
    "MissingMetadataError", "MissingTopicError", "NotMcapError", "RecoveryInfo", "SchemaError",
    "StrainBlock", "StrainLog", "StrainLogWriter", "TimestampError", "TooFewSamplesError",
    "TopicBlock", "TopicInfo", "TruncatedLogError", "export_topic_csv", "log_info", "open_log",
]

#: Name of the MCAP metadata record of the format.
METADATA_NAME = "flexbearing"
#: Value of the metadata key ``format``.
FORMAT_NAME = "flexbearing.strain-log"
FORMAT_VERSION = "1"
#: Default saturation threshold [m/m]: samples with ``|strain| >= 3e-3`` (3000 microstrain) are
#: masked when the metadata gives no ``saturation_strain``.
DEFAULT_SATURATION_STRAIN = 3.0e-3
#: Sample intervals within ``(1 +- JITTER_TOLERANCE) * period`` are nominal jitter.
JITTER_TOLERANCE = 0.25
#: A sample interval longer than ``GAP_FACTOR * period`` is a gap.
GAP_FACTOR = 1.5
#: Shaft samples further apart than this are a shaft gap [s]; extrapolation reaches this far.
SHAFT_MAX_GAP_S = 0.25
#: Samples per message the writer uses.
DEFAULT_BLOCK_SAMPLES = 100
#: Shaft samples with a larger |speed| [rad/s] (about 955 000 rpm) are damaged data: dropped and
#: reported, like non-finite ones (one such sample would otherwise spoil the angle unwrapping).
MAX_SHAFT_SPEED_RAD_S = 1.0e5
#: Shaft angles beyond this magnitude [rad] are damaged data (dropped and reported).
MAX_SHAFT_ANGLE_RAD = 1.0e12
#: A chunk that declares more than this many uncompressed bytes is damaged (not decompressed).
MAX_CHUNK_BYTES = 1 << 30

_MAGIC = b"\x89MCAP0\r\n"
_STRAIN, _SHAFT = "/strain", "/shaft"
_TWO_PI = 2.0 * math.pi

#: Accepted spellings of the strain unit -> factor to strain [m/m].
STRAIN_UNITS = {
    "m/m": 1.0, "strain": 1.0, "1": 1.0,
    "microstrain": 1e-6, "ue": 1e-6, "µε": 1e-6, "με": 1e-6, "um/m": 1e-6, "µm/m": 1e-6,
}


# --------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------
class LogError(ValueError):
    """A strain log cannot be read as asked. The message names the file and the topic or field.

    The message is one line (line breaks of embedded library messages are folded), because the
    command line prints it as ``flexbearing CMD: error: ...``."""

    def __init__(self, path: str | os.PathLike, what: str, topic: str | None = None):
        self.path = str(path)
        self.topic = topic
        where = f"{self.path}" + (f" [{topic}]" if topic else "")
        super().__init__(" ".join(f"{where}: {what}".splitlines()))


class NotMcapError(LogError):
    """The file is not MCAP (wrong magic bytes or too short)."""


class TruncatedLogError(LogError):
    """The file ends before its footer (recording interrupted); ``recover=True`` reads it."""


class CorruptLogError(LogError):
    """A chunk or the summary cannot be decoded."""


class CrcMismatchError(CorruptLogError):
    """A chunk's, the data section's or the summary's CRC does not match the content (checked by
    default; ``validate_crcs=False`` skips the check)."""


class MissingTopicError(LogError):
    """A required topic (``/strain``, ``/shaft``, or the one asked for) is not in the file."""


class SchemaError(LogError):
    """A channel, message or metadata record does not follow the format."""


class GaugeCountError(SchemaError):
    """A ``/strain`` message has a different number of gauges than the metadata says."""


class MissingMetadataError(SchemaError):
    """The log has no ``"flexbearing"`` metadata record: bearing, sample rate and gauge layout are
    unknown, so it cannot be estimated (``require_metadata=False`` opens it for inspection)."""


class TooFewSamplesError(LogError):
    """The log holds fewer strain samples than a computation needs (:meth:`StrainLog.require_samples`)."""


class TimestampError(LogError):
    """Sample times go backwards (not a plain duplicate)."""


# --------------------------------------------------------------------------------------------
# Metadata
# --------------------------------------------------------------------------------------------
#: Tolerances of :meth:`LogMetadata.check_layout`: a recorded gauge place this far from the bearing's
#: description [rad], [m] is another layout (mounting deviations are ~0.5 mm; a log states the nominal place).
LAYOUT_AZIMUTH_TOL = 0.5 * math.pi / 180.0
LAYOUT_AXIAL_TOL = 0.5e-3


@dataclass(frozen=True)
class Gauge:
    """One strain gauge on the outer ring."""

    #: Circumferential position [rad].
    azimuth_rad: float
    #: Bearing row index (0 = outboard row).
    row: int
    #: Axial position [m].
    axial_m: float
    #: Gauge factor [-].
    gauge_factor: float = 2.0
    #: Free label.
    name: str = ""


@dataclass(frozen=True)
class LogMetadata:
    """Content of the ``"flexbearing"`` MCAP metadata record (all values stored as strings)."""

    #: Bearing name (key into the bearing catalogue).
    bearing: str
    #: Nominal strain sample rate [Hz].
    sample_rate_hz: float
    #: Gauge layout, one entry per strain column.
    gauges: tuple[Gauge, ...]
    #: Unit of the stored strain values: ``"m/m"`` or ``"microstrain"``.
    strain_units: str = "m/m"
    #: Saturation threshold [m/m]: samples with ``|strain| >= saturation_strain`` are masked.
    saturation_strain: float = DEFAULT_SATURATION_STRAIN
    #: Simulation scenario (simulated logs only).
    scenario: str | None = None
    #: Random seed of the simulation (simulated logs only).
    seed: int | None = None
    #: Truth model that produced the simulated data (simulated logs only).
    truth_model: str | None = None
    #: Content hash of the bearing description (:func:`flexbearing.model.bearing_hash`); None: not recorded
    #: (logs from elsewhere, or written before the hash was).
    bearing_hash: str | None = None
    #: Other string key/value pairs stored verbatim.
    extra: dict[str, str] = field(default_factory=dict)

    @property
    def n_gauges(self) -> int:
        return len(self.gauges)

    def to_record(self) -> dict[str, str]:
        """The metadata as the MCAP string map."""
        _strain_factor(self.strain_units, "<metadata>")
        units = {"strain": self.strain_units}
        for spec in TOPICS.values():
            for fname, _, unit in spec.fields:
                units[f"{spec.topic}.{fname}"] = unit
        units["/truth/element_loads.load"] = "N"
        rec = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "bearing": self.bearing,
            "sample_rate_hz": repr(float(self.sample_rate_hz)),
            "n_gauges": str(self.n_gauges),
            "gauges": json.dumps([dataclasses.asdict(g) for g in self.gauges]),
            "strain_units": self.strain_units,
            "saturation_strain": repr(float(self.saturation_strain)),
            "time_origin": "first /strain sample",
            "units": json.dumps(units),
        }
        for key in ("scenario", "seed", "truth_model", "bearing_hash"):
            value = getattr(self, key)
            if value is not None:
                rec[key] = str(value)
        clash = set(self.extra) & set(rec)
        if clash:
            raise ValueError(f"extra metadata keys clash with format keys: {sorted(clash)}")
        rec.update({str(k): str(v) for k, v in self.extra.items()})
        return rec

    @classmethod
    def from_record(cls, data: dict[str, str], path: str | os.PathLike = "<metadata>") -> LogMetadata:
        """Parse the MCAP string map; raises :class:`SchemaError` naming the file and the bad key.

        Every value is checked for its type and range here, at the read boundary, so a wrong value
        is one error naming the key rather than a traceback (or a silent coercion) later."""

        def bad(key: str, why: str) -> SchemaError:
            return SchemaError(path, f"metadata '{METADATA_NAME}' field '{key}': {why}")

        known = {"format", "format_version", "bearing", "sample_rate_hz", "n_gauges", "gauges",
                 "strain_units", "saturation_strain", "time_origin", "units", "scenario", "seed",
                 "truth_model", "bearing_hash"}
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise SchemaError(path, f"metadata '{METADATA_NAME}' is not a string map")
        fmt = data.get("format")
        if fmt is not None and fmt != FORMAT_NAME:
            raise bad("format", f"{_short(fmt)}, expected {FORMAT_NAME!r} (not a strain log)")
        version = data.get("format_version")
        if version is not None and version.split(".", 1)[0].strip() != FORMAT_VERSION:
            raise bad("format_version", f"{_short(version)}: this reader reads version "
                                        f"{FORMAT_VERSION}")
        if "sample_rate_hz" not in data:
            raise bad("sample_rate_hz", "missing")
        rate = _number(data["sample_rate_hz"], lambda why: bad("sample_rate_hz", why))
        if not (rate > 0 and math.isfinite(rate)):
            raise bad("sample_rate_hz", f"must be a finite number > 0, got {rate}")
        gauges = _parse_gauges(data.get("gauges", "[]"), lambda why: bad("gauges", why))
        if "n_gauges" in data:
            n = _integer(data["n_gauges"], lambda why: bad("n_gauges", why))
            if n < 1:
                raise bad("n_gauges", f"must be >= 1, got {n}")
            if gauges and n != len(gauges):
                raise bad("n_gauges", f"{n} but 'gauges' lists {len(gauges)}")
            if not gauges:
                gauges = tuple(Gauge(azimuth_rad=math.nan, row=-1, axial_m=math.nan,
                                     gauge_factor=math.nan, name=f"g{i}") for i in range(n))
        elif not gauges:
            raise bad("n_gauges", "missing, and no 'gauges' list: the number of strain columns is "
                                  "unknown")
        units = data.get("strain_units", "m/m")
        if units not in STRAIN_UNITS:
            raise bad("strain_units", f"unknown unit {_short(units)}; use one of {sorted(STRAIN_UNITS)}")
        sat = DEFAULT_SATURATION_STRAIN
        if "saturation_strain" in data:
            sat = _number(data["saturation_strain"], lambda why: bad("saturation_strain", why))
            if not sat > 0:  # NaN too: it would mask nothing, a negative value everything
                raise bad("saturation_strain", f"must be > 0 [m/m] (inf: no saturation), got {sat}")
        seed = data.get("seed")
        seed = (_integer(seed, lambda why: bad("seed", why)) if seed not in (None, "") else None)
        return cls(bearing=data.get("bearing", ""), sample_rate_hz=rate, gauges=gauges,
                   strain_units=units, saturation_strain=sat, scenario=data.get("scenario"),
                   seed=seed, truth_model=data.get("truth_model"),
                   bearing_hash=data.get("bearing_hash") or None,
                   extra={k: v for k, v in data.items() if k not in known})

    def check_bearing(self, bearing, path, allow_other: bool = False) -> str | None:
        """Whether this log was recorded for ``bearing`` (a :class:`flexbearing.model.Bearing`): a recorded
        name or content hash that differs is an error naming both (:class:`ValueError`), unless
        ``allow_other``, then a warning; a log that records neither gets a warning. Returns the warning (one
        line) or None."""
        from flexbearing.model import bearing_hash, check_recorded_bearing

        if not self.bearing and not self.bearing_hash:
            return (f"{path}: the log records no bearing; assumed to be {bearing.name!r} (hash "
                    f"{bearing_hash(bearing)}), the bearing in use")
        return check_recorded_bearing(self.bearing, self.bearing_hash, bearing, f"{path}: recorded",
                                      "estimate it with its own bearing", allow_other)

    def check_layout(self, layout, path, azimuth_tol: float = LAYOUT_AZIMUTH_TOL,
                     axial_tol: float = LAYOUT_AXIAL_TOL) -> None:
        """Whether the log's gauges are ``layout``'s (a :class:`flexbearing.model.GaugeLayout`, the bearing in
        use): the same number, and each recorded position within ``azimuth_tol`` [rad] and ``axial_tol`` [m]
        of the model's gauge in the same column; a :class:`ValueError` naming the first gauge that is not.
        Positions the log does not record (NaN) are not compared."""
        import numpy as np

        if len(self.gauges) != layout.n:
            raise ValueError(f"{path}: the log has {len(self.gauges)} gauges, the bearing in use {layout.n} "
                             f"({', '.join(layout.names)}); estimate it with its own bearing (--bearing)")
        for k, g in enumerate(self.gauges):
            d_az = abs((g.azimuth_rad - layout.azimuth[k] + np.pi) % (2 * np.pi) - np.pi)
            d_z = abs(g.axial_m - layout.z[k])
            if d_az > azimuth_tol or d_z > axial_tol:  # NaN compares False: not recorded
                name = layout.names[k] if layout.names else str(k)
                raise ValueError(
                    f"{path}: gauge {k} ({g.name or 'unnamed'}) is at {np.degrees(g.azimuth_rad):.3f} deg, "
                    f"z {1e3 * g.axial_m:.3f} mm, but the bearing in use has gauge {k} ({name}) at "
                    f"{np.degrees(layout.azimuth[k]):.3f} deg, z {1e3 * layout.z[k]:.3f} mm: the layout "
                    f"disagrees with the log's gauges; describe the gauges in the bearing's [gauges] table")



def _short(value, limit: int = 60) -> str:
    """``repr`` of a value cut to ``limit`` characters, for error messages (a whole gauges JSON
    would drown the message)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _cut(text: str, limit: int = 200) -> str:
    """``text`` cut to ``limit`` characters (library messages can quote whole buffers)."""
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _number(value, bad: Callable[[str], Exception]) -> float:
    """A float from a metadata string or a JSON number (not a bool: ``true`` is no azimuth)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise bad(f"not a number: {_short(value)}")
    try:
        return float(value)
    except (ValueError, OverflowError):
        raise bad(f"not a number: {_short(value)}") from None


def _integer(value, bad: Callable[[str], Exception]) -> int:
    """An int from a metadata string or a JSON number; ``1.5`` is refused, not truncated."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise bad(f"not an integer: {_short(value)}")
    if isinstance(value, int):
        return value
    if isinstance(value, str):
        try:
            return int(value)
        except ValueError:
            pass
    try:
        f = float(value)
    except (ValueError, OverflowError):
        raise bad(f"not an integer: {_short(value)}") from None
    if not (math.isfinite(f) and f.is_integer()):
        raise bad(f"not an integer: {_short(value)}")
    return int(f)


def _count(value, bad: Callable[[str], Exception]) -> int:
    """A count field of a decoded message: absent (None) is 0; a list (JSON) or a fraction is an error."""
    return 0 if value is None else _integer(value, bad)


def _parse_gauges(text: str, bad: Callable[[str], Exception]) -> tuple[Gauge, ...]:
    """The ``gauges`` JSON list; positions may be NaN (not recorded) but not infinite."""
    try:
        raw = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise bad(f"not JSON ({exc})") from None
    if not isinstance(raw, list):
        raise bad(f"not a JSON list of gauges (a {type(raw).__name__})")
    out = []
    for i, g in enumerate(raw):
        if not isinstance(g, dict):
            raise bad(f"entry {i} is not an object: {_short(g)}")

        def field_bad(key, i=i):
            return lambda why: bad(f"entry {i} key '{key}': {why}")

        if "azimuth_rad" not in g or "row" not in g:
            raise bad(f"entry {i} lacks 'azimuth_rad' or 'row'")
        vals = {}
        for key, default in (("azimuth_rad", None), ("axial_m", 0.0), ("gauge_factor", 2.0)):
            v = _number(g.get(key, default), field_bad(key))
            if math.isinf(v):
                raise bad(f"entry {i} key '{key}': not finite ({v})")
            vals[key] = v
        row = _integer(g["row"], field_bad("row"))
        if row < 0:
            raise bad(f"entry {i} key 'row': must be >= 0, got {row}")
        name = g.get("name", "")
        if not isinstance(name, (str, int, float)) or isinstance(name, bool):
            raise bad(f"entry {i} key 'name': not a string: {_short(name)}")
        out.append(Gauge(azimuth_rad=vals["azimuth_rad"], row=row, axial_m=vals["axial_m"],
                         gauge_factor=vals["gauge_factor"], name=str(name)))
    return tuple(out)


def _strain_factor(units: str, path, topic: str | None = _STRAIN) -> float:
    try:
        return STRAIN_UNITS[units]
    except (KeyError, TypeError):
        raise SchemaError(path, f"field 'units': unknown strain unit {_short(units)}; "
                                f"use one of {sorted(STRAIN_UNITS)}", topic) from None


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------
class StrainLogWriter(AtomicWriter):
    """Write a strain log atomically.

    The file is written to a temporary name in the target folder and renamed onto ``path`` by
    :meth:`close` (or a clean exit of the ``with`` block). On an exception inside the ``with``
    block, or :meth:`abort`, the temporary file is removed and any file already at ``path`` is
    left untouched.

    All ``write_*`` methods take ``t_start_s``, the time of the first sample [s] relative to
    ``time_origin_ns``, and per-sample arrays with the sample index leading. Long arrays are split
    into messages of ``block_samples`` samples. ``sample_times_s`` (n,) writes per-sample times
    (``sample_time_offset_ns``) instead of a uniform grid; ``t_start_s`` is then ignored.

    Parameters
    ----------
    path : target file (``.mcap``).
    meta : metadata record; ``meta.strain_units`` is the unit the strain is *stored* in (the
        ``write_strain`` input is always strain [m/m]).
    time_origin_ns : absolute time [ns] of ``t = 0`` (MCAP ``log_time`` of the first sample).
    block_samples : samples per message.
    chunk_size : MCAP chunk size [bytes, uncompressed].
    compression : ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    """

    def __init__(self, path: str | os.PathLike, meta: LogMetadata, *, time_origin_ns: int = 0,
                 block_samples: int = DEFAULT_BLOCK_SAMPLES, chunk_size: int = 1 << 20,
                 compression: str = "zstd"):
        if block_samples < 1:
            raise ValueError("block_samples must be >= 1")
        self.path = Path(path)
        self.meta = meta
        self.time_origin_ns = int(time_origin_ns)
        self.block_samples = int(block_samples)
        self._factor = 1.0 / _strain_factor(meta.strain_units, path)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._out = AtomicFile(self.path, "wb")
        self._closed = False
        try:
            self._writer = Writer(self._out.file, chunk_size=chunk_size, compression=comp,
                                  enable_data_crcs=True)
            self._writer.start(profile="", library=f"flexbearing/{_version()}")
            self._schemas: dict[str, int] = {}
            self._channels: dict[str, int] = {}
            self._writer.add_metadata(METADATA_NAME, meta.to_record())
            self._channel(_STRAIN)
            self._channel(_SHAFT)
        except BaseException:
            self.abort()
            raise

    def _finish(self) -> None:
        """Finish the MCAP (index, footer); :meth:`close` then fsyncs and renames it onto the target."""
        self._writer.finish()

    # -- writing ----------------------------------------------------------------------------
    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add another MCAP metadata record (``name`` must not be ``"flexbearing"``)."""
        if name == METADATA_NAME:
            raise ValueError(f"metadata record {METADATA_NAME!r} is written by the constructor")
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def write_strain(self, t_start_s: float, strain, *, sample_times_s=None) -> None:
        """Write strain [m/m], shape (n, n_gauges)."""
        x = np.asarray(strain, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.meta.n_gauges:
            raise ValueError(f"strain must have shape (n, {self.meta.n_gauges}), got {x.shape}")
        self._write(_STRAIN, t_start_s, x.shape[0], None, sample_times_s,
                    lambda a, b: {"n_gauges": self.meta.n_gauges,
                                  "strain": (x[a:b] * self._factor).ravel().tolist()
                                  if self._factor != 1.0 else x[a:b].ravel().tolist()})

    def write_shaft(self, t_start_s: float, angle_rad, speed_rad_s, *, sample_period_s=None,
                    sample_times_s=None) -> None:
        """Write shaft angle [rad] and speed [rad/s], shape (n,) each (n = 1 for one per block)."""
        self._write_fields("/shaft", t_start_s, (angle_rad, speed_rad_s), sample_period_s,
                           sample_times_s)

    def write_loads(self, t_start_s: float, loads, *, sample_period_s=None,
                    sample_times_s=None) -> None:
        """Write true loads, shape (n, 5): Fx, Fy, Fz [N], Mx, My [N m]."""
        a = _columns(loads, 5, "loads")
        self._write_fields("/truth/loads", t_start_s, a, sample_period_s, sample_times_s)

    def write_displacement(self, t_start_s: float, disp, *, sample_period_s=None,
                           sample_times_s=None) -> None:
        """Write true displacement, shape (n, 5): dx, dy, dz [m], gx, gy [rad]."""
        a = _columns(disp, 5, "displacement")
        self._write_fields("/truth/displacement", t_start_s, a, sample_period_s, sample_times_s)

    def write_cage(self, t_start_s: float, angle_rad, rate_rad_s, *, sample_period_s=None,
                   sample_times_s=None) -> None:
        """Write cage angle [rad] and rate [rad/s], shape (n,) each."""
        self._write_fields("/truth/cage", t_start_s, (angle_rad, rate_rad_s), sample_period_s,
                           sample_times_s)

    def write_element_loads(self, t_start_s: float, loads, *, sample_period_s=None,
                            sample_times_s=None) -> None:
        """Write rolling-element loads [N], shape (n, n_rows, n_balls) (any decimated rate)."""
        q = np.asarray(loads, dtype=np.float64)
        if q.ndim != 3:
            raise ValueError(f"element loads must have shape (n, n_rows, n_balls), got {q.shape}")
        self._write("/truth/element_loads", t_start_s, q.shape[0], sample_period_s, sample_times_s,
                    lambda a, b: {"n_rows": q.shape[1], "n_balls": q.shape[2],
                                  "load": q[a:b].ravel().tolist()})

    # -- internals --------------------------------------------------------------------------
    def _write_fields(self, topic, t_start_s, arrays, period, times):
        cols = [np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in arrays]
        n = cols[0].shape[0]
        if any(c.ndim != 1 or c.shape[0] != n for c in cols):
            raise ValueError(f"{topic}: all fields need shape ({n},)")
        names = [f for f, _, _ in TOPICS[topic].fields]
        self._write(topic, t_start_s, n, period, times,
                    lambda a, b: {name: c[a:b].tolist() for name, c in zip(names, cols)})

    def _write(self, topic: str, t_start_s: float, n: int, period, times,
               payload: Callable[[int, int], dict]) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        period = 1.0 / self.meta.sample_rate_hz if period is None else float(period)
        if times is not None:
            times_ns = np.round(np.asarray(times, dtype=np.float64) * 1e9).astype(np.int64)
            if times_ns.shape != (n,):
                raise ValueError(f"{topic}: sample_times_s must have shape ({n},)")
        cls = _proto.MESSAGE_CLASSES[TOPICS[topic].message]
        cid = self._channel(topic)
        for a in range(0, n, self.block_samples):
            b = min(n, a + self.block_samples)
            if times is None:
                start = self.time_origin_ns + round((t_start_s + a * period) * 1e9)
                offs: list[int] = []
            else:
                start = self.time_origin_ns + int(times_ns[a])
                offs = (times_ns[a:b] - times_ns[a]).tolist()
            msg = cls(start_time_ns=start, sample_period_s=period, n_samples=b - a,
                      sample_time_offset_ns=offs, **payload(a, b))
            self._writer.add_message(cid, log_time=start, data=msg.SerializeToString(),
                                     publish_time=start)

    def _channel(self, topic: str) -> int:
        if topic in self._channels:
            return self._channels[topic]
        spec = TOPICS[topic]
        full = f"{_proto.PACKAGE}.{spec.message}"
        if full not in self._schemas:
            self._schemas[full] = self._writer.register_schema(
                name=full, encoding="protobuf", data=_proto.file_descriptor_set_bytes())
        if topic == _STRAIN:
            meta = {"units": self.meta.strain_units, "n_gauges": str(self.meta.n_gauges),
                    "layout": "row-major (n_samples, n_gauges)"}
        elif topic == "/truth/element_loads":
            meta = {"units": json.dumps({"load": "N"}),
                    "layout": "row-major (n_samples, n_rows, n_balls)"}
        else:
            meta = {"units": json.dumps({f: u for f, _, u in spec.fields})}
        cid = self._writer.register_channel(topic=topic, message_encoding="protobuf",
                                            schema_id=self._schemas[full], metadata=meta)
        self._channels[topic] = cid
        return cid


def _columns(a, k: int, what: str) -> list[np.ndarray]:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != k:
        raise ValueError(f"{what} must have shape (n, {k}), got {arr.shape}")
    return [arr[:, i] for i in range(k)]


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("flexbearing")
    except Exception:  # pragma: no cover - not installed
        return "0"


# --------------------------------------------------------------------------------------------
# Low level: message source over chunks (summary index or a front-to-back scan)
# --------------------------------------------------------------------------------------------
@dataclass
class _Entry:
    offset: int  # file offset of the record opcode
    start: int  # first log_time [ns]
    end: int  # last log_time [ns]
    channel_ids: frozenset | None  # None = unknown (load for every topic)
    n_messages: int | None = None  # from the chunk's message indexes; None = unknown
    n_bytes: int = 0  # size of the chunk record


class _Footer(NamedTuple):
    summary_start: int
    summary_offset_start: int
    summary_crc: int


_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
_DATA_END_SIZE = 1 + 8 + 4  # opcode, length, data_section_crc


@dataclass(frozen=True)
class RecoveryInfo:
    """What a ``recover=True`` scan of a file without a readable summary found."""

    #: Complete chunks read.
    chunks: int
    #: Messages recovered (all topics).
    messages: int
    #: Bytes at the end of the file that are not part of a complete record.
    bytes_lost: int
    #: Rough duration of the data known to be lost [s]: the larger of ``bytes_lost`` and the
    #: declared size of the cut record, times the recovered seconds per byte. Data the logger
    #: never wrote cannot be known.
    approx_lost_s: float
    #: Chunks skipped because they could not be decoded (CRC or decompression).
    bad_chunks: int = 0
    #: File offsets of the skipped chunks (records, when the scan could not decode them).
    bad_chunk_offsets: tuple[int, ...] = ()
    #: Parts whose CRC failed but that were read anyway: ``"summary"`` (the chunks were then scanned
    #: front to back), ``"data section"`` (a record outside the chunks -- header, metadata, schema,
    #: channel, message index -- is damaged; the chunks' own CRCs were right).
    damaged: tuple[str, ...] = ()


class _Source:
    """Messages of an MCAP file in log-time order, one chunk (or a few) in memory at a time.

    With ``validate_crcs`` the summary CRC and the data-section CRC (which covers every record
    before the summary, the metadata record included) are checked when the file is opened; a
    data section whose CRC is right makes the per-chunk CRCs redundant, so they are then not
    computed again. Without a data-section CRC (writers that do not store one) each chunk's CRC
    is checked when the chunk is read."""

    def __init__(self, path: Path, *, recover: bool, validate_crcs: bool):
        self.path = path
        self.recover = recover
        self.validate_crcs = validate_crcs
        #: check each chunk's CRC when it is read (off once the data section's CRC was verified)
        self.chunk_crcs = validate_crcs
        self.problems: list[str] = []
        self._scan_recovery: RecoveryInfo | None = None
        self.damaged: list[str] = []
        self.bad_offsets: set[int] = set()
        try:
            self.size = path.stat().st_size
            self.f = open(path, "rb")
        except OSError as exc:
            raise LogError(path, f"cannot open: {exc.strerror or exc}") from None
        try:
            self._open()
        except BaseException:
            self.f.close()
            raise

    def close(self) -> None:
        self.f.close()

    def _open(self) -> None:
        head = self.f.read(8)
        if head != _MAGIC:
            kind = "empty file" if not head else f"starts with {head[:8]!r}"
            raise NotMcapError(self.path, f"not an MCAP file ({kind}; expected magic {_MAGIC!r})")
        self.f.seek(max(8, self.size - 8))
        tail_ok = self.size >= 16 + 8 and self.f.read(8) == _MAGIC
        summary, why = None, ""
        footer = self._footer() if tail_ok else None
        if tail_ok and footer is None:
            why = "summary unreadable (no footer record before the closing magic)"
        elif tail_ok and self.validate_crcs and not self._summary_crc_ok(footer):
            why = "summary unreadable (CRC mismatch)"
        elif tail_ok:
            try:
                self.f.seek(0)
                reader = SeekingReader(self.f, validate_crcs=False)
                summary = reader.get_summary()
                self.metadata = list(reader.iter_metadata()) if summary is not None else []
                if summary is None:
                    why = "no summary section"
                elif summary.statistics is None:
                    summary, why = None, "summary has no statistics"
                elif not summary.chunk_indexes and summary.statistics.message_count:
                    summary, why = None, "messages are not chunked"
            except Exception as exc:  # noqa: BLE001 - any failure means: summary unusable
                summary, why = None, f"summary unreadable ({type(exc).__name__}: {exc})"
        if summary is not None:
            self.channels = dict(summary.channels)
            self.schemas = dict(summary.schemas)
            self.counts = dict(summary.statistics.channel_message_counts)
            self.entries = [
                _Entry(ci.chunk_start_offset, ci.message_start_time, ci.message_end_time,
                       frozenset(ci.message_index_offsets) or None, _index_count(ci),
                       ci.chunk_length)
                for ci in summary.chunk_indexes]
            if self.validate_crcs:
                self._check_data_section(footer)
            return
        # No usable summary: a valid but unindexed file is scanned without complaint; a damaged
        # or unfinished one only with recover=True.
        damaged = not tail_ok or why.startswith("summary unreadable")
        if damaged and not self.recover:
            n_chunks, end = self._count_complete_chunks()
            if not tail_ok:
                raise TruncatedLogError(
                    self.path, f"truncated or unfinished file (no MCAP footer; {n_chunks} complete "
                               f"chunks, {self.size - end} trailing bytes unreadable); "
                               "open with recover=True to read the complete chunks")
            if why == "summary unreadable (CRC mismatch)":
                raise CrcMismatchError(
                    self.path, f"CRC mismatch in the summary section (from byte "
                               f"{footer.summary_start}: chunk index, channels, statistics); the "
                               "file is damaged (recover=True scans the chunks front to back)")
            raise CorruptLogError(self.path, f"{why}; open with recover=True to scan the "
                                             "chunks front to back")
        if why == "summary unreadable (CRC mismatch)":
            self._damage("summary", "summary section CRC mismatch: the chunks were scanned front "
                                    "to back")
        self._scan(damaged)

    def _footer(self) -> _Footer | None:
        """The footer record before the closing magic, or None if there is none."""
        if self.size < 8 + _FOOTER_SIZE + 8:
            return None
        self.f.seek(self.size - 8 - _FOOTER_SIZE)
        opcode, length, start, offset_start, crc = struct.unpack("<BQQQI", self.f.read(_FOOTER_SIZE))
        if opcode != 0x02 or length != _FOOTER_SIZE - 9:
            return None
        return _Footer(start, offset_start, crc)

    def _summary_crc_ok(self, footer: _Footer) -> bool:
        """Whether the summary (and the footer fields before its CRC) match ``summary_crc``; a
        summary_start outside the file is a mismatch too (the footer itself is damaged)."""
        end = self.size - 8 - _FOOTER_SIZE
        if footer.summary_start == 0:
            return footer.summary_crc == 0 or footer.summary_crc == zlib.crc32(
                struct.pack("<BQQQ", 0x02, _FOOTER_SIZE - 9, 0, footer.summary_offset_start))
        if not 8 <= footer.summary_start <= end:
            return False
        if footer.summary_crc == 0:  # written without CRCs: nothing to check
            return True
        self.f.seek(footer.summary_start)
        crc = zlib.crc32(self.f.read(end - footer.summary_start))
        crc = zlib.crc32(struct.pack("<BQQQ", 0x02, _FOOTER_SIZE - 9, footer.summary_start,
                                     footer.summary_offset_start), crc)
        return crc == footer.summary_crc

    def _check_data_section(self, footer: _Footer) -> None:
        """Verify the data-section CRC of the DataEnd record (if the writer stored one).

        On a mismatch the damage is located with the chunks' own CRCs: a damaged chunk is a
        :class:`CrcMismatchError` naming its offset and topics (``recover``: skipped later); if every
        chunk is right, the damage is in a record outside the chunks (the metadata record, say)."""
        de = (footer.summary_start if footer.summary_start else self.size - 8 - _FOOTER_SIZE)
        de -= _DATA_END_SIZE
        if de < 8:
            return
        self.f.seek(de)
        opcode, length, expected = struct.unpack("<BQI", self.f.read(_DATA_END_SIZE))
        if opcode != 0x0F or length != 4:
            text = f"no DataEnd record at byte {de}, where the footer puts the end of the data section"
            if not self.recover:
                raise CorruptLogError(self.path, f"{text}; the file is damaged (recover=True scans "
                                                 "the chunks front to back)")
            self._damage("summary", f"{text}: the chunks were scanned front to back")
            self._scan(True)
            return
        if expected == 0:  # the writer stored no data-section CRC: check each chunk when read
            return
        self.f.seek(0)
        crc, left = 0, de
        while left > 0:
            piece = self.f.read(min(left, 1 << 20))
            if not piece:
                break
            crc = zlib.crc32(piece, crc)
            left -= len(piece)
        if crc == expected:
            self.chunk_crcs = False  # every chunk is covered by the data-section CRC
            return
        bad = []
        for e in self.entries:
            try:
                self._load(e, crc_check=True, raise_always=True)
            except CorruptLogError as err:
                if not self.recover:
                    raise
                bad.append((e, err))
        for e, err in bad:
            self._bad_chunk(e.offset, err)
        if not bad:
            what = (f"CRC mismatch in the data section (bytes 0-{de}): expected {expected:#010x}, "
                    f"computed {crc:#010x}; every chunk's own CRC is right, so a record outside "
                    "the chunks (header, metadata, schema, channel, message index) is damaged")
            if not self.recover:
                raise CrcMismatchError(self.path, what + " (recover=True reads the file anyway)")
            self._damage("data section", what + "; read anyway (recover)")

    def _damage(self, part: str, text: str) -> None:
        self.damaged.append(part)
        self.problems.append(text)
        logger.warning("%s: %s", self.path, text)

    @property
    def recovery(self) -> RecoveryInfo | None:
        """What was recovered or skipped so far (None: nothing); chunks are read lazily, so the
        count is complete after a full pass (``StrainLog.info()``)."""
        base = self._scan_recovery
        if base is None and not self.bad_offsets and not self.damaged:
            return None
        bad = tuple(sorted(self.bad_offsets))
        if base is None:  # read through the summary: account for the skipped chunks
            skipped = [e for e in self.entries if e.offset in self.bad_offsets]
            known = [e.n_messages for e in skipped]
            lost_msgs = sum(k for k in known if k is not None)
            total = sum(e.n_bytes for e in self.entries)
            span = ((max(e.end for e in self.entries) - min(e.start for e in self.entries)) * 1e-9
                    if self.entries else 0.0)
            lost_bytes = sum(e.n_bytes for e in skipped)
            base = RecoveryInfo(chunks=len(self.entries) - len(skipped),
                                messages=max(sum(self.counts.values()) - lost_msgs, 0),
                                bytes_lost=0,
                                approx_lost_s=lost_bytes * span / total if total else 0.0)
        return dataclasses.replace(base, bad_chunks=len(bad), bad_chunk_offsets=bad,
                                   damaged=tuple(self.damaged))

    def _records(self, stop_at_data_end: bool = True) -> Iterator[tuple[int, int, int]]:
        """(offset, opcode, length) of every complete record after the magic."""
        pos = 8
        self.incomplete_record = 0  # declared size of a record cut by the end of the file
        while pos + 9 <= self.size:
            self.f.seek(pos)
            opcode, length = struct.unpack("<BQ", self.f.read(9))
            if pos + 9 + length > self.size:
                self.incomplete_record = 9 + length if length < 1 << 32 else 0
                return
            yield pos, opcode, length
            pos += 9 + length
            if opcode == 0x02 or (stop_at_data_end and opcode == 0x0F):  # footer / data end
                return

    def _count_complete_chunks(self) -> tuple[int, int]:
        n, end = 0, 8
        for pos, opcode, length in self._records():
            n += opcode == 0x06
            end = pos + 9 + length
        return n, end

    def _scan(self, damaged: bool) -> None:
        """Build channels, counts and the chunk list by reading the file front to back."""
        self.channels, self.schemas, self.counts = {}, {}, {}
        self.metadata, self.entries = [], []
        end, n_chunks, n_msgs, data_bytes = 8, 0, 0, 0
        t_min, t_max = None, None
        for pos, opcode, length in self._records():
            end = pos + 9 + length
            if opcode not in (0x03, 0x04, 0x05, 0x06, 0x0C):
                continue
            body = self.f.read(length)
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == 0x06:
                    records = self._decode_chunk(stream, self.chunk_crcs)
                elif opcode == 0x05:
                    records = [Message.read(stream, length)]
                elif opcode == 0x0C:
                    self.metadata.append(Metadata.read(stream))
                    continue
                else:
                    records = [Schema.read(stream) if opcode == 0x03 else Channel.read(stream)]
            except Exception as exc:  # noqa: BLE001
                err = _chunk_error(self.path, pos, exc, None, opcode)
                if not self.recover:
                    raise err from None
                self._bad_chunk(pos, err, _RECORD_NAMES.get(opcode, "chunk"))
                continue
            ids, start, stop = set(), None, None
            for r in records:
                if isinstance(r, Schema):
                    self.schemas[r.id] = r
                elif isinstance(r, Channel):
                    self.channels[r.id] = r
                elif isinstance(r, Message):
                    ids.add(r.channel_id)
                    self.counts[r.channel_id] = self.counts.get(r.channel_id, 0) + 1
                    n_msgs += 1
                    start = r.log_time if start is None else min(start, r.log_time)
                    stop = r.log_time if stop is None else max(stop, r.log_time)
            if start is not None:
                self.entries.append(_Entry(pos, start, stop, frozenset(ids), len(records), 9 + length))
                t_min = start if t_min is None else min(t_min, start)
                t_max = stop if t_max is None else max(t_max, stop)
                data_bytes += 9 + length
            n_chunks += opcode == 0x06
        if not damaged:
            return
        lost = self.size - end
        span = (t_max - t_min) * 1e-9 if t_max is not None else 0.0
        # what is known to be lost: the incomplete last record (its declared size); whatever the
        # logger never wrote cannot be known
        approx = (max(lost, self.incomplete_record) * span / data_bytes if data_bytes
                  else math.nan)
        self._scan_recovery = RecoveryInfo(chunks=n_chunks, messages=n_msgs, bytes_lost=lost,
                                           approx_lost_s=approx)
        text = (f"recovered {n_msgs} messages from {n_chunks} complete chunks "
                f"(data up to {span:.3f} s after the first message); {lost} bytes at the end "
                f"unreadable (about {approx:.2f} s of data lost)")
        self.problems.append(text)
        logger.warning("%s: %s", self.path, text)

    @staticmethod
    def _decode_chunk(stream: ReadDataStream, crc: bool) -> list:
        """The records of a chunk; a compression or size the format cannot have is refused before
        anything is decompressed (a damaged size must not become a giant allocation)."""
        chunk = Chunk.read(stream)
        if chunk.compression not in ("", "zstd", "lz4"):
            raise ValueError(f"unknown chunk compression {_short(chunk.compression)}")
        if chunk.uncompressed_size > MAX_CHUNK_BYTES:
            raise ValueError(f"chunk declares {chunk.uncompressed_size} uncompressed bytes "
                             f"(more than {MAX_CHUNK_BYTES})")
        if not chunk.compression and chunk.uncompressed_size != len(chunk.data):
            raise ValueError(f"uncompressed chunk declares {chunk.uncompressed_size} bytes but "
                             f"holds {len(chunk.data)}")
        return breakup_chunk(chunk, validate_crc=crc)

    def _bad_chunk(self, offset: int, err: LogError, kind: str = "chunk") -> None:
        """Skip a chunk (recover): remember it, report it and log it once."""
        if offset in self.bad_offsets:
            return
        self.bad_offsets.add(offset)
        what = err.args[0].split(": ", 1)[1] if ": " in err.args[0] else err.args[0]
        text = f"skipped undecodable {kind} at byte {offset}: {what}"
        self.problems.append(text)
        logger.warning("%s: %s", self.path, text)

    def _topics_at(self, offset: int) -> list[str] | None:
        for e in getattr(self, "entries", []):
            if e.offset == offset and e.channel_ids is not None:
                return sorted({self.channels[c].topic for c in e.channel_ids if c in self.channels})
        return None

    def _load(self, e: _Entry, *, crc_check: bool | None = None, raise_always: bool = False) -> list:
        """The records of the chunk (or message) at ``e``; with ``recover`` a chunk that cannot be
        decoded is skipped (reported once), else a :class:`CorruptLogError` naming it."""
        if e.offset in self.bad_offsets:
            return []
        crc = self.chunk_crcs if crc_check is None else crc_check
        try:
            if not 8 <= e.offset <= self.size - 9:
                raise CorruptLogError(self.path, f"chunk index points at byte {e.offset}, outside "
                                                 f"the file ({self.size} bytes)")
            self.f.seek(e.offset)
            opcode, length = struct.unpack("<BQ", self.f.read(9))
            if e.offset + 9 + length > self.size:
                raise CorruptLogError(self.path, f"record at byte {e.offset} declares {length} bytes, "
                                                 "past the end of the file")
            stream = ReadDataStream(io.BytesIO(self.f.read(length)))
            if opcode == 0x05:
                try:
                    return [Message.read(stream, length)]
                except Exception as exc:  # noqa: BLE001
                    raise _chunk_error(self.path, e.offset, exc, self._topics_at(e.offset),
                                       opcode) from None
            if opcode != 0x06:
                raise CorruptLogError(self.path, f"chunk index points at byte {e.offset}, which "
                                                 f"holds record opcode {opcode:#x}, not a chunk")
            try:
                return self._decode_chunk(stream, crc)
            except Exception as exc:  # noqa: BLE001
                raise _chunk_error(self.path, e.offset, exc, self._topics_at(e.offset)) from None
        except CorruptLogError as err:
            if self.recover and not raise_always:
                self._bad_chunk(e.offset, err)
                return []
            raise

    def topic_ids(self, topics: Iterable[str]) -> set[int]:
        topics = set(topics)
        return {cid for cid, ch in self.channels.items() if ch.topic in topics}

    def iter_messages(self, topics: Iterable[str], starting_at: int | None = None,
                      ending_before: int | None = None) -> Iterator[tuple[Channel, Message]]:
        """Messages of ``topics`` in log-time order (file order for equal times)."""
        ids = self.topic_ids(topics)
        entries = sorted(
            (e for e in self.entries
             if (e.channel_ids is None or e.channel_ids & ids)
             and (starting_at is None or e.end >= starting_at)
             and (ending_before is None or e.start < ending_before)),
            key=lambda e: (e.start, e.offset))
        heap: list = []
        seq, i = 0, 0
        while True:
            while i < len(entries) and (not heap or entries[i].start <= heap[0][0]):
                for r in self._load(entries[i]):
                    if (isinstance(r, Message) and r.channel_id in ids
                            and (starting_at is None or r.log_time >= starting_at)
                            and (ending_before is None or r.log_time < ending_before)):
                        heapq.heappush(heap, (r.log_time, seq, r))
                        seq += 1
                i += 1
            if not heap:
                return
            msg = heapq.heappop(heap)[2]
            yield self.channels[msg.channel_id], msg


def _index_count(ci) -> int | None:
    """Messages of a chunk from its summary index: each message index record is 9 + 6 bytes of
    header plus 16 bytes per message (None when the numbers do not add up)."""
    k = len(ci.message_index_offsets)
    n, rest = divmod(ci.message_index_length - 15 * k, 16)
    return n if k and not rest and n >= 0 else None


_RECORD_NAMES = {0x03: "schema", 0x04: "channel", 0x05: "message", 0x0C: "metadata"}


def _chunk_error(path, offset: int, exc: Exception, topics, opcode: int = 0x06) -> CorruptLogError:
    kind = _RECORD_NAMES.get(opcode, "chunk")
    where = f"{kind} record at byte {offset}" if kind != "chunk" else f"chunk at byte {offset}"
    where += f" (topics {', '.join(topics)})" if topics else ""
    if isinstance(exc, CRCValidationError):
        return CrcMismatchError(path, f"CRC mismatch in {where}: expected {exc.expected:#010x}, "
                                      f"computed {exc.actual:#010x}; the data is damaged "
                                      "(recover=True skips the chunk)")
    return CorruptLogError(path, f"cannot decode {where}: {type(exc).__name__}: {_cut(str(exc))} "
                                 f"(recover=True skips the {kind})")


# --------------------------------------------------------------------------------------------
# Message decoding (protobuf or JSON) into plain dicts of numpy arrays
# --------------------------------------------------------------------------------------------
class _Decoded(NamedTuple):
    start_ns: int
    period: float
    n: int
    offsets: np.ndarray | None  # int64 (n,) or None
    fields: dict[str, Any]


def _make_decoder(path, ch: Channel, schema: Schema | None) -> Callable[[bytes], dict]:
    enc = ch.message_encoding
    if enc == "protobuf":
        if schema is None or schema.encoding != "protobuf":
            raise SchemaError(path, f"message encoding 'protobuf' needs a protobuf schema, got "
                                    f"{schema.encoding if schema else 'none'!r}", ch.topic)
        from mcap_protobuf.decoder import DecoderFactory
        try:
            dec = DecoderFactory().decoder_for("protobuf", schema)
        except Exception as exc:  # noqa: BLE001
            raise SchemaError(path, f"schema {schema.name!r} unusable: {exc}", ch.topic) from None
        cache: dict = {}

        def decode_pb(data: bytes) -> dict:
            msg = dec(data)
            spec = cache.get("spec")
            if spec is None:
                spec = cache["spec"] = [(f.name, f.is_repeated) for f in msg.DESCRIPTOR.fields]
            return {name: (np.array(getattr(msg, name)) if rep else getattr(msg, name))
                    for name, rep in spec}

        return decode_pb
    if enc == "json":
        if schema is not None and schema.encoding not in ("jsonschema", ""):
            raise SchemaError(path, f"message encoding 'json' with schema encoding "
                                    f"{schema.encoding!r} (expected 'jsonschema')", ch.topic)

        def decode_json(data: bytes) -> dict:
            obj = json.loads(data)
            if not isinstance(obj, dict):
                raise ValueError("JSON message is not an object")
            out: dict = {}
            for k, v in obj.items():
                if isinstance(v, list):
                    if k == "sample_time_offset_ns":
                        out[k] = np.array([int(x) for x in v], dtype=np.int64)
                    else:
                        out[k] = np.array(v, dtype=np.float64).reshape(-1)
                else:
                    out[k] = v
            return out

        return decode_json
    raise SchemaError(path, f"unsupported message encoding {enc!r} (use 'protobuf' or 'json')",
                      ch.topic)


def _as_block(path, topic: str, d: dict, log_time: int) -> _Decoded:
    """The block header of a decoded message, checked so that nothing later allocates or indexes
    by an unchecked count: ``n_samples`` may not exceed the values the message holds."""

    def bad(what: str) -> SchemaError:
        return SchemaError(path, f"message at log_time {log_time}: {what}", topic)

    try:
        start = int(d.get("start_time_ns") or 0) or int(log_time)
        period = float(d.get("sample_period_s") or 0.0)
        n = int(d.get("n_samples") or 0)
    except (TypeError, ValueError, OverflowError) as exc:
        raise bad(f"bad header field ({exc})") from None
    if n < 0 or start < 0:
        raise bad(f"negative header field (n_samples = {n}, start_time_ns = {start})")
    offs = d.get("sample_time_offset_ns")
    try:
        offs = None if offs is None or len(offs) == 0 else np.asarray(offs, dtype=np.int64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise bad(f"field 'sample_time_offset_ns': {exc}") from None
    if offs is not None and offs.ndim != 1:
        raise bad("field 'sample_time_offset_ns' is not a list of integers")
    arrays = {k: v for k, v in d.items() if isinstance(v, np.ndarray) and k != "sample_time_offset_ns"}
    if n == 0:  # not given: infer
        try:
            if offs is not None:
                n = len(offs)
            elif topic == _STRAIN and "strain" in arrays and d.get("n_gauges"):
                n = len(arrays["strain"]) // int(d["n_gauges"])
            elif (topic == "/truth/element_loads" and "load" in arrays and d.get("n_rows")
                  and d.get("n_balls")):
                n = len(arrays["load"]) // (int(d["n_rows"]) * int(d["n_balls"]))
            elif arrays:
                n = len(next(iter(arrays.values())))
        except (TypeError, ValueError, OverflowError, ZeroDivisionError) as exc:
            raise bad(f"bad count field ({exc})") from None
        n = max(n, 0)
    held = max((v.size for v in arrays.values()), default=0)
    if n > held:
        raise bad(f"field 'n_samples' is {n} but the message holds {held} values")
    if offs is not None and len(offs) != n:
        raise bad(f"field 'sample_time_offset_ns' has {len(offs)} entries for n_samples={n}")
    if offs is None and n > 1 and not (period > 0 and math.isfinite(period)):
        raise bad(f"field 'sample_period_s' must be > 0 (got {period})")
    return _Decoded(start, period, n, offs, d)


def _rel_times(b: _Decoded, t0_ns: int) -> np.ndarray:
    """Sample times [s] from ``t0_ns``. Computed in float64 from the integer difference, so a
    start or offset far from the origin cannot overflow int64 (exact below 2**53 ns, 104 days)."""
    base = float(b.start_ns - t0_ns)
    if b.offsets is not None:
        return (b.offsets.astype(np.float64) + base) * 1e-9
    if b.n == 1:  # one sample: no period needed (0 * NaN would be NaN)
        return np.array([base * 1e-9])
    return base * 1e-9 + np.arange(b.n) * b.period


# --------------------------------------------------------------------------------------------
# Reader results
# --------------------------------------------------------------------------------------------
class StrainBlock(NamedTuple):
    """A contiguous block of strain samples (never spans a gap)."""

    #: Sample times [s] relative to the first strain sample, shape (n,).
    t: np.ndarray
    #: Strain [m/m], shape (n, n_gauges). Masked samples keep their raw value (NaN stays NaN).
    strain: np.ndarray
    #: False where a sample is NaN/inf or saturated, shape (n, n_gauges).
    valid: np.ndarray
    #: Shaft angle interpolated to ``t`` [rad], wrapped to [0, 2 pi); NaN where unknown.
    shaft_angle: np.ndarray
    #: Shaft speed interpolated to ``t`` [rad/s]; NaN where unknown.
    shaft_speed: np.ndarray
    #: False where the shaft is unknown (no shaft sample within SHAFT_MAX_GAP_S), shape (n,).
    shaft_valid: np.ndarray
    #: Duration of missing data before ``t[0]`` [s] (0 when contiguous with the previous block).
    gap_before_s: float
    #: Index of the first sample among all samples yielded (duplicates excluded).
    first_index: int


class TopicBlock(NamedTuple):
    """One message of a topic, decoded to SI arrays."""

    #: Sample times [s] relative to the first strain sample, shape (n,).
    t: np.ndarray
    #: Field name -> array with the sample index leading (``strain``: (n, n_gauges) [m/m];
    #: ``load``: (n, n_rows, n_balls) [N]; others (n,)).
    data: dict[str, np.ndarray]


@dataclass(frozen=True)
class Gap:
    """A stretch without strain samples."""

    #: Time of the last sample before the gap [s].
    t_start_s: float
    #: Time of the first sample after the gap [s].
    t_end_s: float
    #: Samples missing at the nominal rate.
    missing_samples: int


@dataclass(frozen=True)
class TopicInfo:
    name: str
    messages: int
    schema: str
    message_encoding: str


@dataclass
class LogInfo:
    """Summary of a log, from a full streaming pass over ``/strain`` and ``/shaft``."""

    path: str
    topics: list[TopicInfo]
    n_gauges: int
    #: Time samples per gauge (after dropping duplicates).
    n_samples: int
    #: Nominal sample rate [Hz] (metadata, else the first /strain message).
    sample_rate_hz: float
    #: Rate measured from the sample intervals outside gaps [Hz].
    measured_rate_hz: float
    #: ``t_last - t_first + 1 / sample_rate_hz`` [s].
    duration_s: float
    has_truth: bool
    gauges: tuple[Gauge, ...]
    metadata: LogMetadata | None
    #: Absolute time of t = 0 (first strain sample) [ns].
    time_origin_ns: int | None
    gaps: list[Gap]
    #: Masked samples per gauge (NaN/inf or saturated).
    masked_per_gauge: list[int]
    duplicates_dropped: int
    #: Largest |interval - period| outside gaps [s].
    max_jitter_s: float
    recovery: RecoveryInfo | None
    #: Human-readable list of everything unusual.
    problems: list[str]

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["topics"] = [dataclasses.asdict(t) for t in self.topics]
        d["metadata"] = None if self.metadata is None else {
            **{k: v for k, v in dataclasses.asdict(self.metadata).items() if k != "gauges"}}
        return _json_safe(d)


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


@dataclass
class _Stats:
    n_samples: int = 0
    first_t: float | None = None
    last_t: float | None = None
    duplicates: int = 0
    dup_first_t: float | None = None
    backward: int = 0
    backward_first_t: float | None = None
    gaps: list[Gap] = field(default_factory=list)
    masked_nan: np.ndarray | None = None
    masked_sat: np.ndarray | None = None
    n_intervals: int = 0
    sum_intervals: float = 0.0
    max_jitter: float = 0.0
    jitter_out: int = 0
    shaft_invalid: int = 0
    shaft_damaged: int = 0
    dropped_messages: int = 0
    period_mismatch: float | None = None


# --------------------------------------------------------------------------------------------
# Shaft interpolation
# --------------------------------------------------------------------------------------------
class _ShaftTrack:
    """Buffered shaft samples, angle unwrapped with the speed, interpolated to strain times.

    Unwrapping: sample k+1 gets the multiple of 2 pi closest to the prediction
    ``theta_k + (omega_k + omega_k+1) / 2 * dt`` (works for one sample per block).
    Interpolation: cubic Hermite in the angle with the speed as derivative, linear in the speed.
    Within SHAFT_MAX_GAP_S of the first/last sample the angle is extrapolated at constant speed.
    Damaged samples (not finite, |speed| > MAX_SHAFT_SPEED_RAD_S, |angle| > MAX_SHAFT_ANGLE_RAD) are
    dropped and counted: one of them would make every later unwrapped angle NaN or meaningless.
    """

    def __init__(self, max_gap: float):
        self.max_gap = max_gap
        self.t = np.empty(0)
        self.th = np.empty(0)
        self.w = np.empty(0)
        self.dropped = 0
        self.damaged = 0

    @property
    def last_t(self) -> float:
        return self.t[-1] if len(self.t) else -math.inf

    def append(self, t, th, w) -> None:
        t, th, w = (np.asarray(a, dtype=np.float64) for a in (t, th, w))
        with np.errstate(invalid="ignore"):
            sound = (np.isfinite(t) & np.isfinite(th) & np.isfinite(w)
                     & (np.abs(w) <= MAX_SHAFT_SPEED_RAD_S) & (np.abs(th) <= MAX_SHAFT_ANGLE_RAD))
        if not sound.all():
            self.damaged += int((~sound).sum())
            t, th, w = t[sound], th[sound], w[sound]
        keep = t > np.maximum.accumulate(np.concatenate([[self.last_t], t]))[:-1]
        self.dropped += int((~keep).sum())
        t, th, w = t[keep], th[keep], w[keep]
        if not len(t):
            return
        t_prev = np.concatenate([self.t[-1:], t])
        w_prev = np.concatenate([self.w[-1:], w])
        if len(self.t):
            # k_i = k_(i-1) + round((raw_(i-1) + mean speed * dt - raw_i) / 2 pi), with the
            # buffered (already unwrapped) angle as raw_(-1)
            raw_prev = np.concatenate([self.th[-1:], th[:-1]])
            steps = np.round((raw_prev + 0.5 * (w_prev[:-1] + w) * np.diff(t_prev) - th)
                             / _TWO_PI)
            th = th + _TWO_PI * np.cumsum(steps)
        elif len(t) > 1:
            pred = th[:-1] + 0.5 * (w[:-1] + w[1:]) * np.diff(t)
            steps = np.concatenate([[0.0], np.round((pred - th[1:]) / _TWO_PI)])
            th = th + _TWO_PI * np.cumsum(steps)
        self.t = np.concatenate([self.t, t])
        self.th = np.concatenate([self.th, th])
        self.w = np.concatenate([self.w, w])

    def trim(self, t_keep: float) -> None:
        """Forget samples not needed for times >= t_keep."""
        i = max(0, int(np.searchsorted(self.t, t_keep, side="right")) - 1)
        if i:
            self.t, self.th, self.w = self.t[i:], self.th[i:], self.w[i:]

    def evaluate(self, tau: np.ndarray):
        n = len(tau)
        angle = np.full(n, np.nan)
        speed = np.full(n, np.nan)
        if not len(self.t):
            return angle, speed, np.zeros(n, bool)
        ts, th, w = self.t, self.th, self.w
        j = np.searchsorted(ts, tau, side="right") - 1  # ts[j] <= tau
        inside = (j >= 0) & (j < len(ts) - 1)
        jj = np.clip(j, 0, max(len(ts) - 2, 0))
        if len(ts) > 1:
            h = ts[jj + 1] - ts[jj]
            inside &= h <= self.max_gap
            s = np.where(inside, (tau - ts[jj]) / np.where(h > 0, h, 1.0), 0.0)
            s2, s3 = s * s, s * s * s
            a = ((2 * s3 - 3 * s2 + 1) * th[jj] + (s3 - 2 * s2 + s) * h * w[jj]
                 + (-2 * s3 + 3 * s2) * th[jj + 1] + (s3 - s2) * h * w[jj + 1])
            v = (1 - s) * w[jj] + s * w[jj + 1]
            angle = np.where(inside, a, angle)
            speed = np.where(inside, v, speed)
        before = (j < 0) & (ts[0] - tau <= self.max_gap)
        after = (j == len(ts) - 1) & (tau - ts[-1] <= self.max_gap)
        angle = np.where(before, th[0] + w[0] * (tau - ts[0]), angle)
        speed = np.where(before, w[0], speed)
        angle = np.where(after, th[-1] + w[-1] * (tau - ts[-1]), angle)
        speed = np.where(after, w[-1], speed)
        valid = inside | before | after
        return np.mod(angle, _TWO_PI), speed, valid


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------
def open_log(path: str | os.PathLike, *, recover: bool = False, validate_crcs: bool = True,
             require: Iterable[str] = (_STRAIN, _SHAFT), require_metadata: bool = True) -> StrainLog:
    """Open a strain log for streaming.

    Parameters
    ----------
    path : the ``.mcap`` file.
    recover : read a truncated/unfinished file (every complete chunk, front to back), skip chunks
        that fail to decode or fail their CRC, and drop (instead of raising on) messages with a
        wrong gauge count or backward-running time. Everything recovered or dropped is logged,
        listed in ``info().problems`` and counted in ``info().recovery``.
    validate_crcs : check the CRCs (default): the summary's and the data section's when the file
        is opened (the data section covers the metadata record and every chunk), else, for files
        written without a data-section CRC, each chunk's when it is read. A mismatch is a
        :class:`CrcMismatchError` naming the chunk's offset and topics (``recover``: the chunk is
        skipped). ``False`` skips the checks (a damaged number then reads as a number).
    require : topics that must exist (:class:`MissingTopicError`); ``()`` to inspect any file.
    require_metadata : a log without the ``"flexbearing"`` metadata record is a
        :class:`MissingMetadataError` (it cannot be estimated); ``False`` opens it (gauge count
        from the messages, reported in ``info().problems``), as :func:`log_info` does.

    Handling of bad data (documented contract)
    ------------------------------------------
    Every error is one line naming the file (and the topic and field where that applies).

    * not MCAP -> :class:`NotMcapError`; truncated -> :class:`TruncatedLogError` (suggests
      ``recover``); undecodable chunk -> :class:`CorruptLogError`; CRC -> :class:`CrcMismatchError`.
    * metadata record missing -> :class:`MissingMetadataError`; a value of the wrong type or out of
      range (``sample_rate_hz``, ``n_gauges``, ``gauges``, ``saturation_strain``, ``seed``, ...) ->
      :class:`SchemaError` naming the key.
    * a block header that does not fit its arrays (``n_samples``, offsets, period) ->
      :class:`SchemaError`.
    * shaft samples that are not finite, or faster than :data:`MAX_SHAFT_SPEED_RAD_S`, are dropped
      and reported (the neighbouring samples give the angle).
    * wrong gauge count in a ``/strain`` message -> :class:`GaugeCountError` (recover: the message
      is dropped and shows up as a gap).
    * NaN/inf or saturated samples (``|strain| >= saturation_strain``, default
      :data:`DEFAULT_SATURATION_STRAIN`) are kept and masked per gauge in ``valid``.
    * duplicated samples (time within half a period of an already-read sample, same values) are
      dropped with a warning; overlapping samples with *different* values, or times running
      backwards inside a message, raise :class:`TimestampError` (recover: dropped). Messages are
      read in MCAP log-time order, so messages merely stored out of order are reordered.
    * an interval > ``GAP_FACTOR`` x period is a gap: the block is split there, the gap is
      reported in ``info().gaps`` and in ``StrainBlock.gap_before_s``.
    * intervals within ``(1 +- JITTER_TOLERANCE)`` x period are tolerated jitter (maximum
      reported); intervals outside that bound but not gaps are kept and counted as problems.
    """
    return StrainLog(path, recover=recover, validate_crcs=validate_crcs, require=require,
                     require_metadata=require_metadata)


class StrainLog:
    """An open strain log. Use :func:`open_log`. Closes with ``close()`` or a ``with`` block."""

    def __init__(self, path, *, recover: bool = False, validate_crcs: bool = True,
                 require: Iterable[str] = (_STRAIN, _SHAFT), require_metadata: bool = True):
        self.path = Path(path)
        self.recover = recover
        self.require_metadata = require_metadata
        self._src = _Source(self.path, recover=recover, validate_crcs=validate_crcs)
        self._info: LogInfo | None = None
        self._decoders: dict[int, Callable] = {}
        try:
            self._setup(tuple(require))
        except BaseException:
            self._src.close()
            raise

    def __enter__(self) -> StrainLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._src.close()

    # -- setup --------------------------------------------------------------------------------
    def _setup(self, require: tuple[str, ...]) -> None:
        src = self._src
        self.problems: list[str] = []
        present = {ch.topic for cid, ch in src.channels.items() if src.counts.get(cid, 0) > 0}
        for topic in require:
            if topic not in present:
                raise MissingTopicError(self.path, f"required topic {topic} is missing (topics: "
                                                   f"{', '.join(sorted(present)) or 'none'})",
                                        topic)
        for topic in (_STRAIN, _SHAFT):
            if topic not in present and topic not in require:
                self.problems.append(f"missing topic {topic}")
        strain_channels = [ch for ch in src.channels.values() if ch.topic == _STRAIN]
        if len({ch.id for ch in strain_channels}) > 1:
            self.problems.append("several /strain channels; all are read as one stream")
        recs = [m for m in src.metadata if m.name == METADATA_NAME]
        self.metadata: LogMetadata | None = None
        if len(recs) > 1 and any(dict(r.metadata) != dict(recs[0].metadata) for r in recs[1:]):
            raise SchemaError(self.path, f"{len(recs)} different metadata records named "
                                         f"'{METADATA_NAME}'; which one holds is unknown")
        if recs:
            self.metadata = LogMetadata.from_record(recs[0].metadata, self.path)
            if any(math.isnan(g.azimuth_rad) for g in self.metadata.gauges):
                self.problems.append(f"metadata '{METADATA_NAME}' records no gauge positions "
                                     "('gauges'): the layout cannot be checked against the bearing")
        elif self.require_metadata:
            others = sorted({m.name for m in src.metadata})
            raise MissingMetadataError(
                self.path, f"no MCAP metadata record '{METADATA_NAME}' (records: "
                           f"{', '.join(map(repr, others)) or 'none'}): bearing, sample rate and "
                           "gauge layout are unknown; write the log with StrainLogWriter or "
                           "`flexbearing log import`")
        else:
            self.problems.append(f"no '{METADATA_NAME}' metadata record: gauge layout unknown")
        # strain unit: channel metadata 'units' wins; it must agree with the metadata record
        ch_units = {ch.metadata.get("units") for ch in strain_channels} - {None}
        if len(ch_units) > 1:
            raise SchemaError(self.path, f"field 'units': channels disagree ({sorted(ch_units)})",
                              _STRAIN)
        units = ch_units.pop() if ch_units else None
        if self.metadata is not None and units is not None and (
                _strain_factor(units, self.path) != _strain_factor(self.metadata.strain_units,
                                                                   self.path)):
            raise SchemaError(self.path, f"field 'units': channel says {units!r}, metadata "
                                         f"strain_units says {self.metadata.strain_units!r}",
                              _STRAIN)
        if units is None:
            units = self.metadata.strain_units if self.metadata else None
        if units is None:
            units = "m/m"
            self.problems.append("strain unit not given; assumed m/m")
        self.strain_units = units
        self._factor = _strain_factor(units, self.path)
        self.saturation_strain = (self.metadata.saturation_strain if self.metadata
                                  else DEFAULT_SATURATION_STRAIN)
        # time origin and nominal period from the first strain message
        self.time_origin_ns: int | None = None
        self.n_gauges = self.metadata.n_gauges if self.metadata else 0
        first_period = None
        if _STRAIN in present:
            for ch, msg in src.iter_messages([_STRAIN]):
                b = self._decode(ch, msg)
                self.time_origin_ns = b.start_ns + (int(b.offsets[0]) if b.offsets is not None
                                                    else 0)
                first_period = b.period if b.period > 0 and math.isfinite(b.period) else None
                if not self.n_gauges:
                    bad = lambda why: SchemaError(self.path, f"field 'n_gauges': {why}", _STRAIN)  # noqa: E731
                    self.n_gauges = max(_count(b.fields.get("n_gauges"), bad)
                                        or _integer(ch.metadata.get("n_gauges", "0"), bad), 0)
                    held = int(np.size(b.fields.get("strain", [])))
                    if self.n_gauges > max(held, 1):
                        raise bad(f"{self.n_gauges} gauges, but the first message holds {held} values")
                break
        if self.metadata is not None:
            self.period = 1.0 / self.metadata.sample_rate_hz
            if first_period and abs(first_period - self.period) > 1e-6 * self.period:
                self.problems.append(
                    f"/strain sample_period_s {first_period} differs from metadata "
                    f"sample_rate_hz {self.metadata.sample_rate_hz}; using the metadata")
        else:
            self.period = first_period or math.nan

    def _decode(self, ch: Channel, msg: Message) -> _Decoded:
        dec = self._decoders.get(ch.id)
        if dec is None:
            schema = self._src.schemas.get(ch.schema_id) if ch.schema_id else None
            dec = self._decoders[ch.id] = _make_decoder(self.path, ch, schema)
        try:
            d = dec(msg.data)
        except Exception as exc:  # noqa: BLE001
            raise SchemaError(self.path, f"message at log_time {msg.log_time} cannot be decoded "
                                         f"as {ch.message_encoding}: {_cut(str(exc))}",
                              ch.topic) from None
        return _as_block(self.path, ch.topic, d, msg.log_time)

    # -- public API ---------------------------------------------------------------------------
    @property
    def topics(self) -> list[TopicInfo]:
        """Topics with message counts, schema name and encoding."""
        by_topic: dict[str, list] = {}
        for cid, ch in self._src.channels.items():
            schema = self._src.schemas.get(ch.schema_id)
            entry = by_topic.setdefault(ch.topic, [0, schema.name if schema else "",
                                                   ch.message_encoding])
            entry[0] += self._src.counts.get(cid, 0)
        return [TopicInfo(name, n, s, e) for name, (n, s, e) in sorted(by_topic.items())]

    def read_metadata(self) -> dict[str, dict[str, str]]:
        """All MCAP metadata records, name -> string map."""
        return {m.name: dict(m.metadata) for m in self._src.metadata}

    def iter_blocks(self, *, t_start: float | None = None,
                    t_end: float | None = None) -> Iterator[StrainBlock]:
        """Stream strain blocks [m/m] with validity mask and the shaft interpolated to them.

        ``t_start``/``t_end`` [s, relative to the first strain sample] restrict the samples to
        ``t_start <= t < t_end``. Memory stays bounded (a few chunks plus at most
        SHAFT_MAX_GAP_S of pending strain).
        """
        if self.time_origin_ns is None:
            raise MissingTopicError(self.path, "no /strain messages", _STRAIN)
        yield from self._pass(t_start, t_end, _Stats())

    def iter_topic(self, topic: str, *, t_start: float | None = None,
                   t_end: float | None = None) -> Iterator[TopicBlock]:
        """Stream one topic message by message (``/strain`` as raw SI strain, no cleaning)."""
        if topic not in {t.name for t in self.topics}:
            raise MissingTopicError(self.path, f"topic {topic} is not in the file", topic)
        t0 = self.time_origin_ns or 0
        lo = None if t_start is None else t0 + int(math.floor(t_start * 1e9)) - int(2e9)
        hi = None if t_end is None else t0 + int(math.ceil(t_end * 1e9)) + 1
        last = -math.inf
        for ch, msg in self._src.iter_messages([topic], lo, hi):
            b = self._decode(ch, msg)
            data = self._topic_arrays(topic, b, msg.log_time)  # sizes checked before any time array
            t = _rel_times(b, t0)
            keep = t > last
            if t_start is not None:
                keep &= t >= t_start
            if t_end is not None:
                keep &= t < t_end
            if not keep.any():
                continue
            last = max(last, float(t[keep][-1]))
            yield TopicBlock(t[keep], {k: v[keep] for k, v in data.items()})

    def read_topic(self, topic: str, **kw) -> TopicBlock:
        """:meth:`iter_topic` concatenated (holds the whole topic in memory)."""
        blocks = list(self.iter_topic(topic, **kw))
        if not blocks:
            return TopicBlock(np.empty(0), {})
        return TopicBlock(np.concatenate([b.t for b in blocks]),
                          {k: np.concatenate([b.data[k] for b in blocks]) for k in blocks[0].data})

    def info(self) -> LogInfo:
        """Summary and problems (one full streaming pass over /strain and /shaft, cached)."""
        if self._info is not None:
            return self._info
        stats = _Stats()
        if self.time_origin_ns is not None:
            for _ in self._pass(None, None, stats):
                pass
        problems = list(self._src.problems) + list(self.problems) + self._problems_of(stats)
        n = stats.n_samples
        rate = 1.0 / self.period if self.period and math.isfinite(self.period) else math.nan
        duration = (stats.last_t - stats.first_t + self.period) if n else 0.0
        measured = stats.n_intervals / stats.sum_intervals if stats.sum_intervals > 0 else rate
        topics = self.topics
        g = self.n_gauges
        masked = ((stats.masked_nan + stats.masked_sat).tolist()
                  if stats.masked_nan is not None else [0] * g)
        self._info = LogInfo(
            path=str(self.path), topics=topics, n_gauges=g, n_samples=n, sample_rate_hz=rate,
            measured_rate_hz=measured, duration_s=duration,
            has_truth=any(t.name.startswith("/truth/") and t.messages for t in topics),
            gauges=self.metadata.gauges if self.metadata else (), metadata=self.metadata,
            time_origin_ns=self.time_origin_ns, gaps=stats.gaps, masked_per_gauge=masked,
            duplicates_dropped=stats.duplicates, max_jitter_s=stats.max_jitter,
            recovery=self._src.recovery, problems=problems)
        return self._info

    def require_samples(self, n_min: int, purpose: str = "an estimate") -> int:
        """The number of strain samples per gauge (``info().n_samples``), or a one-line
        :class:`TooFewSamplesError` naming the file when it is below ``n_min``.

        The reader accepts a log of any length (``log info`` must show a one-sample log); a
        computation that needs ``n_min`` samples calls this before any work, so that a too short
        log is an error naming the file rather than a traceback or an empty result."""
        info = self.info()
        n = info.n_samples
        if n < n_min:
            raise TooFewSamplesError(
                self.path, f"{n} strain sample{'' if n == 1 else 's'} per gauge "
                           f"({info.duration_s:.6g} s); {purpose} needs at least {n_min}", _STRAIN)
        return n

    # -- internals ----------------------------------------------------------------------------
    def _topic_arrays(self, topic: str, b: _Decoded, log_time: int) -> dict[str, np.ndarray]:
        d, n = b.fields, b.n
        if topic == _STRAIN:
            return {"strain": self._strain_array(b, log_time)[0]}
        if topic == "/truth/element_loads":
            bad = lambda why: SchemaError(self.path, f"message at log_time {log_time}: {why}", topic)  # noqa: E731
            r, k = _count(d.get("n_rows"), bad), _count(d.get("n_balls"), bad)
            try:
                load = np.asarray(d.get("load", []), dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise bad(f"field 'load': {_cut(str(exc))}") from None
            if r < 0 or k < 0 or r * k * n != load.size:
                raise SchemaError(self.path, f"message at log_time {log_time}: field 'load' has "
                                             f"{load.size} values, expected n_samples*n_rows*"
                                             f"n_balls = {n}*{r}*{k}", topic)
            return {"load": load.reshape(n, r, k)}
        out = {}
        names = ([f for f, _, _ in TOPICS[topic].fields] if topic in TOPICS
                 else [k for k, v in d.items() if isinstance(v, np.ndarray)
                       and k != "sample_time_offset_ns"])
        for name in names:
            try:
                v = np.asarray(d.get(name, []), dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise SchemaError(self.path, f"message at log_time {log_time}: field '{name}': "
                                             f"{_cut(str(exc))}", topic) from None
            if v.shape != (n,):
                raise SchemaError(self.path, f"message at log_time {log_time}: field '{name}' "
                                             f"has {v.size} values for n_samples={n}", topic)
            out[name] = v
        return out

    def _strain_array(self, b: _Decoded, log_time: int) -> tuple[np.ndarray, int]:
        d = b.fields
        try:
            x = np.asarray(d.get("strain", []), dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise SchemaError(self.path, f"message at log_time {log_time}: field 'strain': "
                                         f"{_cut(str(exc))}", _STRAIN) from None
        g = _count(d.get("n_gauges"), lambda why: SchemaError(
            self.path, f"message at log_time {log_time}: field 'n_gauges': {why}", _STRAIN)) or self.n_gauges
        if self.n_gauges and g != self.n_gauges:
            raise GaugeCountError(self.path, f"message at log_time {log_time} (t = "
                                             f"{(b.start_ns - (self.time_origin_ns or 0)) * 1e-9:.6f}"
                                             f" s): field 'n_gauges' is {g}, metadata says "
                                             f"{self.n_gauges}", _STRAIN)
        if g <= 0 or x.ndim != 1 or x.size != b.n * g:
            raise SchemaError(self.path, f"message at log_time {log_time}: field 'strain' has "
                                         f"{x.size} values, expected n_samples*n_gauges = "
                                         f"{b.n}*{g}", _STRAIN)
        x = x.reshape(b.n, g)
        if self._factor != 1.0:
            x = x * self._factor
        return x, g

    def _pass(self, t_start, t_end, st: _Stats) -> Iterator[StrainBlock]:
        T = self.period
        t0 = self.time_origin_ns
        g = self.n_gauges
        st.masked_nan = np.zeros(g, np.int64)
        st.masked_sat = np.zeros(g, np.int64)
        shaft = _ShaftTrack(SHAFT_MAX_GAP_S)
        pending: deque = deque()
        prev_t = np.empty(0)
        prev_x = np.empty((0, g))
        index = 0
        margin = int((SHAFT_MAX_GAP_S + 1.0) * 1e9)
        lo = None if t_start is None else t0 + int(math.floor(t_start * 1e9)) - margin
        hi = None if t_end is None else t0 + int(math.ceil(t_end * 1e9)) + margin

        def emit(blk):
            nonlocal index
            t, x, valid, gap_before = blk
            ang, spd, sv = shaft.evaluate(t)
            st.shaft_invalid += int((~sv).sum())
            out = StrainBlock(t, x, valid, ang, spd, sv, gap_before, index)
            index += len(t)
            return out

        def windowed(blocks):
            for blk in blocks:
                t = blk[0]
                keep = np.ones(len(t), bool)
                if t_start is not None:
                    keep &= t >= t_start
                if t_end is not None:
                    keep &= t < t_end
                if keep.all():
                    yield blk
                elif keep.any():
                    yield (t[keep], blk[1][keep], blk[2][keep], blk[3] if keep[0] else 0.0)

        for ch, msg in self._src.iter_messages([_STRAIN, _SHAFT], lo, hi):
            now = (msg.log_time - t0) * 1e-9
            b = self._decode(ch, msg)
            if ch.topic == _SHAFT:
                d = self._topic_arrays(_SHAFT, b, msg.log_time)
                shaft.append(_rel_times(b, t0), d["angle_rad"], d["speed_rad_s"])
            else:
                try:
                    x, _ = self._strain_array(b, msg.log_time)
                except GaugeCountError:
                    if not self.recover:
                        raise
                    st.dropped_messages += 1
                    if st.dropped_messages == 1:
                        logger.warning("%s: /strain: dropping message(s) with a wrong gauge "
                                       "count (first at log_time %d)", self.path, msg.log_time)
                    continue
                t = _rel_times(b, t0)
                if b.period and abs(b.period - T) > 1e-6 * T and b.offsets is None:
                    st.period_mismatch = b.period
                new, prev_t, prev_x = self._clean(t, x, prev_t, prev_x, st, msg.log_time)
                pending.extend(windowed(new))
            while pending and (shaft.last_t >= pending[0][0][-1]
                               or now > pending[0][0][-1] + SHAFT_MAX_GAP_S):
                blk = emit(pending.popleft())
                shaft.trim(blk.t[-1])
                yield blk
            if not pending:
                shaft.trim(now)
        while pending:
            yield emit(pending.popleft())
        if shaft.dropped:
            logger.warning("%s: /shaft: dropped %d duplicated or backward samples", self.path,
                           shaft.dropped)
        st.shaft_damaged = shaft.damaged
        if shaft.damaged:
            logger.warning("%s: /shaft: dropped %d damaged samples (not finite or |speed| > %g rad/s)",
                           self.path, shaft.damaged, MAX_SHAFT_SPEED_RAD_S)

    def _clean(self, t, x, prev_t, prev_x, st: _Stats, log_time):
        """Duplicates, backward time, gaps, jitter and masks for one /strain message.

        Returns the list of contiguous (t, x, valid, gap_before) pieces and the new reference
        block for duplicate detection.
        """
        T = self.period
        # times running backwards inside one message
        if len(t) > 1 and np.any(np.diff(t) <= 0):
            if not self.recover:
                i = int(np.argmax(np.diff(t) <= 0)) + 1
                raise TimestampError(self.path, f"message at log_time {log_time}: sample {i} "
                                                f"(t = {t[i]:.6f} s) is not after sample {i - 1} "
                                                f"(t = {t[i - 1]:.6f} s)", _STRAIN)
            keep = t > np.maximum.accumulate(np.concatenate([[-np.inf], t]))[:-1]
            self._note_backward(st, t[~keep], log_time)
            t, x = t[keep], x[keep]
        # overlap with samples already read
        if st.last_t is not None and len(t):
            over = t <= st.last_t + 0.5 * T
            if over.any():
                to, xo = t[over], x[over]
                j = np.searchsorted(prev_t, to)
                j = np.clip(j, 0, max(len(prev_t) - 1, 0))
                jl = np.clip(j - 1, 0, max(len(prev_t) - 1, 0))
                if len(prev_t):
                    pick = np.where(np.abs(prev_t[jl] - to) < np.abs(prev_t[j] - to), jl, j)
                    is_dup = (np.abs(prev_t[pick] - to) <= 0.25 * T) & np.all(
                        (prev_x[pick] == xo) | (np.isnan(prev_x[pick]) & np.isnan(xo)), axis=1)
                else:
                    is_dup = np.zeros(len(to), bool)
                if is_dup.all():
                    if st.duplicates == 0:
                        logger.warning("%s: /strain: dropping duplicated samples (first at "
                                       "t = %.6f s)", self.path, to[0])
                        st.dup_first_t = float(to[0])
                    st.duplicates += int(over.sum())
                else:
                    if not self.recover:
                        raise TimestampError(
                            self.path, f"message at log_time {log_time}: time goes back from "
                                       f"t = {st.last_t:.6f} s to t = {to[0]:.6f} s with "
                                       "different values (not a duplicate); recover=True drops "
                                       "such samples", _STRAIN)
                    self._note_backward(st, to, log_time)
                t, x = t[~over], x[~over]
        if not len(t):
            return [], prev_t, prev_x
        # intervals: gaps and jitter
        dt = np.diff(t if st.last_t is None else np.concatenate([[st.last_t], t]))
        is_gap = dt > GAP_FACTOR * T
        ok = dt[~is_gap]
        if len(ok):
            st.n_intervals += len(ok)
            st.sum_intervals += float(ok.sum())
            st.max_jitter = max(st.max_jitter, float(np.max(np.abs(ok - T))))
            st.jitter_out += int(np.sum(np.abs(ok - T) > JITTER_TOLERANCE * T))
        # masks
        finite = np.isfinite(x)
        saturated = finite & (np.abs(x) >= self.saturation_strain)
        valid = finite & ~saturated
        st.masked_nan += (~finite).sum(axis=0)
        st.masked_sat += saturated.sum(axis=0)
        # split at gaps
        offset = 0 if st.last_t is None else 1  # dt[k] is the interval before t[k - offset]
        gap_idx = np.flatnonzero(is_gap)
        cuts = [int(k) + 1 - offset for k in gap_idx]
        pieces = []
        bounds = [0] + [c for c in cuts if c > 0] + [len(t)]
        gap_at = {int(k) + 1 - offset: float(dt[k]) for k in gap_idx}
        for a, bnd in zip(bounds[:-1], bounds[1:]):
            if bnd <= a:
                continue
            gap_len = gap_at.get(a, 0.0)
            gap_before = gap_len - T if gap_len else 0.0
            if gap_len:
                before = float(t[a - 1]) if a > 0 else float(st.last_t)
                st.gaps.append(Gap(before, float(t[a]), max(int(round(gap_len / T)) - 1, 1)))
            pieces.append((t[a:bnd], x[a:bnd], valid[a:bnd], gap_before))
        if st.first_t is None:
            st.first_t = float(t[0])
        st.last_t = float(t[-1])
        st.n_samples += len(t)
        return pieces, t, x

    def _note_backward(self, st: _Stats, t, log_time) -> None:
        if not len(t):
            return
        if st.backward == 0:
            st.backward_first_t = float(t[0])
            logger.warning("%s: /strain: dropping samples whose time runs backwards (first at "
                           "log_time %d)", self.path, log_time)
        st.backward += len(t)

    def _problems_of(self, st: _Stats) -> list[str]:
        out = []
        T = self.period
        if st.duplicates:
            out.append(f"/strain: {st.duplicates} duplicated samples dropped (first at "
                       f"t = {st.dup_first_t:.6f} s)")
        if st.backward:
            out.append(f"/strain: {st.backward} samples with backward-running time dropped "
                       f"(first at t = {st.backward_first_t:.6f} s)")
        if st.dropped_messages:
            out.append(f"/strain: {st.dropped_messages} messages with a wrong gauge count "
                       "dropped (they appear as gaps)")
        for gp in st.gaps[:20]:
            out.append(f"/strain: gap of {gp.t_end_s - gp.t_start_s:.6f} s "
                       f"({gp.missing_samples} samples missing) after t = {gp.t_start_s:.6f} s")
        if len(st.gaps) > 20:
            out.append(f"/strain: {len(st.gaps) - 20} more gaps")
        if st.masked_nan is not None:
            for i in range(len(st.masked_nan)):
                nan, sat = int(st.masked_nan[i]), int(st.masked_sat[i])
                if nan or sat:
                    out.append(f"/strain: gauge {i}: {nan + sat} samples masked (NaN/inf: {nan}, "
                               f"saturated |strain| >= {self.saturation_strain:g}: {sat})")
        if st.n_intervals and T and st.max_jitter > 0.01 * T:
            out.append(f"/strain: sample-interval jitter up to {st.max_jitter * 1e6:.1f} us "
                       f"({100 * st.max_jitter / T:.1f} % of the period; tolerated up to "
                       f"{100 * JITTER_TOLERANCE:.0f} %)")
        if st.jitter_out:
            out.append(f"/strain: {st.jitter_out} sample intervals outside +-"
                       f"{100 * JITTER_TOLERANCE:.0f} % of the period (kept, not gaps)")
        if st.period_mismatch is not None:
            out.append(f"/strain: messages with sample_period_s = {st.period_mismatch} differ "
                       f"from the nominal {T}")
        if st.shaft_damaged:
            out.append(f"/shaft: {st.shaft_damaged} damaged samples dropped (angle or speed not "
                       f"finite, |speed| > {MAX_SHAFT_SPEED_RAD_S:g} rad/s or |angle| > "
                       f"{MAX_SHAFT_ANGLE_RAD:g} rad)")
        if st.shaft_invalid:
            out.append(f"/shaft: shaft angle unknown for {st.shaft_invalid} strain samples "
                       f"(no shaft sample within {SHAFT_MAX_GAP_S} s)")
        return out


# --------------------------------------------------------------------------------------------
# Tools
# --------------------------------------------------------------------------------------------
def log_info(path: str | os.PathLike, *, recover: bool = False,
             validate_crcs: bool = True) -> dict:
    """Summary of a log as a JSON-ready dict.

    Keys include ``duration_s``, ``sample_rate_hz``, ``n_gauges``, ``n_samples`` (time samples
    per gauge), ``topics`` (list of ``{name, messages, schema, message_encoding}``),
    ``has_truth``, ``problems`` and everything else of :class:`LogInfo`. Missing ``/strain`` or
    ``/shaft`` is reported in ``problems`` rather than raised.
    """
    with open_log(path, recover=recover, validate_crcs=validate_crcs, require=(),
                  require_metadata=False) as log:
        return log.info().to_dict()


def _csv_columns(topic: str, first: TopicBlock) -> list[str]:
    if topic == _STRAIN:
        return [f"strain_{i}" for i in range(first.data["strain"].shape[1])]
    if topic == "/truth/element_loads":
        _, r, k = first.data["load"].shape
        return [f"row{i}_ball{j}" for i in range(r) for j in range(k)]
    if topic in TOPICS:
        return [col for _, col, _ in TOPICS[topic].fields]
    return list(first.data)


def export_topic_csv(path: str | os.PathLike, topic: str, out_csv: str | os.PathLike, *,
                     recover: bool = False, validate_crcs: bool = True) -> int:
    """Write one topic as CSV (``t_s`` [s from the first strain sample] then the fields, SI).

    ``/truth/loads`` -> ``t_s,Fx,Fy,Fz,Mx,My``; ``/truth/displacement`` -> ``t_s,dx,dy,dz,gx,gy``;
    ``/shaft`` -> ``t_s,angle_rad,speed_rad_s``; ``/truth/cage`` -> ``t_s,angle_rad,rate_rad_s``;
    ``/truth/element_loads`` -> ``t_s,row0_ball0,...``; ``/strain`` -> ``t_s,strain_0,...`` [m/m].
    Written to a temporary file and renamed atomically. Returns the number of rows.
    """
    out = Path(out_csv)
    with open_log(path, recover=recover, validate_crcs=validate_crcs, require=(),
                  require_metadata=False) as log:
        rows = 0
        with AtomicFile(out, "w", newline="", inputs=(path,)) as af:
            f = af.file
            w = csv.writer(f)
            header = None
            for blk in log.iter_topic(topic):
                if header is None:
                    header = ["t_s"] + _csv_columns(topic, blk)
                    w.writerow(header)
                cols = [blk.t[:, None]] + [v.reshape(len(blk.t), -1) for v in blk.data.values()]
                np.savetxt(f, np.hstack(cols), fmt="%.17g", delimiter=",")
                rows += len(blk.t)
            if header is None:
                raise MissingTopicError(path, f"topic {topic} has no messages", topic)
    return rows
