"""``log info`` and ``log export`` subcommands (the main CLI calls :func:`add_subcommand`).

Exit codes: 0 success, 1 the log cannot be read (:class:`~flexbearing.replay.formats._log.LogError`) or
the output cannot be written, 2 usage errors (argparse).
"""

from __future__ import annotations

import argparse
import json
import sys

from ._bearing_arg import add_bearing_argument, instrumented


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    """Register ``log info`` and ``log export`` on an argparse ``subparsers`` object.

    Each leaf parser gets ``handler`` set to its function (``args.handler(args) -> int``).
    """
    log = subparsers.add_parser(
        "log", help="inspect and export strain logs (MCAP)",
        description="Inspect and export flexbearing strain logs (MCAP, see docs/log-format.md).")
    sub = log.add_subparsers(dest="log_command", metavar="{info,export,strip-truth,import}")
    sub.required = True

    info = sub.add_parser(
        "info", help="summarise a log: topics, duration, rate, gauges, problems",
        description="Read a log once, front to back, and print topics with message counts, "
                    "duration, sample rate, gauge layout and every problem found (gaps, "
                    "duplicates, masked samples, jitter, recovered truncation).")
    info.add_argument("file", metavar="FILE", help="strain log (.mcap)")
    info.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    info.add_argument("--recover", action="store_true",
                      help="read a truncated/unfinished or damaged file as far as possible")
    info.add_argument("--validate-crcs", action="store_true",
                      help="check every chunk CRC (the default now; kept for scripts)")
    info.add_argument("--no-crc-check", action="store_true", help="do not check the CRCs (faster on huge logs)")
    add_bearing_argument(info)
    info.set_defaults(handler=cmd_log_info)

    export = sub.add_parser(
        "export", help="write one topic as CSV",
        description="Write one topic as CSV: t_s (seconds from the first strain sample) and the "
                    "topic's fields in SI units, e.g. /truth/loads -> t_s,Fx,Fy,Fz,Mx,My. "
                    "The CSV is written to a temporary file and renamed when complete.")
    export.add_argument("file", metavar="FILE", help="strain log (.mcap)")
    export.add_argument("--topic", required=True, metavar="T",
                        help="topic, e.g. /truth/loads, /truth/displacement, /shaft, /strain")
    export.add_argument("--csv", required=True, metavar="OUT", help="output CSV path")
    export.add_argument("--recover", action="store_true",
                        help="read a truncated/unfinished or damaged file as far as possible")
    export.set_defaults(handler=cmd_log_export)

    strip = sub.add_parser(
        "strip-truth", help="copy a log without its truth topics (as a real log would be)",
        description="Copy the /strain and /shaft samples and the metadata of a simulated log, without the "
                    "/truth/* topics and the truth record, written atomically: what a real instrumented "
                    "bearing would log. Strain is copied in m/m with the original sample times.")
    strip.add_argument("file", metavar="FILE", help="strain log (.mcap)")
    strip.add_argument("out", metavar="OUT", help="output log (.mcap)")
    strip.set_defaults(handler=cmd_log_strip)

    imp = sub.add_parser(
        "import", help="convert a CSV or ASAM MDF4 file of rig or vehicle data into a strain log",
        description="Convert a CSV file (header 'name [unit]') or an ASAM MDF4 file (.mf4, read with asammdf) "
                    "with the strain gauges, the shaft speed (and angle) and optionally the five known loads into "
                    "the strain-log format (docs/log-format.md), for the gauges of --bearing. Channel names map "
                    "through --map (TOML; default: the quantity and gauge names); every channel's unit is "
                    "checked and converted to SI. Written atomically.")
    imp.add_argument("file", metavar="FILE", help="input: .csv or .mf4")
    imp.add_argument("--out", required=True, metavar="OUT.mcap", help="strain log to write")
    imp.add_argument("--map", metavar="MAP.toml", help="channel map ([channels], [channels.strain], [units])")
    add_bearing_argument(imp)
    imp.add_argument("--json", action="store_true", help="print a JSON summary")
    imp.set_defaults(handler=cmd_log_import)
    return log


def cmd_log_import(args) -> int:
    from ..formats._paths import check_paths
    from ..formats._import import import_log, read_channel_map

    cmap = read_channel_map(args.map) if args.map else None
    check_paths([("FILE", args.file), ("--map", args.map), ("--bearing", getattr(args, "bearing", None))],
                [("--out", args.out)])
    rep = import_log(args.file, args.out, instrumented(args), cmap)
    if args.json:
        print(json.dumps(rep.to_dict(), indent=2))
        return 0
    for w in rep.warnings:
        print(f"flexbearing log import: warning: {w}", file=sys.stderr)
    print(f"wrote {rep.out}: {rep.n_samples} samples of {rep.n_gauges} gauges at {rep.sample_rate_hz:.6g} Hz "
          f"({rep.duration_s:.3f} s) from {rep.format.upper()} {rep.source}"
          + ("; known loads in /truth/loads" if rep.has_loads else ""))
    return 0


def cmd_log_strip(args) -> int:
    from ..formats._log import LogError, StrainLogWriter, open_log
    from ..formats._paths import check_paths

    check_paths([("FILE", args.file)], [("OUT", args.out)])

    try:
        with open_log(args.file) as lg:
            info = lg.info()
            with StrainLogWriter(args.out, lg.metadata, time_origin_ns=info.time_origin_ns or 0) as w:
                for tb in lg.iter_topic("/strain"):
                    w.write_strain(0.0, tb.data["strain"], sample_times_s=tb.t)
                for tb in lg.iter_topic("/shaft"):
                    w.write_shaft(0.0, tb.data["angle_rad"], tb.data["speed_rad_s"], sample_times_s=tb.t)
    except LogError as e:
        print(f"flexbearing log strip-truth: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} without truth topics")
    return 0


def _format_info(d: dict) -> str:
    lines = [f"file:         {d['path']}",
             f"duration:     {d['duration_s']:.3f} s",
             f"sample rate:  {_num(d['sample_rate_hz'])} Hz (measured {_num(d['measured_rate_hz'])} Hz)",
             f"gauges:       {d['n_gauges']}",
             f"samples:      {d['n_samples']} per gauge",
             f"truth:        {'yes' if d['has_truth'] else 'no'}"]
    meta = d.get("metadata")
    if meta:
        lines.append(f"bearing:      {meta.get('bearing', '')}")
        for key in ("scenario", "seed", "truth_model"):
            if meta.get(key) is not None:
                lines.append(f"{key + ':':<13} {meta[key]}")
    lines.append("topics:")
    for t in d["topics"]:
        lines.append(f"  {t['name']:<24} {t['messages']:>8} msgs  {t['schema']} "
                     f"({t['message_encoding']})")
    if d["gauges"]:
        lines.append("gauge layout:  #  azimuth[deg]  row  axial[mm]  GF")
        for i, g in enumerate(d["gauges"]):
            az = g["azimuth_rad"]
            az_deg = "?" if az is None else f"{az * 57.29577951308232:.1f}"
            ax = g["axial_m"]
            ax_mm = "?" if ax is None else f"{ax * 1e3:.2f}"
            lines.append(f"              {i:>2}  {az_deg:>12}  {g['row']:>3}  {ax_mm:>9}  "
                         f"{_num(g['gauge_factor'])}")
    h = d.get("health") or {}
    if h.get("ball_pass_hz") is not None:
        lines.append(f"ball pass:    {h['ball_pass_hz']:.2f} Hz in the strain (prominence {h['prominence']:.0f}); "
                     f"shaft {_num(h.get('shaft_speed_rad_s'))} rad/s")
    issues = list(d["problems"]) + list(h.get("warnings", ()))
    if issues:
        lines.append(f"problems ({len(issues)}):")
        lines.extend(f"  - {p}" for p in issues)
    else:
        lines.append("problems:     none")
    return "\n".join(lines)


def _num(x) -> str:
    return "?" if x is None else f"{x:g}"


def cmd_log_info(args) -> int:
    """Handler of ``log info``."""
    from ..formats._log import LogError, log_info

    try:
        d = log_info(args.file, recover=args.recover, validate_crcs=not args.no_crc_check)
        d["health"] = _health(args)
    except LogError as exc:
        if getattr(args, "json", False):
            print(json.dumps({"error": str(exc), "type": type(exc).__name__}))
        print(f"flexbearing log: error: {exc}", file=sys.stderr)
        return 2
    d["warnings"] = list(d["health"]["warnings"])
    print(json.dumps(d) if args.json else _format_info(d))
    return 0


def _health(args) -> dict:
    """The log's sensor health (replay/formats/_health.py) for ``log info``; the speed check with the bearing of
    ``--bearing``, or the built-in HBU3 when the log says it is one."""
    from flexbearing.model import nominal_cage_ratio

    from ..formats._health import check_health
    from ..formats._log import LogError, open_log

    try:
        return _health_of(args, check_health, open_log, nominal_cage_ratio)
    except LogError as e:  # what the reader said is among the problems already; the health is that it has none
        return {"usable": False, "error": str(e), "warnings": [str(e)]}


def _health_of(args, check_health, open_log, nominal_cage_ratio) -> dict:
    with open_log(args.file, recover=args.recover, validate_crcs=not getattr(args, "no_crc_check", False),
                  require=()) as lg:
        ib = None
        if getattr(args, "bearing", None) is not None:
            ib = instrumented(args)
        elif lg.metadata is not None and lg.metadata.bearing == "HBU3":
            ib = instrumented(args)
        rows = ib.bearing.rows if ib is not None else ()
        rep = check_health(lg, n_balls=tuple(r.n_balls for r in rows) or None,
                           cage_ratio=tuple(nominal_cage_ratio(r) for r in rows) or None)
    out = {"usable": True, **rep.to_dict()}
    out["speed_check"] = ("the ball-pass line against the shaft speed" if ib is not None else
                          "not made: the log is not of the built-in HBU3; give --bearing FILE")
    return out


def cmd_log_export(args) -> int:
    """Handler of ``log export``."""
    from ..formats._log import LogError, export_topic_csv
    from ..formats._paths import check_paths

    check_paths([("FILE", args.file)], [("--csv", args.csv)])

    try:
        rows = export_topic_csv(args.file, args.topic, args.csv, recover=args.recover)
    except (LogError, OSError) as exc:
        print(f"flexbearing log: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {rows} rows of {args.topic} to {args.csv}")
    return 0
