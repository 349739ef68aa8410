"""``flexbearing simulate``: write a simulated strain log (MCAP) for a scenario; see docs/simulator.md."""

from __future__ import annotations

import argparse
import math
import json
import sys

from ._bearing_arg import add_bearing_argument, instrumented


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    """Register ``simulate`` on the top-level sub-parsers."""
    p = subparsers.add_parser(
        "simulate", help="simulate a strain log (MCAP) with truth topics",
        description="Simulate the strain gauges of a physical bearing (reference model with per-seed "
        "deviations, cage slip, gauge errors, anti-alias filter) for a load scenario and write an MCAP "
        "strain log with truth topics. See docs/simulator.md.")
    p.add_argument("--scenario", help="scenario name (see --list)")
    p.add_argument("--duration", type=float, default=None, help="log duration [s] (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--out", help="output file (.mcap), written atomically")
    p.add_argument("--list", action="store_true", help="list the scenarios, one line each, and exit")
    p.add_argument("--truth-model", choices=("reference", "reduced"), default="reference",
                   help="reference: full-compliance truth with deviations and sensor errors (default); "
                   "reduced: the estimator's own model, nominal kinematics, white noise only")
    p.add_argument("--nominal", action="store_true", help="no deviations of the bearing from its description")
    add_bearing_argument(p)
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..simulator._simulate import SCENARIOS, CapacityError, DeviationSpec, SimSettings, simulate

    if args.list:
        width = max(len(n) for n in SCENARIOS)
        for name, sc in SCENARIOS.items():
            print(f"{name:<{width}}  {sc.description} (default {sc.duration:g} s)")
        return 0
    if not args.scenario:
        raise ValueError("--scenario is required (see --list)")
    if not args.out:
        raise ValueError("--out FILE.mcap is required")
    if args.scenario not in SCENARIOS:
        raise ValueError(f"--scenario: unknown {args.scenario!r}; use one of {', '.join(SCENARIOS)}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration must be a positive number of seconds, got {args.duration}")
    from ..formats._paths import check_paths

    check_paths([("--bearing", getattr(args, "bearing", None))], [("--out", args.out)])
    from ..simulator._truth import default_truth_models

    ib = instrumented(args)
    settings = SimSettings()
    if args.nominal:
        settings = settings.replace(deviations=DeviationSpec.none())
    try:
        res = simulate(default_truth_models(ib=ib), args.scenario, args.duration, args.seed, args.out,
                       truth_model=args.truth_model, settings=settings)
    except CapacityError as e:
        print(f"flexbearing simulate: {e}", file=sys.stderr)
        return 3
    if args.json:
        print(json.dumps(res.to_dict(), indent=2))
    else:
        print(f"{res.out}: {res.scenario}, seed {res.seed}, {res.truth_model} truth, {res.n_samples} samples "
              f"({res.duration_s:g} s) in {res.wall_s:.1f} s ({res.real_time_factor:.2f}x real time)")
    return 0
