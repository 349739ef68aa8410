"""``flexbearing observability``: rank, condition number and Cramér–Rao bounds of a gauge layout.

The numbers come from :mod:`flexbearing.model._observability` (docs/observability.md); this module reads
the layout file, builds the measurement model from the ring-model FE study and prints the result.
"""

from __future__ import annotations

import argparse
import json
import math
import tomllib
from pathlib import Path

import numpy as np

from flexbearing.model import LOAD_NAMES, EquilibriumError, ball_set, hbu3

from ._cli_solve import loads_vector

#: The paper's rig case 1 (Table 6) in this package's sign convention (M_y right-hand rule) [N, N m].
RIG_CASE_1 = np.array([4900.0, -700.0, 0.0, -100.0, -900.0])
#: Azimuth match tolerance between a layout entry and an FE gauge [deg].
_AZ_TOL_DEG = 1e-6
_OUT_OF_SCOPE = ("a layout can only use the FE study's gauge positions; influence functions at other "
                 "positions need a new FE study, which this command does not run")


def fe_gauge_names(fe) -> tuple[str, ...]:
    """Names ``row@azimuth_deg`` of the FE study's gauges, in the study's order."""
    from ..simulator._truth import default_layout_from

    return default_layout_from(fe.gauges).names


def read_layout(path, fe) -> list[int]:
    """Indices into the FE study's gauges of the layout file ``path`` (TOML, docs/observability.md).

    ``[[gauges]]`` tables with ``azimuth_deg`` (number) and ``row`` (row name). Any gauge that is not
    among the FE study's positions is an error naming the file and the gauge.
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
    layout = default_layout_from(fe.gauges)
    row_names = [r.name for r in hbu3().rows]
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


def layout_measurement(fe, idx, shapes: int, ring=None):
    """Measurement model of the FE gauges ``idx`` with the ring model truncated to ``shapes``."""
    from flexbearing.model import GaugeLayout, StrainMeasurement, StrainModel

    from ..formats._ringfile import default_ring_model
    from ..simulator._truth import default_layout_from

    full = default_layout_from(fe.gauges)
    i = np.asarray(idx, int)
    sub = GaugeLayout(full.azimuth[i], full.z[i], full.row[i], full.gauge_factor[i],
                      tuple(full.names[k] for k in i))
    ring = default_ring_model() if ring is None else ring
    if not 0 <= shapes <= ring.M:
        raise ValueError(f"--shapes {shapes}: must be between 0 (rigid) and the ring model's M = {ring.M}")
    sm = StrainModel(fe.strain_azimuth, fe.strain[:, :, i], sub)
    return StrainMeasurement(ball_set(hbu3()), ring.truncated(shapes), sm)


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def observability_report(fe, idx, loads, *, shapes: int = 6, speed_rpm: float = 1000.0,
                         noise: float = 1e-6) -> dict:
    """The result in the JSON schema of docs/observability.md (SI units; inf as null)."""
    from flexbearing.model import observability

    meas = layout_measurement(fe, idx, shapes)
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
                amplitudes=None) -> dict:
    """The sign test (:func:`flexbearing.model._observability.sign_separation`) as the JSON object
    ``sign_separation`` of docs/observability.md (SI units; inf as null)."""
    from flexbearing.model import sign_separation

    meas = layout_measurement(fe, idx, shapes)
    s = sign_separation(meas, loads, amplitudes, speed_rpm=speed_rpm, noise=noise)
    per = {}
    for j, n in enumerate(LOAD_NAMES):
        per[n] = {"amplitude": float(s.amplitude[j]), "raw_rms": float(s.raw_rms[j]),
                  "residual_rms": float(s.residual_rms[j]), "change_rms": float(s.change_rms[j]),
                  "samples_to_separate": _finite(s.samples_to_separate[j]),
                  "time_to_separate_s": _finite(s.time_to_separate[j])}
    return {"n_samples": s.n_samples, "row_offsets": list(s.row_offsets), "chi2": s.chi2, "loads": per}


def format_signs(sg: dict) -> str:
    """A readable table of :func:`sign_report`."""
    out = ["", f"sign test: F_j = +a against -a, the others as given, over {sg['n_samples']} samples "
           f"(one ball pass at {len(sg['row_offsets'])} relative phase(s) of the row cages)",
           f"{'load':6s} {'a':>8s} {'+a vs -a':>9s} {'residual':>9s} {'+a vs 0':>9s} {'samples to':>11s}",
           f"{'':6s} {'':8s} {'[µε rms]':>9s} {'[µε rms]':>9s} {'[µε rms]':>9s} "
           f"{'chi2 ' + format(sg['chi2'], 'g'):>11s}"]
    for n in LOAD_NAMES:
        d = sg["loads"][n]
        k = d["samples_to_separate"]
        out.append(f"{n:6s} {d['amplitude']:8.0f} {d['raw_rms'] * 1e6:9.2f} {d['residual_rms'] * 1e6:9.2f} "
                   f"{d['change_rms'] * 1e6:9.2f} {'inf' if k is None else format(k, '11.1f'):>11}")
    out.append("'+a vs -a' small against '+a vs 0': the response is nearly even in that load, and a filter "
               "passing through zero can move into the mirror basin; residual (after the least-squares adjustment "
               "of the other four loads and one offset per gauge): how visible the mirror is against noise and "
               "model error (large: the NIS rises and the ambiguity watch fires; about 1 µε: the mirror fits)")
    return "\n".join(out)


def format_report(rep: dict) -> str:
    """A readable table of :func:`observability_report`."""
    L = rep["load"]
    out = [f"gauges ({len(rep['layout'])}): {', '.join(rep['layout'])}",
           f"{rep['model']} model (M = {rep['shapes']}), load "
           + "  ".join(f"{n} {L[n]:g}" for n in LOAD_NAMES) + " [N, N m]",
           f"{rep['speed_rpm']:g} rpm: {rep['n_phases']} samples per ball pass at {rep['sample_rate']:g} Hz "
           f"({rep['period'] * 1e3:.2f} ms), noise {rep['noise'] * 1e6:g} µε per gauge",
           "",
           "Fisher information about δ_D over one ball pass (µm, µrad):",
           "  singular values " + " ".join(f"{s:.3e}" for s in rep["singular_values"]),
           f"  rank {rep['rank']} of 5 (relative tolerance {rep['tolerance']:g}), condition number "
           + (f"{rep['condition_number']:.3e}" if rep["condition_number"] is not None else "inf"),
           "",
           f"{'load':6s} {'CRLB ball pass':>15s} {'CRLB 1 s':>12s}"]
    for n in LOAD_NAMES:
        unit = "N" if n.startswith("F") else "N m"
        a, b = rep["crlb"][n], rep["crlb_1s"][n]
        fa = f"{a:15.3f}" if a is not None else f"{'inf':>15s}"
        fb = f"{b:12.3f}" if b is not None else f"{'inf':>12s}"
        out.append(f"{n:6s} {fa} {fb}  {unit}")
    if rep["rank"] < 5:
        out.append("")
        out.append(f"WARNING: rank {rep['rank']} < 5: this layout does not usefully observe all five loads")
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    from ..simulator._truth import ring_study

    loads = loads_vector(args.load) if args.load else RIG_CASE_1.copy()
    if not args.speed > 0:
        raise ValueError(f"--speed {args.speed:g}: must be > 0 rpm")
    if not args.noise > 0:
        raise ValueError(f"--noise {args.noise:g}: must be > 0 µε")
    fe = ring_study()
    idx = read_layout(args.layout, fe) if args.layout else list(range(fe.gauges.shape[0]))
    try:
        rep = observability_report(fe, idx, loads, shapes=args.shapes, speed_rpm=args.speed,
                                   noise=args.noise * 1e-6)
        if args.signs:
            rep["sign_separation"] = sign_report(fe, idx, loads, shapes=args.shapes, speed_rpm=args.speed,
                                                 noise=args.noise * 1e-6)
    except EquilibriumError as e:
        raise ValueError(str(e)) from None
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(format_report(rep) + ("\n" + format_signs(rep["sign_separation"]) if args.signs else ""))
    return 0


def add_subcommand(sub) -> None:
    p = sub.add_parser(
        "observability",
        help="rank, condition number and Cramér–Rao bounds of the loads for a gauge layout",
        description="Fisher information of the gauge strains about the inner-ring displacement over one "
        "ball-pass period, its rank and condition number (µm, µrad), and the Cramér–Rao bound of each "
        "load for one ball pass and for 1 s of data (docs/observability.md). Default: the FE study's 8 "
        "gauges, the paper's rig case 1, 1000 rpm, 1 µε noise, M = 6.",
    )
    p.add_argument("--layout", metavar="FILE.toml",
                   help="gauges as [[gauges]] tables with azimuth_deg and row, among the FE study's gauge "
                   "positions (default: all of them)")
    p.add_argument("--shapes", type=int, default=6, metavar="M",
                   help="ring shape orders of the flexible model (0 = rigid; default 6)")
    p.add_argument("--load", action="append", metavar="NAME=VALUE",
                   help="a bearing load as in `flexbearing solve` (loads not given are zero); repeatable. "
                   "Without any: the paper's rig case 1, Fx 4900 N, Fy -700 N, Fz 0, Mx -100 N m, My -900 N m")
    p.add_argument("--speed", type=float, default=1000.0, metavar="RPM",
                   help="shaft speed: sets the samples per ball pass at 2 kHz (default 1000 rpm)")
    p.add_argument("--noise", type=float, default=1.0, metavar="MICROSTRAIN",
                   help="white gauge noise per sample, σ [µε] (default 1)")
    p.add_argument("--signs", action="store_true",
                   help="also the sign test: how much the strains of F_j = +a and -a differ, before and after "
                   "adjusting the other loads and the gauge offsets (near-mirror solutions; a few seconds)")
    p.add_argument("--json", action="store_true", help="print one JSON object (docs/observability.md)")
    p.set_defaults(handler=run)
