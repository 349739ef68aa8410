"""Estimate files: what a replay of the UKF/MHE writes (MCAP for Foxglove, CSV for spreadsheets).

The estimators hand over their output block by block as an :class:`EstimateChunk` (n samples, the
sample index leading). :class:`EstimateWriter` stores it as MCAP with protobuf messages, next to
(and on the same clock as) the strain log it came from; :func:`read_estimates` reads it back;
:class:`CsvEstimateWriter` writes the same numbers as one CSV row per sample. The format is
described in ``docs/log-format.md`` (section *Estimate files*).

MCAP layout
-----------
The schema is the file ``flexbearing/estimate/v1/estimate.proto`` (package
``flexbearing.estimate.v1``), stored as a serialized ``FileDescriptorSet`` (schema encoding
``protobuf``) and built at run time like the strain-log schema (:mod:`flexbearing.replay.formats._proto`).
Every message is a block with the strain log's header: ``start_time_ns`` (= MCAP ``log_time`` =
time of the first sample), ``sample_period_s`` (nominal), ``n_samples`` and
``sample_time_offset_ns``, which the writer always fills (estimate times need not be uniform)::

    t_i = (start_time_ns + sample_time_offset_ns[i] - time_origin_ns) * 1e-9   [s]

``time_origin_ns`` (in the metadata record) is the absolute time of the source log's first
``/strain`` sample, so ``t`` is the replay's time axis and the messages line up with the strain log
in Foxglove. One message per topic and written chunk:

=========================  ======================  ================================================
topic                      message                 fields (per sample; arrays row-major)
=========================  ======================  ================================================
``/estimate/loads``        ``LoadsBlock``          ``fx fy fz`` [N], ``mx my`` [N m], ``sigma_fx`` ..
                                                   ``sigma_my`` (1σ, same units)
``/estimate/displacement`` ``DisplacementBlock``   ``dx dy dz`` [m], ``gx gy`` [rad], ``sigma_dx`` ..
                                                   ``sigma_gy``
``/estimate/cage``         ``CageBlock``           ``n_rows``; ``angle_rad`` (n, n_rows) cage phase
                                                   modulo the ball spacing [rad]; ``rate_rad_s``
                                                   (n, n_rows) [rad/s]
``/estimate/innovation``   ``InnovationBlock``     ``n_gauges``; ``nis`` [-] (NaN: no update);
                                                   ``nis_dof``; ``gated``, ``failed`` (0/1);
                                                   ``used``, ``invalid``, ``rejected`` (n, n_gauges)
                                                   0/1
``/estimate/bias``         ``BiasBlock``           ``n_gauges``; ``bias`` (n, n_gauges) [m/m]; only
                                                   when the estimator gives a bias
=========================  ======================  ================================================

Flags are ``uint32`` 0/1 (proto3 packs them; Foxglove plots them). Channel metadata ``units`` is a
JSON object field -> unit as in the strain log; 2-D arrays also carry ``layout``. The MCAP metadata
record ``flexbearing.estimate`` holds ``format`` (``flexbearing.estimate``), ``format_version``,
``estimator``, ``n_gauges``, ``n_rows``, ``time_origin_ns``, ``units`` and the caller's metadata
(strings verbatim, anything else JSON-encoded).

CSV layout
----------
One header line, then one row per sample, SI units, numbers as ``%.17g`` (exact round trip)::

    t_s,Fx,Fy,Fz,Mx,My,sigma_Fx,sigma_Fy,sigma_Fz,sigma_Mx,sigma_My,nis,nis_dof,gated,failed,
    dx,dy,dz,gx,gy,sigma_dx,sigma_dy,sigma_dz,sigma_gx,sigma_gy,cage_0,..,cage_{R-1},
    cage_rate_0,..,cage_rate_{R-1},masked

(one line in the file). ``t_s`` [s], loads [N, N m], displacement [m, rad], cage [rad, rad/s];
``nis`` is ``nan`` without an update; ``nis_dof``, ``gated`` and ``failed`` are integers (0/1
flags); ``masked`` lists the gauges not used in the update, ``;``-joined (``2;5``), empty when all
were used. Invalid, rejected and bias are MCAP only. Every row ends with a line feed, so a file
cut by a crash or a full disk is recognised: :func:`read_estimates_csv` refuses a last row
without one, or any row with another number of fields, naming the file and the line.
"""

from __future__ import annotations

import io
import json
import os
import re
from functools import partial
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from . import _proto
from ._atomic import AtomicFile, AtomicWriter, json_default
from ._log import LogError, _version

__all__ = [
    "CSV_COLUMNS", "CsvEstimateWriter", "EstimateChunk", "EstimateFileError", "EstimateWriter",
    "METADATA_NAME", "TOPICS", "csv_header", "proto_text", "read_estimates", "read_estimates_csv",
]

#: Protobuf package of the estimate messages.
PACKAGE = "flexbearing.estimate.v1"
#: File name of the .proto inside the FileDescriptorSet.
PROTO_FILE = "flexbearing/estimate/v1/estimate.proto"
#: Name of the MCAP metadata record of an estimate file.
METADATA_NAME = "flexbearing.estimate"
#: Value of the metadata key ``format``.
FORMAT_NAME = "flexbearing.estimate"
FORMAT_VERSION = "1"

_F = _proto._F
_D, _U32 = _F.TYPE_DOUBLE, _F.TYPE_UINT32

_LOAD_FIELDS = (("fx", "Fx", "N"), ("fy", "Fy", "N"), ("fz", "Fz", "N"),
                ("mx", "Mx", "N m"), ("my", "My", "N m"))
_DISP_FIELDS = (("dx", "dx", "m"), ("dy", "dy", "m"), ("dz", "dz", "m"),
                ("gx", "gx", "rad"), ("gy", "gy", "rad"))
_LOAD_TEXT = ("Force x", "Force y", "Force z (axial)", "Moment about x", "Moment about y")
_DISP_TEXT = ("Displacement x", "Displacement y", "Displacement z (axial)", "Tilt about x",
              "Tilt about y")


def _five(fields, texts) -> list:
    out = [(f, 10 + i, _D, True, f"{txt} [{u}].") for i, ((f, _, u), txt)
           in enumerate(zip(fields, texts))]
    out += [(f"sigma_{f}", 15 + i, _D, True, f"1-sigma of {f} [{u}].")
            for i, (f, _, u) in enumerate(fields)]
    return out


#: message name -> (comment, data fields (name, number, type, repeated, comment)).
_MESSAGES: dict[str, tuple[str, list[tuple[str, int, int, bool, str]]]] = {
    "LoadsBlock": ("Topic /estimate/loads: estimated bearing loads and their 1-sigma.",
                   _five(_LOAD_FIELDS, _LOAD_TEXT)),
    "DisplacementBlock": ("Topic /estimate/displacement: estimated inner-ring displacement.",
                          _five(_DISP_FIELDS, _DISP_TEXT)),
    "CageBlock": ("Topic /estimate/cage: estimated cage phase and rate per row.", [
        ("n_rows", 10, _U32, False, "Number of rows (columns)."),
        ("angle_rad", 11, _D, True,
         "Row-major (n_samples, n_rows) cage phase modulo the ball spacing [rad]."),
        ("rate_rad_s", 12, _D, True, "Row-major (n_samples, n_rows) cage rate [rad/s]."),
    ]),
    "InnovationBlock": ("Topic /estimate/innovation: measurement update diagnostics.", [
        ("n_gauges", 10, _U32, False, "Number of gauges (columns of the 2-D flags)."),
        ("nis", 11, _D, True, "Normalised innovation squared [-]; NaN when no update."),
        ("nis_dof", 12, _U32, True, "Gauges in the NIS (its chi-square degrees of freedom)."),
        ("gated", 13, _U32, True, "1: the joint NIS gate rejected the sample."),
        ("failed", 14, _U32, True, "1: the update failed or was flagged (solver, fallback)."),
        ("used", 15, _U32, True, "Row-major (n_samples, n_gauges); 1: gauge took part."),
        ("invalid", 16, _U32, True,
         "Row-major (n_samples, n_gauges); 1: masked, the reader marked the sample invalid."),
        ("rejected", 17, _U32, True,
         "Row-major (n_samples, n_gauges); 1: dropped by the per-gauge innovation gate."),
    ]),
    "BiasBlock": ("Topic /estimate/bias: estimated gauge offsets.", [
        ("n_gauges", 10, _U32, False, "Number of gauges (columns)."),
        ("bias", 11, _D, True, "Row-major (n_samples, n_gauges) gauge offset [m/m]."),
    ]),
}

_FDP = _proto.build_file_descriptor_proto(PROTO_FILE, PACKAGE, _MESSAGES)
#: message name -> generated message class.
MESSAGE_CLASSES = _proto.build_message_classes(_FDP)
_FDS_BYTES = _proto.descriptor_set_bytes(_FDP)


def file_descriptor_set_bytes() -> bytes:
    """Serialized ``FileDescriptorSet`` of the estimate schema (MCAP schema data)."""
    return _FDS_BYTES


def proto_text() -> str:
    """The estimate schema as ``.proto`` source."""
    return _proto.render_proto(PACKAGE, _MESSAGES)


_LOADS, _DISP, _CAGE, _INNOV, _BIAS = ("/estimate/loads", "/estimate/displacement",
                                       "/estimate/cage", "/estimate/innovation", "/estimate/bias")
#: topic -> message name (without package). ``/estimate/bias`` is optional.
TOPICS: dict[str, str] = {_LOADS: "LoadsBlock", _DISP: "DisplacementBlock", _CAGE: "CageBlock",
                          _INNOV: "InnovationBlock", _BIAS: "BiasBlock"}
_REQUIRED = (_LOADS, _DISP, _CAGE, _INNOV)
_FLAG_UNIT = "0/1"
#: topic -> channel metadata ``units`` (field -> unit).
_UNITS: dict[str, dict[str, str]] = {
    _LOADS: {**{f: u for f, _, u in _LOAD_FIELDS}, **{f"sigma_{f}": u for f, _, u in _LOAD_FIELDS}},
    _DISP: {**{f: u for f, _, u in _DISP_FIELDS}, **{f"sigma_{f}": u for f, _, u in _DISP_FIELDS}},
    _CAGE: {"angle_rad": "rad", "rate_rad_s": "rad/s"},
    _INNOV: {"nis": "1", "nis_dof": "1", "gated": _FLAG_UNIT, "failed": _FLAG_UNIT,
             "used": _FLAG_UNIT, "invalid": _FLAG_UNIT, "rejected": _FLAG_UNIT},
    _BIAS: {"bias": "m/m"},
}
_LAYOUT = {_CAGE: "row-major (n_samples, n_rows)",
           _INNOV: "used/invalid/rejected row-major (n_samples, n_gauges)",
           _BIAS: "row-major (n_samples, n_gauges)"}


class EstimateFileError(LogError):
    """A file is not a readable estimate file; the message names the file and topic or field."""


# --------------------------------------------------------------------------------------------
# The chunk
# --------------------------------------------------------------------------------------------
class EstimateChunk(NamedTuple):
    """Estimator output for a block of ``n`` samples (sample index leading, SI units).

    ``n_g`` is the number of gauges, ``n_rows`` the number of bearing rows.
    """

    #: (n,) sample times [s] from the source log's first strain sample, strictly increasing.
    t: np.ndarray
    #: (n, 5) estimated loads Fx, Fy, Fz [N], Mx, My [N m].
    loads: np.ndarray
    #: (n, 5) 1σ of ``loads`` [N, N m].
    sigma_loads: np.ndarray
    #: (n, 5) inner-ring displacement dx, dy, dz [m], tilts gx, gy [rad].
    delta: np.ndarray
    #: (n, 5) 1σ of ``delta`` [m, rad].
    sigma_delta: np.ndarray
    #: (n, n_rows) cage phase of each row modulo the ball spacing [rad].
    cage: np.ndarray
    #: (n, n_rows) cage angular rate of each row [rad/s].
    cage_rate: np.ndarray
    #: (n,) normalised innovation squared [-]; NaN when there was no update.
    nis: np.ndarray
    #: (n,) int, gauges in the NIS (degrees of freedom of its χ² distribution).
    nis_dof: np.ndarray
    #: (n,) bool, the joint NIS gate rejected the sample.
    gated: np.ndarray
    #: (n, n_g) bool, gauge took part in the update.
    used: np.ndarray
    #: (n, n_g) bool, gauge masked because the reader marked the sample invalid (NaN/saturated).
    invalid: np.ndarray
    #: (n, n_g) bool, gauge dropped by the per-gauge innovation gate.
    rejected: np.ndarray
    #: (n, n_g) estimated gauge offset [m/m], or None (the estimator has no bias states).
    bias: np.ndarray | None
    #: (n,) bool, the estimator update failed or was flagged (MHE solver failure, UKF fallback).
    failed: np.ndarray
    #: (n, n_g) measured strain of the source log [m/m], NaN where the reader marked it invalid; or None.
    #: Not written to the estimate files (the log has it); for recordings.
    strain: np.ndarray | None = None
    #: (n, n_g) gauge strain predicted by the estimator's model at its estimate, gauge offset included
    #: [m/m]; or None. Not written to the estimate files; for recordings.
    strain_pred: np.ndarray | None = None
    #: (n, 5, 5) covariance of ``loads`` as reported (the estimator's plus the model-error allowance)
    #: [N², N² m, (N m)²]; or None.
    covariance: np.ndarray | None = None
    #: (n, n_g) innovation of each candidate gauge normalised by its predicted 1σ [-], NaN elsewhere; or
    #: None (the MHE). For consistency tests.
    innovation: np.ndarray | None = None
    #: (n, 5) true loads at ``t`` when the log has ``/truth/loads`` (simulated logs; never read by the
    #: estimators), else None.
    truth: np.ndarray | None = None
    #: (n,) NEES of the loads against ``truth`` (NaN before the burn-in or without truth); or None.
    nees: np.ndarray | None = None


#: EstimateChunk fields -> (kind, trailing shape key); "f" float, "i" int, "b" bool.
_SPEC = {
    "t": ("f", None), "loads": ("f", 5), "sigma_loads": ("f", 5), "delta": ("f", 5),
    "sigma_delta": ("f", 5), "cage": ("f", "n_rows"), "cage_rate": ("f", "n_rows"),
    "nis": ("f", None), "nis_dof": ("i", None), "gated": ("b", None), "used": ("b", "n_g"),
    "invalid": ("b", "n_g"), "rejected": ("b", "n_g"), "bias": ("f", "n_g"), "failed": ("b", None),
}


def _checked(chunk, n_gauges: int, n_rows: int, where) -> dict:
    """The chunk's fields as arrays of the documented shapes and dtypes (ValueError otherwise)."""
    t = np.asarray(chunk.t, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"{where}: EstimateChunk field 't' must have shape (n,), got {t.shape}")
    n = t.shape[0]
    dims = {None: (), 5: (5,), "n_rows": (n_rows,), "n_g": (n_gauges,)}
    out = {}
    for name, (kind, dim) in _SPEC.items():
        value = getattr(chunk, name)
        if value is None:
            if name != "bias":
                raise ValueError(f"{where}: EstimateChunk field '{name}' is None (only 'bias' "
                                 "may be)")
            out[name] = None
            continue
        dtype = {"f": np.float64, "i": np.int64, "b": np.bool_}[kind]
        raw = np.asarray(value)
        if kind == "i" and raw.dtype.kind == "f":
            if not np.all(raw == np.round(raw)):
                raise ValueError(f"{where}: EstimateChunk field '{name}' must hold integers")
        a = raw.astype(dtype, copy=False)
        shape = (n, *dims[dim])
        if a.shape != shape:
            raise ValueError(f"{where}: EstimateChunk field '{name}' must have shape {shape}, "
                             f"got {a.shape}")
        out[name] = a
    if n > 1 and not np.all(np.diff(t) > 0):
        raise ValueError(f"{where}: EstimateChunk field 't' is not strictly increasing")
    if np.any(out["nis_dof"] < 0):
        raise ValueError(f"{where}: EstimateChunk field 'nis_dof' must be >= 0")
    return out


def _not_json(v):
    raise TypeError(f"metadata value of type {type(v).__name__} is not JSON serializable")


def _metadata_record(metadata: dict, estimator: str, n_gauges: int, n_rows: int,
                     time_origin_ns: int) -> dict[str, str]:
    rec = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "estimator": str(estimator),
        "n_gauges": str(n_gauges),
        "n_rows": str(n_rows),
        "time_origin_ns": str(time_origin_ns),
        "time_origin": "first /strain sample of the source log",
        "units": json.dumps({f"{topic}.{f}": u for topic, units in _UNITS.items()
                             for f, u in units.items()}),
    }
    default = partial(json_default, fallback=_not_json)
    extra = {str(k): v if isinstance(v, str) else json.dumps(v, default=default)
             for k, v in metadata.items()}
    clash = set(extra) & set(rec)
    if clash:
        raise ValueError(f"metadata keys clash with format keys of '{METADATA_NAME}': "
                         f"{sorted(clash)}")
    rec.update(extra)
    return rec


def _flags(a: np.ndarray) -> list[int]:
    return a.astype(np.uint32).ravel().tolist()


# --------------------------------------------------------------------------------------------
# MCAP
# --------------------------------------------------------------------------------------------
class EstimateWriter(AtomicWriter):
    """Write estimator output as an MCAP estimate file, atomically.

    The file is written under a temporary name in the target folder and renamed onto ``path`` by
    :meth:`close` (or a clean exit of the ``with`` block). On an exception inside the ``with``
    block, or :meth:`abort`, the temporary file is removed and any file already at ``path`` is
    left untouched. Each :meth:`write` puts one block message per topic into the file.

    Parameters
    ----------
    path
        Target file (``.mcap``).
    n_gauges, n_rows
        Columns of the per-gauge arrays and of the cage arrays.
    metadata
        Extra string map of the ``flexbearing.estimate`` record (source log, configuration, ...);
        values that are not strings are JSON-encoded. Keys must not clash with the format keys.
    estimator
        Estimator name (e.g. ``"ukf"``, ``"mhe"``), stored as ``estimator``.
    time_origin_ns
        Absolute time [ns] of ``t = 0``, i.e. the source log's first strain sample
        (``StrainLog.info().time_origin_ns``), so estimate and strain messages share a clock.
    compression
        ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    sample_period_s
        Nominal period [s] written into each block header; default: the block's mean sample
        interval (readers use the per-sample offsets, which are always written).

    Notes
    -----
    Times are stored as integer nanoseconds: ``t`` reads back exactly when it lies on the
    nanosecond grid (as the strain-log reader's ``ns * 1e-9`` times do), else to 0.5 ns.
    """

    def __init__(self, path: str | os.PathLike, *, n_gauges: int, n_rows: int, metadata: dict,
                 estimator: str, time_origin_ns: int = 0, compression: str = "zstd",
                 sample_period_s: float | None = None):
        self.path = Path(path)
        self.n_gauges, self.n_rows = int(n_gauges), int(n_rows)
        if self.n_gauges < 1 or self.n_rows < 1:
            raise ValueError(f"{self.path}: n_gauges and n_rows must be >= 1")
        self.time_origin_ns = int(time_origin_ns)
        self.sample_period_s = None if sample_period_s is None else float(sample_period_s)
        try:
            comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                    "none": CompressionType.NONE}[compression]
        except KeyError:
            raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', got "
                             f"{compression!r}") from None
        record = _metadata_record(metadata, estimator, self.n_gauges, self.n_rows,
                                  self.time_origin_ns)
        self._closed = False
        self._last_ns: int | None = None
        self._period = 0.0
        self._with_bias: bool | None = None
        self._out = AtomicFile(self.path, "wb")
        try:
            self._writer = Writer(self._out.file, compression=comp, enable_data_crcs=True)
            self._writer.start(profile="", library=f"flexbearing/{_version()}")
            self._writer.add_metadata(METADATA_NAME, record)
            self._schemas: dict[str, int] = {}
            self._channels = {topic: self._channel(topic) for topic in _REQUIRED}
        except BaseException:
            self.abort()
            raise

    def _channel(self, topic: str) -> int:
        name = f"{PACKAGE}.{TOPICS[topic]}"
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(
                name=name, encoding="protobuf", data=_FDS_BYTES)
        meta = {"units": json.dumps(_UNITS[topic])}
        if topic in _LAYOUT:
            meta["layout"] = _LAYOUT[topic]
        if topic in (_INNOV, _BIAS):
            meta["n_gauges"] = str(self.n_gauges)
        if topic == _CAGE:
            meta["n_rows"] = str(self.n_rows)
        return self._writer.register_channel(topic=topic, message_encoding="protobuf",
                                             schema_id=self._schemas[name], metadata=meta)

    def _finish(self) -> None:
        self._writer.finish()

    def write(self, chunk) -> None:
        """Append one chunk (an :class:`EstimateChunk` or any object with its attributes).

        Raises ``ValueError`` naming the file and field for a wrong shape, times not after the
        previous chunk, or a ``bias`` given in some chunks but not in others.
        """
        self._check_open()
        c = _checked(chunk, self.n_gauges, self.n_rows, self.path)
        n = len(c["t"])
        if n == 0:
            return
        with_bias = c["bias"] is not None
        if self._with_bias is None:
            self._with_bias = with_bias
            if with_bias:
                self._channels[_BIAS] = self._channel(_BIAS)
        elif with_bias != self._with_bias:
            raise ValueError(f"{self.path}: EstimateChunk field 'bias' is "
                             f"{'given' if with_bias else 'None'} but was "
                             f"{'given' if self._with_bias else 'None'} in earlier chunks")
        times_ns = self.time_origin_ns + np.round(c["t"] * 1e9).astype(np.int64)
        if (n > 1 and np.any(np.diff(times_ns) <= 0)) or (
                self._last_ns is not None and times_ns[0] <= self._last_ns):
            raise ValueError(f"{self.path}: EstimateChunk field 't': sample times (to 1 ns) must "
                             "increase strictly, also across chunks")
        if times_ns[0] < 0:
            raise ValueError(f"{self.path}: EstimateChunk field 't': t[0] = {c['t'][0]} s is "
                             f"before the epoch (time_origin_ns = {self.time_origin_ns})")
        start = int(times_ns[0])
        if self.sample_period_s is not None:
            self._period = self.sample_period_s
        elif n > 1:
            self._period = float(c["t"][-1] - c["t"][0]) / (n - 1)
        head = {"start_time_ns": start, "sample_period_s": self._period, "n_samples": n,
                "sample_time_offset_ns": (times_ns - start).tolist()}
        payloads = {
            _LOADS: {**{f: c["loads"][:, i].tolist() for i, (f, _, _) in enumerate(_LOAD_FIELDS)},
                     **{f"sigma_{f}": c["sigma_loads"][:, i].tolist()
                        for i, (f, _, _) in enumerate(_LOAD_FIELDS)}},
            _DISP: {**{f: c["delta"][:, i].tolist() for i, (f, _, _) in enumerate(_DISP_FIELDS)},
                    **{f"sigma_{f}": c["sigma_delta"][:, i].tolist()
                       for i, (f, _, _) in enumerate(_DISP_FIELDS)}},
            _CAGE: {"n_rows": self.n_rows, "angle_rad": c["cage"].ravel().tolist(),
                    "rate_rad_s": c["cage_rate"].ravel().tolist()},
            _INNOV: {"n_gauges": self.n_gauges, "nis": c["nis"].tolist(),
                     "nis_dof": c["nis_dof"].astype(np.uint32).tolist(),
                     "gated": _flags(c["gated"]), "failed": _flags(c["failed"]),
                     "used": _flags(c["used"]), "invalid": _flags(c["invalid"]),
                     "rejected": _flags(c["rejected"])},
        }
        if with_bias:
            payloads[_BIAS] = {"n_gauges": self.n_gauges, "bias": c["bias"].ravel().tolist()}
        for topic, fields in payloads.items():
            msg = MESSAGE_CLASSES[TOPICS[topic]](**head, **fields)
            self._writer.add_message(self._channels[topic], log_time=start, publish_time=start,
                                     data=msg.SerializeToString())
        self._last_ns = int(times_ns[-1])


def read_estimates(path: str | os.PathLike) -> dict:
    """Read an estimate file written by :class:`EstimateWriter` into whole-run arrays.

    Parameters
    ----------
    path
        The ``.mcap`` estimate file.

    Returns
    -------
    dict
        The :class:`EstimateChunk` fields concatenated over the file (``t`` (n,) [s], ``loads``
        (n, 5), ..., bool flags as ``bool``, ``nis_dof`` as ``int64``; ``bias`` is None when the
        file has no ``/estimate/bias``), plus ``metadata``: the ``flexbearing.estimate`` record
        as a string map (the caller's non-string values still JSON-encoded).

    Raises
    ------
    EstimateFileError
        (a ``ValueError``) naming the file, and the topic or field, for a file that is not MCAP,
        has no ``flexbearing.estimate`` record (e.g. a strain log), lacks a topic or does not
        follow the schema.
    """
    path = Path(path)

    def bad(what: str, topic: str | None = None) -> EstimateFileError:
        return EstimateFileError(path, what, topic)

    try:
        f = open(path, "rb")
    except OSError as exc:
        raise bad(f"cannot open: {exc.strerror or exc}") from None
    with f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except Exception as exc:  # noqa: BLE001 - any failure: not a readable MCAP file
            raise bad(f"not a readable MCAP file ({type(exc).__name__}: {exc})") from None
        if summary is None:
            raise bad("MCAP file without summary section (unfinished write?)")
        if METADATA_NAME not in records:
            raise bad(f"not an estimate file: no MCAP metadata record '{METADATA_NAME}' "
                      f"(records: {sorted(records) or 'none'})")
        meta = records[METADATA_NAME]
        try:
            n_g, n_rows = int(meta["n_gauges"]), int(meta["n_rows"])
            origin = int(meta.get("time_origin_ns", "0"))
        except (KeyError, ValueError) as exc:
            raise bad(f"metadata '{METADATA_NAME}': bad or missing key {exc}") from None
        by_topic = {}
        for cid, ch in summary.channels.items():
            if ch.topic not in TOPICS:
                continue
            schema = summary.schemas.get(ch.schema_id)
            want = f"{PACKAGE}.{TOPICS[ch.topic]}"
            if schema is None or schema.name != want or ch.message_encoding != "protobuf":
                raise bad(f"channel has schema {getattr(schema, 'name', None)!r} / encoding "
                          f"{ch.message_encoding!r}, expected {want!r} / 'protobuf'", ch.topic)
            by_topic[ch.topic] = cid
        for topic in _REQUIRED:
            if topic not in by_topic:
                raise bad("topic missing", topic)
        parts: dict[str, dict[str, list]] = {topic: {} for topic in by_topic}
        times: dict[str, list] = {topic: [] for topic in by_topic}
        columns = {"angle_rad": n_rows, "rate_rad_s": n_rows, "used": n_g, "invalid": n_g,
                   "rejected": n_g, "bias": n_g}
        counts = {"n_gauges": n_g, "n_rows": n_rows}
        messages = reader.iter_messages(topics=list(by_topic), log_time_order=True)
        while True:
            try:
                _, ch, msg = next(messages)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001
                raise bad(f"cannot read messages ({type(exc).__name__}: {exc})") from None
            topic = ch.topic
            try:
                m = MESSAGE_CLASSES[TOPICS[topic]].FromString(msg.data)
            except Exception as exc:  # noqa: BLE001
                raise bad(f"message at log_time {msg.log_time} cannot be decoded: {exc}",
                          topic) from None
            n = m.n_samples
            offs = np.array(m.sample_time_offset_ns, dtype=np.int64)
            if offs.size != n:
                raise bad(f"message at log_time {msg.log_time}: field 'sample_time_offset_ns' "
                          f"has {offs.size} values for n_samples={n}", topic)
            times[topic].append(offs + (m.start_time_ns - origin))
            for name, _, ftype, repeated, _ in _MESSAGES[TOPICS[topic]][1]:
                value = getattr(m, name)
                if not repeated:
                    if value != counts[name]:
                        raise bad(f"message at log_time {msg.log_time}: field '{name}' is "
                                  f"{value}, metadata says {counts[name]}", topic)
                    continue
                arr = np.array(value, dtype=np.float64 if ftype == _D else np.int64)
                cols = columns.get(name, 1)
                if arr.size != n * cols:
                    raise bad(f"message at log_time {msg.log_time}: field '{name}' has "
                              f"{arr.size} values, expected n_samples*{cols} = {n * cols}",
                              topic)
                parts[topic].setdefault(name, []).append(
                    arr.reshape(n, cols) if name in columns else arr)

    def cat(topic, name, shape_tail=()):
        chunks = parts[topic].get(name)
        if not chunks:
            return np.empty((0, *shape_tail))
        return np.concatenate(chunks)

    t_ns = {topic: np.concatenate(v) if v else np.empty(0, np.int64) for topic, v in times.items()}
    for topic in by_topic:
        if not np.array_equal(t_ns[topic], t_ns[_LOADS]):
            raise bad(f"sample times differ from those of {_LOADS} "
                      f"({t_ns[topic].size} vs {t_ns[_LOADS].size} samples)", topic)

    def stack(topic, names):
        return np.stack([cat(topic, f) for f in names], axis=1).reshape(-1, len(names))

    lf = [f for f, _, _ in _LOAD_FIELDS]
    df = [f for f, _, _ in _DISP_FIELDS]
    out = {
        "t": t_ns[_LOADS] * 1e-9,
        "loads": stack(_LOADS, lf),
        "sigma_loads": stack(_LOADS, [f"sigma_{f}" for f in lf]),
        "delta": stack(_DISP, df),
        "sigma_delta": stack(_DISP, [f"sigma_{f}" for f in df]),
        "cage": cat(_CAGE, "angle_rad", (n_rows,)),
        "cage_rate": cat(_CAGE, "rate_rad_s", (n_rows,)),
        "nis": cat(_INNOV, "nis"),
        "nis_dof": cat(_INNOV, "nis_dof").astype(np.int64),
        "gated": cat(_INNOV, "gated").astype(bool),
        "used": cat(_INNOV, "used", (n_g,)).astype(bool),
        "invalid": cat(_INNOV, "invalid", (n_g,)).astype(bool),
        "rejected": cat(_INNOV, "rejected", (n_g,)).astype(bool),
        "bias": cat(_BIAS, "bias", (n_g,)) if _BIAS in by_topic else None,
        "failed": cat(_INNOV, "failed").astype(bool),
        "metadata": meta,
    }
    n = out["t"].size
    for key in ("loads", "delta", "sigma_loads", "sigma_delta", "cage", "used"):
        if out[key].shape[0] != n:
            raise bad(f"field for '{key}' has {out[key].shape[0]} samples, the block headers "
                      f"say {n}")
    return out


# --------------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------------
#: The fixed leading columns of the CSV (then cage_*, cage_rate_*, masked).
CSV_COLUMNS = ("t_s", "Fx", "Fy", "Fz", "Mx", "My", "sigma_Fx", "sigma_Fy", "sigma_Fz",
               "sigma_Mx", "sigma_My", "nis", "nis_dof", "gated", "failed", "dx", "dy", "dz",
               "gx", "gy", "sigma_dx", "sigma_dy", "sigma_dz", "sigma_gx", "sigma_gy")


def csv_header(n_rows: int) -> list[str]:
    """Column names of a :class:`CsvEstimateWriter` file with ``n_rows`` bearing rows."""
    return [*CSV_COLUMNS, *(f"cage_{r}" for r in range(n_rows)),
            *(f"cage_rate_{r}" for r in range(n_rows)), "masked"]


class CsvEstimateWriter(AtomicWriter):
    """Write estimator output as CSV, one row per sample, atomically (see the module docstring).

    Same temporary-file protocol as :class:`EstimateWriter`. Each :meth:`write` formats a whole
    chunk at once (one ``str.format`` per row over column lists, the ``masked`` strings looked up
    per distinct mask). Python's float-to-text conversion bounds the speed: about 0.5 µs per
    value, 5e4-9e4 rows/s for two rows (as fast as ``np.savetxt`` on the numeric columns).

    Parameters
    ----------
    path
        Target file (``.csv``).
    n_gauges, n_rows
        Number of gauges and of bearing rows (columns ``cage_0`` .. ``cage_{n_rows-1}``).
    """

    def __init__(self, path: str | os.PathLike, *, n_gauges: int, n_rows: int):
        self.path = Path(path)
        self.n_gauges, self.n_rows = int(n_gauges), int(n_rows)
        if self.n_gauges < 1 or self.n_rows < 1:
            raise ValueError(f"{self.path}: n_gauges and n_rows must be >= 1")
        self.columns = csv_header(self.n_rows)
        n_float = len(self.columns) - 4  # all but nis_dof, gated, failed, masked
        g = "{:.17g},"  # the same text as "%.17g" (tested), one call per row
        self._fmt = g * 12 + "{:d},{:d},{:d}," + g * (n_float - 12) + "{}\n"
        self._bits = (np.int64(1) << np.arange(self.n_gauges, dtype=np.int64)
                      if self.n_gauges <= 62 else None)
        self._masked: dict[int, str] = {}
        self._closed = False
        self._out = AtomicFile(self.path, "w", newline="", encoding="ascii", buffering=1 << 20)
        try:
            self._out.file.write(",".join(self.columns) + "\n")
        except BaseException:
            self.abort()
            raise

    def _masked_strings(self, unused: np.ndarray) -> list[str]:
        if self._bits is None:
            return [";".join(map(str, np.flatnonzero(row))) for row in unused]
        codes = (unused.astype(np.int64) @ self._bits).tolist()
        cache = self._masked
        for code in set(codes) - cache.keys():
            cache[code] = ";".join(str(j) for j in range(self.n_gauges) if code >> j & 1)
        return [cache[c] for c in codes]

    def write(self, chunk) -> None:
        """Append one chunk (an :class:`EstimateChunk` or any object with its attributes)."""
        self._check_open()
        c = _checked(chunk, self.n_gauges, self.n_rows, self.path)
        if not len(c["t"]):
            return
        cols = [c["t"].tolist(), *c["loads"].T.tolist(), *c["sigma_loads"].T.tolist(),
                c["nis"].tolist(), c["nis_dof"].tolist(), c["gated"].tolist(),
                c["failed"].tolist(), *c["delta"].T.tolist(), *c["sigma_delta"].T.tolist(),
                *c["cage"].T.tolist(), *c["cage_rate"].T.tolist(),
                self._masked_strings(~c["used"])]
        self._out.file.write("".join(map(self._fmt.format, *cols)))


_MASKED = re.compile(r"(\d+(;\d+)*)?")
_INT_COLUMNS = ("nis_dof", "gated", "failed")


def read_estimates_csv(path: str | os.PathLike) -> dict:
    """Read a :class:`CsvEstimateWriter` file (``flexbearing replay --csv``), checking every row.

    A row cut by a crash, a kill or a full disk is refused rather than read as an estimate: the
    last line must end with a line feed and every row must have the header's number of fields.

    Returns
    -------
    dict
        ``t`` (n,) [s], ``loads``, ``sigma_loads``, ``delta``, ``sigma_delta`` (n, 5), ``nis`` (n,),
        ``nis_dof`` (n,) int64, ``gated``, ``failed`` (n,) bool, ``cage``, ``cage_rate`` (n, R),
        ``masked`` (list of n strings, the ``;``-joined gauge indices), ``n_rows`` R and
        ``columns`` (the header).

    Raises
    ------
    EstimateFileError
        (a ``ValueError``) naming the file and the line: not UTF-8, no or another header, a row
        with another number of fields, a last row without line end, a value that is not a number
        (or not 0/1 for ``gated``, ``failed``), times not increasing.
    """
    path = Path(path)

    def bad(line: int | None, what: str) -> EstimateFileError:
        return EstimateFileError(path, (f"line {line}: " if line else "") + what)

    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise bad(None, f"cannot open: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise bad(line, f"not UTF-8 text (byte {exc.start}); not an estimate CSV") from None
    if not text:
        raise bad(None, f"empty file, expected the header line {','.join(csv_header(1)[:3])},...")
    lines = text.split("\n")
    if lines[-1] != "":
        n = len(lines)
        fields = lines[-1].count(",") + 1
        raise bad(n, f"the last row is cut ({fields} fields, no line end): the file was not "
                     "written to its end (killed run, full disk?); estimate it again")
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in lines[:-1]]
    header = lines[0].split(",")
    n_rows = sum(1 for h in header if re.fullmatch(r"cage_\d+", h))
    expected = csv_header(max(n_rows, 1))
    if header != expected:
        diff = next((i for i, (a, b) in enumerate(zip(header, expected)) if a != b),
                    min(len(header), len(expected)))
        got = header[diff] if diff < len(header) else "(end of line)"
        want = expected[diff] if diff < len(expected) else "(end of line)"
        raise bad(1, f"not an estimate CSV header: column {diff + 1} is {got!r}, expected {want!r}")
    m = len(header)
    rows = lines[1:]
    for i, row in enumerate(rows):
        k = row.count(",") + 1
        if k != m:
            raise bad(i + 2, f"{k} fields, expected {m} (a cut or damaged row)")
    n = len(rows)
    numeric = m - 1  # all but 'masked'
    if n:
        try:
            values = np.loadtxt(io.StringIO("\n".join(rows)), delimiter=",", usecols=range(numeric),
                                dtype=np.float64, ndmin=2, comments=None)
        except ValueError:
            for i, row in enumerate(rows):
                for name, cell in zip(header, row.split(",")[:numeric]):
                    try:
                        float(cell)
                    except ValueError:
                        raise bad(i + 2, f"column '{name}': not a number: {cell[:40]!r}") from None
            raise bad(None, "cannot parse the numbers") from None  # pragma: no cover - found above
    else:
        values = np.empty((0, numeric))
    col = {name: values[:, j] for j, name in enumerate(header[:numeric])}
    for name in _INT_COLUMNS:
        v = col[name]
        ok = np.isfinite(v) & (v == np.round(v)) & (v >= 0)
        if name != "nis_dof":
            ok &= v <= 1
        if not ok.all():
            i = int(np.argmin(ok))
            raise bad(i + 2, f"column '{name}': {rows[i].split(',')[header.index(name)]!r} is not "
                             f"{'a count' if name == 'nis_dof' else '0 or 1'}")
    masked = [row.rsplit(",", 1)[1] for row in rows]
    for i, cell in enumerate(masked):
        if not _MASKED.fullmatch(cell):
            raise bad(i + 2, f"column 'masked': {cell[:40]!r} is not ';'-joined gauge indices")
    t = col["t_s"]
    if n > 1 and not np.all(np.diff(t) > 0):
        i = int(np.argmin(np.diff(t) > 0)) + 1
        raise bad(i + 2, f"t_s = {t[i]!r} is not after the previous row's {t[i - 1]!r}")
    lf = [c for _, c, _ in _LOAD_FIELDS]
    dfn = [c for _, c, _ in _DISP_FIELDS]
    stack = (lambda names: np.stack([col[c] for c in names], axis=1) if n
             else np.empty((0, len(names))))
    return {
        "t": t, "loads": stack(lf), "sigma_loads": stack([f"sigma_{c}" for c in lf]),
        "nis": col["nis"], "nis_dof": col["nis_dof"].astype(np.int64),
        "gated": col["gated"].astype(bool), "failed": col["failed"].astype(bool),
        "delta": stack(dfn), "sigma_delta": stack([f"sigma_{c}" for c in dfn]),
        "cage": stack([f"cage_{r}" for r in range(n_rows)]),
        "cage_rate": stack([f"cage_rate_{r}" for r in range(n_rows)]),
        "masked": masked, "n_rows": n_rows, "columns": header,
    }
