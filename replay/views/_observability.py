"""Observability of a gauge layout: the layout file, the measurement model of its FE gauges, and the rank,
condition number, Cramér–Rao bounds and sign test of :mod:`flexbearing.model` (docs/observability.md) as
the JSON objects that ``flexbearing observability`` prints.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from flexbearing.model import LOAD_NAMES, ball_set, instrumented_hbu3

#: The paper's rig case 1 (Table 6) in this package's sign convention (M_y right-hand rule) [N, N m].
RIG_CASE_1 = np.array([4900.0, -700.0, 0.0, -100.0, -900.0])


#: Azimuth match tolerance between a layout entry and an FE gauge [deg].
_AZ_TOL_DEG = 1e-6


_OUT_OF_SCOPE = ("a layout can only use the FE study's gauge positions; influence functions at other "
                 "positions need a new FE study, which this command does not run")


def _ib(ib):
    return instrumented_hbu3() if ib is None else ib


def fe_gauge_names(fe, ib=None) -> tuple[str, ...]:
    """Names ``row@azimuth_deg`` of the FE study's gauges of ``ib`` (default the built-in HBU3), in the
    study's order."""
    from ..simulator._truth import default_layout_from

    return default_layout_from(fe.gauges, _ib(ib)).names


def read_layout(path, fe, ib=None) -> list[int]:
    """Indices into the FE study's gauges of the layout file ``path`` (TOML, docs/observability.md).

    ``[[gauges]]`` tables with ``azimuth_deg`` (number) and ``row`` (row name). Any gauge that is not
    among the FE study's positions is an error naming the file and the gauge. ``ib``: the instrumented
    bearing of the study (default the built-in HBU3).
    """
    from ..simulator._truth import default_layout_from

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: layout file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from None
    unknown = set(data) - {"gauges"}
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}; expected [[gauges]] tables")
    gauges = data.get("gauges")
    if not isinstance(gauges, list) or not gauges:
        raise ValueError(f"{path}: gauges: at least one [[gauges]] table (azimuth_deg, row) is required")
    ib = _ib(ib)
    layout = default_layout_from(fe.gauges, ib)
    row_names = [r.name for r in ib.bearing.rows]
    fe_az = np.degrees(layout.azimuth) % 360.0
    available = ", ".join(layout.names)
    idx: list[int] = []
    for i, g in enumerate(gauges):
        where = f"{path}: gauges[{i}]"
        if not isinstance(g, dict):
            raise ValueError(f"{where}: must be a table with azimuth_deg and row")
        extra = set(g) - {"azimuth_deg", "row"}
        if extra:
            raise ValueError(f"{where}: unknown key(s) {', '.join(sorted(extra))}; use azimuth_deg and row")
        az, row = g.get("azimuth_deg"), g.get("row")
        if isinstance(az, bool) or not isinstance(az, (int, float)) or not math.isfinite(az):
            raise ValueError(f"{where}.azimuth_deg: a finite number of degrees is required")
        if not isinstance(row, str):
            raise ValueError(f"{where}.row: a row name is required ({', '.join(row_names)})")
        if row not in row_names:
            raise ValueError(f"{where}: gauge {row}@{az:g}: unknown row {row!r}; rows are {', '.join(row_names)}")
        r = row_names.index(row)
        d = np.abs((fe_az - float(az) + 180.0) % 360.0 - 180.0)
        hit = np.flatnonzero((d < _AZ_TOL_DEG) & (layout.row == r))
        if hit.size == 0:
            raise ValueError(f"{where}: gauge {row}@{az:g} is not an FE gauge position (the FE study has "
                             f"{available}); {_OUT_OF_SCOPE}")
        if int(hit[0]) in idx:
            raise ValueError(f"{where}: gauge {row}@{az:g} is listed twice")
        idx.append(int(hit[0]))
    return idx


def layout_measurement(fe, idx, shapes: int, ring=None, ib=None):
    """Measurement model of the FE gauges ``idx`` of ``ib`` (default the built-in HBU3) with its ring model
    (or ``ring``) truncated to ``shapes``."""
    from flexbearing.model import GaugeLayout, StrainMeasurement, StrainModel

    from ..simulator._truth import default_layout_from, ring_model

    ib = _ib(ib)
    full = default_layout_from(fe.gauges, ib)
    i = np.asarray(idx, int)
    sub = GaugeLayout(full.azimuth[i], full.z[i], full.row[i], full.gauge_factor[i],
                      tuple(full.names[k] for k in i))
    ring = ring_model(ib) if ring is None else ring
    if not 0 <= shapes <= ring.M:
        raise ValueError(f"--shapes {shapes}: must be between 0 (rigid) and the ring model's M = {ring.M}")
    sm = StrainModel(fe.strain_azimuth, fe.strain[:, :, i], sub)
    return StrainMeasurement(ball_set(ib.bearing), ring.truncated(shapes), sm)


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def observability_report(fe, idx, loads, *, shapes: int = 6, speed_rpm: float = 1000.0,
                         noise: float = 1e-6, ib=None) -> dict:
    """The result in the JSON schema of docs/observability.md (SI units; inf as null)."""
    from flexbearing.model import observability

    meas = layout_measurement(fe, idx, shapes, ib=ib)
    o = observability(meas, loads, speed_rpm=speed_rpm, noise=noise)
    return {
        "layout": list(meas.strain.layout.names),
        "shapes": int(shapes),
        "model": "flexible" if shapes else "rigid",
        "load": dict(zip(LOAD_NAMES, map(float, loads))),
        "speed_rpm": float(speed_rpm),
        "sample_rate": o.sample_rate,
        "n_phases": o.n_phases,
        "period": o.n_phases / o.sample_rate,
        "noise": o.noise,
        "units": {"delta": ["um", "um", "um", "urad", "urad"], "load": ["N", "N", "N", "N m", "N m"]},
        "singular_values": [float(s) for s in o.singular_values],
        "tolerance": o.tolerance,
        "rank": o.rank,
        "condition_number": _finite(o.condition_number),
        "condition_number_loads": _finite(o.condition_number_loads),
        "crlb": {n: _finite(c) for n, c in zip(LOAD_NAMES, o.crlb_period)},
        "crlb_1s": {n: _finite(c) for n, c in zip(LOAD_NAMES, o.crlb_1s)},
    }


def sign_report(fe, idx, loads, *, shapes: int = 6, speed_rpm: float = 1000.0, noise: float = 1e-6,
                amplitudes=None, ib=None) -> dict:
    """The sign test (:func:`flexbearing.model._observability.sign_separation`) as the JSON object
    ``sign_separation`` of docs/observability.md (SI units; inf as null)."""
    from flexbearing.model import sign_separation

    meas = layout_measurement(fe, idx, shapes, ib=ib)
    s = sign_separation(meas, loads, amplitudes, speed_rpm=speed_rpm, noise=noise)
    per = {}
    for j, n in enumerate(LOAD_NAMES):
        per[n] = {"amplitude": float(s.amplitude[j]), "raw_rms": float(s.raw_rms[j]),
                  "residual_rms": float(s.residual_rms[j]), "change_rms": float(s.change_rms[j]),
                  "samples_to_separate": _finite(s.samples_to_separate[j]),
                  "time_to_separate_s": _finite(s.time_to_separate[j])}
    return {"n_samples": s.n_samples, "row_offsets": list(s.row_offsets), "chi2": s.chi2, "loads": per}
