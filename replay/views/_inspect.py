"""Headless inspection of Rerun recordings (``.rrd``): entities, timelines, properties, load statistics, CSV.

Reads with the Rerun SDK's own reader (``rerun.chunk.RrdReader(path).store()``, the footer's manifest,
then the chunks as Arrow record batches); no viewer, no screen. :func:`read_recording` opens a file once;
:func:`summary` is the ``flexbearing inspect --json`` document; :func:`entity_values` and
:func:`write_entity_csv` give one entity's values.

``summary`` keys (SI units; times in seconds):

* ``file``, ``bytes``: the file and its size [B];
* ``application_id``, ``recording_id``: of the recording read (the first in the file); ``recordings``: all
  of them ({``application_id``, ``recording_id``}); ``blueprints``: number of blueprint stores;
* ``timelines``: name -> {``min``, ``max``, ``kind``}: the range over all temporal data; a duration or
  timestamp timeline in seconds (timestamps since the Unix epoch), a sequence timeline in its integers;
* ``entities``: list of {``path``, ``count``, ``static``, ``components``}, sorted by path, without the
  property entities: ``count`` is the number of distinct times with data on the first timeline (0 for
  static-only entities), ``static`` whether the entity has static data (styles, fixed geometry);
* ``properties``: name -> {field: value} of the recording properties (``RecordingInfo`` among them; a
  one-element list is given as its element);
* ``load_stats``: for every ``Scalars`` entity under ``/loads/`` and ``/truth/``: series name (from the
  entity's ``SeriesLines`` names, else ``scalars[i]``) -> {``n`` finite samples, ``mean``, ``std``,
  ``min``, ``max``, ``rms``} in the series' unit (N, N m, m, rad).
"""

from __future__ import annotations

import csv
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..formats._atomic import AtomicFile

__all__ = ["RecordingError", "Recording", "read_recording", "summary", "entity_values", "write_entity_csv",
           "format_summary"]

_PROPS = "/__properties"
_CONTROL = "rerun.controls.RowId"


class RecordingError(ValueError):
    """A file is not a readable, complete Rerun recording; the message names the file."""

    def __init__(self, path, what: str):
        self.path = str(path)
        super().__init__(f"{path}: {what}")


@dataclass
class Recording:
    """A recording read into memory: its store entry and chunks."""

    #: The .rrd file.
    path: Path
    #: Application and recording id of the store read (the first recording of the file).
    application_id: str
    recording_id: str
    #: All recording stores of the file, (application_id, recording_id).
    recordings: list
    #: Number of blueprint stores in the file.
    blueprints: int
    #: The chunks of the store (``rerun.chunk.Chunk``).
    chunks: list

    def chunks_of(self, entity: str) -> list:
        return [c for c in self.chunks if c.entity_path == entity]


def read_recording(path) -> Recording:
    """Open ``path`` with ``rerun.chunk.RrdReader`` and load its first recording's chunks.

    Raises :class:`RecordingError` (a ``ValueError``) naming the file for a missing file, a file that is
    not an RRD, a truncated file (no footer: the writer did not finish, or bytes are missing), or one
    without a recording store.
    """
    import rerun.chunk as rc

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file")
    if not p.is_file():
        raise RecordingError(p, "not a file")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = rc.RrdReader(p)
            entries = reader.recordings()
            n_bp = len(reader.blueprints())
        except (RuntimeError, ValueError, OSError) as e:
            raise RecordingError(p, f"not a readable Rerun recording ({_short(e)})") from None
    for w in caught:
        if "footer" in str(w.message) or "manifest" in str(w.message):
            raise RecordingError(p, "truncated or unfinished recording: no footer/manifest at the end of the file "
                                    "(the writer did not close it, or bytes are missing); `rerun rrd filter "
                                    "--continue-on-error` salvages the readable part")
    if not entries:
        raise RecordingError(p, "the file holds no recording (only blueprints?)")
    e = entries[0]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            chunks = reader.store(store=e).stream().to_chunks()
    except (RuntimeError, ValueError, OSError) as exc:
        raise RecordingError(p, f"cannot read the chunks of recording {e.recording_id} ({_short(exc)}); "
                                "the file is damaged or truncated") from None
    return Recording(p, e.application_id, e.recording_id, [(r.application_id, r.recording_id) for r in entries],
                     n_bp, chunks)


def _short(e: Exception) -> str:
    s = str(e).strip().splitlines()
    return s[0] if s else type(e).__name__


def _as_recording(rec) -> Recording:
    return rec if isinstance(rec, Recording) else read_recording(rec)


def _components(rb) -> list[str]:
    out = []
    for f in rb.schema:
        md = f.metadata or {}
        if f.name == _CONTROL or md.get(b"rerun:kind") in (b"control", b"index"):
            continue
        out.append(f.name)
    return out


def _index_columns(rb) -> list[str]:
    return [f.name for f in rb.schema if (f.metadata or {}).get(b"rerun:kind") == b"index"]


def _time_values(col) -> tuple[np.ndarray, str]:
    """Index column -> (float values, kind): durations and timestamps in seconds, sequences as numbers."""
    import pyarrow as pa

    t = col.type
    if pa.types.is_duration(t) or pa.types.is_timestamp(t):
        unit = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}[t.unit]
        ints = col.cast(pa.int64()).to_numpy(zero_copy_only=False)
        return ints * unit, "duration" if pa.types.is_duration(t) else "timestamp"
    return col.to_numpy(zero_copy_only=False).astype(float), "sequence"


def _value(v):
    if isinstance(v, list) and len(v) == 1:
        return v[0]
    return v


def _flatten(x) -> list:
    """A nested (list of lists ... of) scalars, flattened depth first."""
    if isinstance(x, (list, tuple)):
        out = []
        for v in x:
            out.extend(_flatten(v))
        return out
    if isinstance(x, dict):
        out = []
        for v in x.values():
            out.extend(_flatten(v))
        return out
    return [x]


def properties(rec) -> dict:
    """Recording properties: name -> {field: value} (``RecordingInfo`` fields without prefix)."""
    rec = _as_recording(rec)
    out: dict[str, dict] = {}
    for c in rec.chunks:
        ep = c.entity_path
        if not (ep == _PROPS or ep.startswith(_PROPS + "/")):
            continue
        rb = c.to_record_batch()
        if rb.num_rows == 0:
            continue
        for name in _components(rb):
            if ep == _PROPS:
                arch, _, field = name.partition(":")
            else:
                arch, field = ep[len(_PROPS) + 1:], name.split(":")[-1]
            val = rb.column(name)[rb.num_rows - 1].as_py()
            out.setdefault(arch, {})[field] = _value(val)
    info = out.get("RecordingInfo")
    if info and "start_time" in info:
        info["start_time_ns"] = info.pop("start_time")
    return out


def summary(rec) -> dict:
    """The ``flexbearing inspect --json`` document (module docstring)."""
    rec = _as_recording(rec)
    timelines: dict[str, dict] = {}
    ents: dict[str, dict] = {}
    times: dict[str, list] = {}
    scalars: dict[str, list] = {}
    names: dict[str, list] = {}
    for c in rec.chunks:
        ep = c.entity_path
        if ep == _PROPS or ep.startswith(_PROPS + "/"):
            continue
        rb = c.to_record_batch()
        e = ents.setdefault(ep, {"path": ep, "count": 0, "static": False, "components": set()})
        comps = _components(rb)
        e["components"].update(comps)
        if c.is_static:
            e["static"] = True
            if "SeriesLines:names" in comps and rb.num_rows:
                names[ep] = rb.column("SeriesLines:names")[rb.num_rows - 1].as_py() or []
            continue
        idx = _index_columns(rb)
        for k, name in enumerate(idx):
            v, kind = _time_values(rb.column(name))
            if not v.size:
                continue
            tl = timelines.setdefault(name, {"min": math.inf, "max": -math.inf, "kind": kind})
            tl["min"] = min(tl["min"], float(v.min()))
            tl["max"] = max(tl["max"], float(v.max()))
            if k == 0:
                times.setdefault(ep, []).append(v)
        if "Scalars:scalars" in comps and (ep.startswith("/loads/") or ep.startswith("/truth/")):
            scalars.setdefault(ep, []).append(_scalar_matrix(rb.column("Scalars:scalars")))
    for ep, vs in times.items():
        ents[ep]["count"] = int(np.unique(np.concatenate(vs)).size)
    stats = {}
    for ep in sorted(scalars):
        mats = [m for m in scalars[ep] if m is not None]
        if not mats or len({m.shape[1] for m in mats}) != 1:
            continue
        m = np.concatenate(mats)
        nm = names.get(ep, [])
        stats[ep] = {(nm[i] if i < len(nm) else f"scalars[{i}]"): _stats(m[:, i]) for i in range(m.shape[1])}
    return {
        "file": str(rec.path), "bytes": rec.path.stat().st_size,
        "application_id": rec.application_id, "recording_id": rec.recording_id,
        "recordings": [{"application_id": a, "recording_id": r} for a, r in rec.recordings],
        "blueprints": rec.blueprints,
        "timelines": timelines,
        "entities": [dict(e, components=sorted(e["components"])) for _, e in sorted(ents.items())],
        "properties": properties(rec),
        "load_stats": stats,
    }


def _scalar_matrix(col) -> np.ndarray | None:
    """A list<double> column with k values per row -> (rows, k); None when the rows differ in length."""
    import pyarrow as pa

    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    off = col.offsets.to_numpy()
    lens = np.diff(off)
    if lens.size == 0:
        return None
    if not np.all(lens == lens[0]) or lens[0] == 0:
        return None
    vals = col.flatten().to_numpy(zero_copy_only=False).astype(float)
    return vals.reshape(lens.size, int(lens[0]))


def _stats(x: np.ndarray) -> dict:
    x = x[np.isfinite(x)]
    if not x.size:
        return {"n": 0, "mean": None, "std": None, "min": None, "max": None, "rms": None}
    return {"n": int(x.size), "mean": float(x.mean()), "std": float(x.std()), "min": float(x.min()),
            "max": float(x.max()), "rms": float(np.sqrt(np.mean(x * x)))}


def entity_values(rec, entity: str) -> tuple[list[str], list[list]]:
    """One entity's values as a table: (column names, rows), one row per time (sorted), static data only if
    the entity has no temporal data.

    Columns: each timeline (``<name>_s`` in seconds for durations and timestamps), then each component,
    flattened: a component with k values per row gives k columns ``<component>[i]`` (``Scalars`` columns
    named by the entity's ``SeriesLines`` names when present), one column when k = 1, and one column of
    ``;``-joined values when the rows differ in length.
    """
    rec = _as_recording(rec)
    entity = "/" + entity.strip("/") if entity.strip("/") else "/"
    chunks = rec.chunks_of(entity)
    if not chunks:
        known = sorted({c.entity_path for c in rec.chunks if not c.entity_path.startswith(_PROPS)})
        close = [k for k in known if entity.strip("/").split("/")[-1] in k][:8]
        raise ValueError(f"{rec.path}: no entity {entity!r}" + (f"; similar: {', '.join(close)}" if close else
                                                                 f"; {len(known)} entities, see `flexbearing inspect`"))
    temporal = [c for c in chunks if not c.is_static]
    use = temporal or chunks
    names = None
    for c in chunks:
        if c.is_static:
            rb = c.to_record_batch()
            if "SeriesLines:names" in rb.schema.names and rb.num_rows:
                names = rb.column("SeriesLines:names")[rb.num_rows - 1].as_py()
    rows: dict[tuple, dict] = {}
    tl_names: list[str] = []
    comp_names: list[str] = []
    for c in use:
        rb = c.to_record_batch()
        idx = _index_columns(rb)
        for n in idx:
            if n not in tl_names:
                tl_names.append(n)
        tv = {n: _time_values(rb.column(n)) for n in idx}
        comps = _components(rb)
        for n in comps:
            if n not in comp_names:
                comp_names.append(n)
        pyc = {n: rb.column(n).to_pylist() for n in comps}
        for i in range(rb.num_rows):
            key = tuple(float(tv[n][0][i]) for n in idx) if idx else (i,)
            r = rows.setdefault(key, {})
            for n in idx:
                r[("t", n)] = float(tv[n][0][i])
            for n in comps:
                r[("c", n)] = _flatten(pyc[n][i]) if pyc[n][i] is not None else []
    kinds = {}
    for c in use:
        rb = c.to_record_batch()
        for n in _index_columns(rb):
            kinds[n] = _time_values(rb.column(n))[1]
    header = [f"{n}_s" if kinds.get(n) in ("duration", "timestamp") else n for n in tl_names]
    order = sorted(rows)
    widths = {}
    for n in comp_names:
        lens = {len(rows[k].get(("c", n), [])) for k in order}
        widths[n] = lens.pop() if len(lens) == 1 else None
    for n in comp_names:
        k = widths[n]
        if k == 1:
            header.append(n)
        elif k is None or k == 0:
            header.append(n)
        else:
            if n == "Scalars:scalars" and names and len(names) == k:
                header.extend(f"{n}[{nm}]" for nm in names)
            else:
                header.extend(f"{n}[{i}]" for i in range(k))
    table = []
    for key in order:
        r = rows[key]
        line = [r.get(("t", n), "") for n in tl_names]
        for n in comp_names:
            v = r.get(("c", n), [])
            k = widths[n]
            if k is None or k == 0:
                line.append(";".join(_cell(x) for x in v))
            else:
                line.extend(v if len(v) == k else [""] * k)
        table.append(line)
    return header, table


def _cell(x) -> str:
    if isinstance(x, float):
        return repr(x)
    return "" if x is None else str(x)


def write_entity_csv(rec, entity: str, csv_path) -> int:
    """Write :func:`entity_values` as CSV (numbers as ``repr``, an exact round trip), atomically; returns
    the number of rows."""
    header, table = entity_values(rec, entity)
    out = Path(csv_path)
    if not out.parent.is_dir():
        raise ValueError(f"{out}: folder {out.parent} does not exist")
    with AtomicFile(out, "w", newline="", inputs=(rec.path,)) as f:
        w = csv.writer(f.file)
        w.writerow(header)
        for line in table:
            w.writerow([_cell(x) for x in line])
    return len(table)


def format_summary(doc: dict, max_entities: int | None = None) -> str:
    """Human-readable text of :func:`summary`."""
    lines = [f"file:          {doc['file']} ({doc['bytes'] / 1e6:.2f} MB)",
             f"recording:     {doc['application_id']} / {doc['recording_id']}"
             + (f" (+{len(doc['recordings']) - 1} more in the file)" if len(doc["recordings"]) > 1 else "")
             + f"; {doc['blueprints']} blueprint(s)"]
    lines.append("timelines:")
    for name, tl in doc["timelines"].items():
        unit = " s" if tl["kind"] in ("duration", "timestamp") else ""
        lines.append(f"  {name:<12} {tl['kind']:<9} {tl['min']:.6g} .. {tl['max']:.6g}{unit}")
    ents = doc["entities"]
    lines.append(f"entities ({len(ents)}; samples = distinct times):")
    for e in ents[:max_entities] if max_entities else ents:
        lines.append(f"  {e['path']:<40} {e['count']:>8}{'  (static)' if e['static'] and not e['count'] else ''}")
    if max_entities and len(ents) > max_entities:
        lines.append(f"  ... {len(ents) - max_entities} more")
    if doc["load_stats"]:
        lines.append("series statistics (SI units):")
        lines.append(f"  {'entity / series':<44} {'n':>7} {'mean':>12} {'std':>11} {'min':>12} {'max':>12}")
        for ep, series in doc["load_stats"].items():
            for nm, st in series.items():
                if st["n"]:
                    lines.append(f"  {ep + ' ' + nm:<44} {st['n']:>7} {st['mean']:>12.5g} {st['std']:>11.4g} "
                                 f"{st['min']:>12.5g} {st['max']:>12.5g}")
    lines.append("properties:")
    for name, fields in doc["properties"].items():
        lines.append(f"  {name}:")
        for k, v in fields.items():
            s = str(v)
            lines.append(f"    {k}: {s if len(s) <= 100 else s[:97] + '...'}")
    return "\n".join(lines)
