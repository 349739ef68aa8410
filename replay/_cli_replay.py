"""``flexbearing replay``: stream a strain log through the UKF, write estimates, report accuracy."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
from pathlib import Path

from ._accuracy import LOAD_NAMES


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "replay", help="replay a strain log (MCAP) through the estimator",
        description="Stream the strain log FILE through the bearing UKF (displacement, cage phases, gauge "
        "errors; loads with 1σ). Writes the estimates to MCAP and/or CSV; prints the accuracy after the "
        "burn-in when the log holds truth topics (simulated logs; the estimator never reads them). "
        "Tuning: docs/estimation.md.")
    p.add_argument("file", help="strain log (.mcap)")
    p.add_argument("--estimator", choices=("ukf",), default="ukf", help="estimator (default ukf)")
    p.add_argument("--shapes", type=int, default=None, help="ring shapes M of the flexible model "
                   "(0: rigid; default from the config, 6)")
    p.add_argument("--config", help="TOML config with [ukf] and [replay] tables (docs/estimation.md)")
    p.add_argument("--out", help="estimates as MCAP (written atomically)")
    p.add_argument("--csv", help="estimates as CSV (t_s,Fx,...,sigma_Fx,...,nis,...; written atomically)")
    p.add_argument("--duration", type=float, default=None, help="replay only the first DURATION s")
    p.add_argument("--recover", action="store_true", help="skip damaged chunks of the log (logged)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from . import _progress
    from ._estimates import CsvEstimateWriter, EstimateWriter
    from ._log import open_log
    from ._replay import build_ukf, file_sha256, load_replay_config, replay

    path = Path(args.file)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    cfg = load_replay_config(args.config, args.shapes)
    if args.recover:
        from dataclasses import replace

        cfg = replace(cfg, recover=True)
    ukf = build_ukf(cfg)
    with open_log(path, recover=cfg.recover) as lg:
        t0_ns = lg.info().time_origin_ns or 0
    meta = {"source_log": str(path), "source_sha256": file_sha256(path), "shapes": cfg.ukf.shapes,
            "config": json.dumps(cfg.ukf.to_dict())}
    with contextlib.ExitStack() as stack:
        writers = []
        if args.out:
            writers.append(stack.enter_context(EstimateWriter(
                args.out, n_gauges=ukf.n_gauges, n_rows=ukf.n_rows, metadata=meta, estimator="ukf",
                time_origin_ns=t0_ns)))
        if args.csv:
            writers.append(stack.enter_context(CsvEstimateWriter(args.csv, n_gauges=ukf.n_gauges,
                                                                 n_rows=ukf.n_rows)))
        with _progress.bar(None, f"replay {path.name}", unit="s") as b:
            def prog(done, total):
                b.total = round(total, 2)
                b.n = round(done, 2)
                b.refresh()
            res = replay(path, cfg, ukf=ukf, callbacks=tuple(w.write for w in writers), progress=prog,
                         t_end=args.duration)
    if args.json:
        print(json.dumps(res, indent=2, default=_json_default))
    else:
        print(format_summary(res))
    return 0


def _json_default(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    try:
        return v.item()
    except AttributeError:
        return str(v)


def format_summary(res: dict) -> str:
    """Human-readable summary of :func:`replay`'s result."""
    lines = [f"log:            {res['log']}",
             f"estimator:      {res['estimator']} (M = {res['shapes']})",
             f"samples:        {res['n_samples']} ({res['duration_s']:.3f} s)",
             f"wall time:      {res['wall_s']:.2f} s ({res['realtime_factor']:.1f}x real time, "
             f"{res['us_per_sample']:.1f} us/sample; the filter alone {res['filter_us_per_sample']:.1f} us/sample, "
             f"the rest is reading, acquisition and the first run's compilation)"]
    if res.get("anis") is not None:
        lines.append(f"average NIS:    {res['anis']:.2f} ({res['anis_per_dof']:.2f} per gauge)")
    lines.append(f"gated samples:  {res['gated_samples']}; acquisitions: {res['acquisitions']}")
    if res["masked_gauges"]:
        lines.append("masked gauges:  " + ", ".join(
            f"#{g}: {d['invalid_samples']} invalid, {d['rejected_samples']} rejected"
            for g, d in res["masked_gauges"].items()))
    acc = res.get("accuracy")
    if acc:
        lines.append(f"accuracy after {res['burn_in_s']:.3f} s burn-in (SI: N, N m):")
        lines.append(f"  {'load':<4} {'rmse':>9} {'nrmse':>7} {'bias':>9} {'max_abs':>9} {'cov2σ':>6}")
        for name in LOAD_NAMES:
            a = acc[name]
            if a["rmse"] is None:
                continue
            nr = f"{a['nrmse']:.3f}" if a["nrmse"] is not None else "-"
            lines.append(f"  {name:<4} {a['rmse']:9.1f} {nr:>7} {a['bias']:9.1f} {a['max_abs']:9.1f} "
                         f"{a['coverage_2sigma']:6.3f}")
        if res.get("anees") is not None:
            lines.append(f"ANEES (5 loads; 5 for a consistent filter): {res['anees']:.2f}")
    return "\n".join(lines)
