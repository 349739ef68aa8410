"""``flexbearing calibrate``: gauge gains, positions and preload from runs with known loads (see
``replay/_calibrate.py`` and docs/calibration.md)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ._bearing_arg import add_bearing_argument, with_bearing


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "calibrate", help="fit the gauges (gain, axial and circumferential place) and the preload to logs "
        "with known loads",
        description="Fit, per gauge, the gain and the axial and circumferential position, and the bearing's "
        "axial interference (preload) deviation, to strain logs whose /truth/loads topic holds the applied "
        "loads (a rig calibration run; `flexbearing simulate --scenario calibration` for a simulated one). "
        "The cage phases come from a UKF replay of each log. Writes a TOML file with a [calibration] table "
        "for `flexbearing replay --calibration FILE`. See docs/calibration.md.")
    p.add_argument("files", nargs="+", help="calibration logs (.mcap) with /truth/loads")
    p.add_argument("--out", required=True, help="calibration file to write (.toml, written atomically)")
    p.add_argument("--config", help="TOML config of the UKF that tracks the cage ([ukf], [replay])")
    p.add_argument("--stride", type=int, default=4, help="use every STRIDE-th sample (default 4)")
    p.add_argument("--skip", type=float, default=None, metavar="S",
                   help="ignore the first S seconds of each log (default: the filter's burn-in)")
    p.add_argument("--no-interference", action="store_true", help="keep the nominal preload (do not fit it)")
    add_bearing_argument(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from flexbearing.estimator import CalibrationPrior

    from .. import _progress
    from ..pipeline._calibrate import calibrate, write_calibration
    from ..pipeline._replay import load_replay_config

    out = Path(args.out)
    if out.suffix.lower() != ".toml":
        raise ValueError(f"--out {out}: the calibration file must end in .toml")
    if not out.parent.exists():
        raise FileNotFoundError(f"--out {out}: directory {out.parent} does not exist")
    from ..formats._paths import check_paths

    check_paths([("FILE", f) for f in args.files] + [("--config", args.config),
                                                     ("--bearing", getattr(args, "bearing", None))],
                [("--out", out)])
    if args.skip is not None and not (math.isfinite(args.skip) and args.skip >= 0):
        raise ValueError(f"--skip must be >= 0 s, got {args.skip}")
    cfg = with_bearing(load_replay_config(args.config), args)
    prior = CalibrationPrior(interference_range=0.0) if args.no_interference else CalibrationPrior()
    with _progress.bar(len(args.files) + 1, "calibrate", unit="step") as b:
        def prog(done, total):
            b.total = total
            b.n = done
            b.refresh()
        cal, report = calibrate(args.files, cfg, stride=args.stride, skip_s=args.skip, prior=prior, progress=prog)
    prov = {"logs": [r["log"] for r in report["logs"]],
            "samples_per_log": [r["samples_used"] for r in report["logs"]],
            "stride": args.stride, "shapes": report["shapes"], "config_file": args.config or "",
            "interference_fitted": not args.no_interference}
    write_calibration(cal, out, prov)
    report["out"] = str(out)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(format_calibration(report))
    return 0


def format_calibration(rep: dict) -> str:
    c = rep["calibration"]
    lines = [f"calibration:    {rep['out']} from {len(rep['logs'])} log(s), {rep['n_samples']} samples "
             f"(stride {rep['stride']}; cage tracking {rep['gather_s']:.1f} s, fit {rep['fit_s']:.1f} s)",
             f"preload:        axial interference {c['interference_m'] * 1e6:+.2f} ± "
             f"{c['sigma_interference_m'] * 1e6:.2f} µm from nominal",
             f"  {'gauge':<14} {'gain':>8} {'± ':>7} {'dz [mm]':>8} {'±':>6} {'ds [mm]':>8} {'±':>6} "
             f"{'rms [µε]':>8}"]
    r = rep["gauge_radius_m"] * 1e3  # gauge radius [mm], for the circumferential shift in mm
    for k, name in enumerate(c["names"]):
        lines.append(f"  {name:<14} {c['gain'][k]:8.4f} {c['sigma_gain'][k]:7.4f} {c['dz_m'][k] * 1e3:+8.3f} "
                     f"{c['sigma_dz_m'][k] * 1e3:6.3f} {c['dpsi_rad'][k] * r:+8.3f} {c['sigma_dpsi_rad'][k] * r:6.3f} "
                     f"{c['residual_rms'][k] * 1e6:8.2f}")
    lines.append(f"apply with:     flexbearing replay LOG --calibration {rep['out']}")
    return "\n".join(lines)
