"""``flexbearing inspect``: summarise a Rerun recording (.rrd) headless, or write one entity to CSV."""

from __future__ import annotations

import argparse
import json
import math


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "inspect", help="summarise a Rerun recording (.rrd) without a viewer",
        description="Read the recording OUT.rrd with the Rerun SDK's reader (no viewer, no screen) and print its "
        "entity paths with sample counts, the timelines and their ranges, summary statistics of the load "
        "series and the recording properties; or write the values of one entity as CSV. See "
        "docs/recordings.md.")
    p.add_argument("file", help="recording (.rrd)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout (keys: entities, "
                   "timelines, properties, load_stats, ...)")
    p.add_argument("--entity", metavar="PATH", help="entity path whose values to write (with --csv)")
    p.add_argument("--csv", metavar="FILE", help="write the values of --entity as CSV (atomically)")
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..views._inspect import format_summary, read_recording, summary, write_entity_csv

    if (args.entity is None) != (args.csv is None):
        raise ValueError("--entity and --csv go together: --entity PATH --csv FILE")
    from ..formats._paths import check_paths

    check_paths([("FILE", args.file)], [("--csv", args.csv)])
    rec = read_recording(args.file)
    if args.entity is not None:
        n = write_entity_csv(rec, args.entity, args.csv)
        if not args.json:
            print(f"{args.csv}: {n} rows of {args.entity}")
        else:
            print(json.dumps({"entity": args.entity, "csv": args.csv, "rows": n}))
        return 0
    doc = summary(rec)
    if args.json:
        print(json.dumps(_finite(doc), indent=2))
    else:
        print(format_summary(doc))
    return 0


def _finite(x):
    """JSON-safe: NaN and infinities as null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x
