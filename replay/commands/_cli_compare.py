"""``flexbearing compare``: the UKF and the MHE (and ring-model variants) side by side on strain logs.

Replays every log through every run (estimator × M), prints a table per log and over all logs (RMSE,
normalised RMSE, bias, max error and 2σ coverage per load, ANEES, ANIS, wall time, real-time factor), writes
the tables as Markdown and CSV, plots of the loads against the truth with 2σ bands and error histograms per
log, and with ``--rrd`` one Rerun recording per log with the runs side by side.
"""

from __future__ import annotations

import argparse
import math
import json
from pathlib import Path

from ._bearing_arg import add_bearing_argument, instrumented


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "compare", help="compare the UKF and the MHE (and M variants) on strain logs",
        description="Replay each strain log through the UKF and the MHE (and the --shapes variants) and "
        "compare accuracy against the log's truth, consistency (ANEES, ANIS) and speed. Writes "
        "comparison.md, comparison.csv and per log STEM-loads.png and STEM-errors.png into --out; with "
        "--rrd also STEM.rrd (open with `rerun STEM.rrd`). docs/cli.md.")
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="strain logs (.mcap)")
    p.add_argument("--estimators", default="ukf,mhe",
                   help="comma-separated estimators to run: ukf, mhe (default ukf,mhe)")
    p.add_argument("--shapes", type=int, nargs="+", default=[], metavar="M",
                   help="extra ring-model variants: also run every estimator with M shapes (0: rigid ring); "
                   "the config's M (default 6) always runs")
    p.add_argument("--config", help="TOML config as for replay ([ukf], [mhe], [replay]; docs/estimation.md)")
    p.add_argument("--duration", type=float, default=None, help="replay only the first DURATION s of each log")
    p.add_argument("--out", default="comparison", help="folder for tables and plots (default ./comparison)")
    p.add_argument("--rrd", action="store_true", help="also write one Rerun recording per log, OUT/STEM.rrd")
    p.add_argument("--no-plots", action="store_true", help="write no PNG plots")
    p.add_argument("--jobs", type=int, default=1, help="replay this many logs in parallel processes (default 1)")
    add_bearing_argument(p)
    p.add_argument("--calibration", metavar="CAL.toml",
                   help="gauge calibration of this bearing (flexbearing calibrate --out) applied to every run")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.set_defaults(handler=run)
    return p


def json_default(v):
    """JSON encoder fallback of ``--json`` (:func:`flexbearing.replay.formats._atomic.json_default`, anything else as text)."""
    from ..formats._atomic import json_default as encode

    return encode(v, fallback=str)


def run(args) -> int:
    from ..views._compare import _unique_stems, compare

    est = [e.strip() for e in args.estimators.split(",") if e.strip()]
    out = Path(args.out)
    rrd = None
    if args.rrd:
        rrd = [out / f"{s}.rrd" for s in _unique_stems([Path(f) for f in args.files])]
    from ..formats._paths import check_paths

    check_paths([("FILE", f) for f in args.files] + [("--config", args.config), ("--calibration", args.calibration),
                                                     ("--bearing", args.bearing)],
                [("--rrd", p) for p in (rrd or ())], [("--out", out)])
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration must be a positive number of seconds, got {args.duration}")
    ib = None if args.bearing is None else instrumented(args)
    res = compare(args.files, estimators=est, shapes=args.shapes, config=args.config, duration=args.duration,
                  out_dir=out, plots=not args.no_plots, rrd=rrd, jobs=args.jobs, bearing=ib,
                  calibration=args.calibration)
    if args.json:
        print(json.dumps(res.to_json(), indent=2, default=json_default))
        return 0
    print(res.format_text())
    print(format_outputs(res))
    return 0


def format_outputs(res) -> str:
    """Where the tables, plots and recordings went, one line each."""
    lines = [f"tables: {res.tables['markdown']}, {res.tables['csv']}"] if res.tables else []
    plots = [p for lg in res.logs for p in lg["plots"]]
    if plots:
        lines.append("plots:  " + ", ".join(plots))
    rrds = [lg["rrd"] for lg in res.logs if lg["rrd"]]
    if rrds:
        lines.append("recordings: " + ", ".join(rrds) + f" (open with `rerun {rrds[0]}`)")
    lines.append(f"took {res.wall_s:.1f} s")
    return "\n".join(lines)
