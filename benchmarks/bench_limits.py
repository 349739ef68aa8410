"""What limits the bearing UKF's speed: the same compiled step with parts of its work taken away.

Run: ``python benchmarks/bench_limits.py`` (prints a table; ``--json`` for one JSON object;
``--samples N``, ``--log FILE``).

All rows are measured in this run, on the same segment of the log (default: the shipped
``recordings/rig-case-1.mcap``), with the settings of ``flexbearing bench`` (gate off, gauge and position
states estimated), best of three runs of ``--samples`` samples after one acquisition:

* ``default``: M = 6, every flexible solve to ``tol`` (what ``flexbearing bench`` times);
* ``one step per solve``: every solve (the mean's and the 14 sigma points') stopped after one
  Newton/chord step (``tol`` huge, ``chord_max`` 1). The estimates are then wrong; the row is the cost of
  the filter around a solver that converged in one step, the floor of this solver design;
* ``rigid (M = 0)``, and rigid with one step per solve: no ring coupling;
* ``9 states, one step``: no gauge offset or position states (only cage phases, loads, cage speeds):
  what is left is the unscented transform of 19 sigma points around 15 one-pass model evaluations;
  and the same with the rigid model: about the least a UKF through this model can cost.

The last column is the real-time factor at the log's sample rate (20× is the target of issue 5). The
difference between the rows is what each part costs; the floor rows bound what tuning the solver (fewer
chord steps) can still give.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


ROWS = (
    ("default", {}),
    ("one step per solve", {"tol": 1e6, "chord_max": 1}),
    ("rigid (M = 0)", {"shapes": 0}),
    ("rigid, one step per solve", {"shapes": 0, "tol": 1e6, "chord_max": 1}),
    ("9 states, one step per solve", {"position_states": False, "bias_states": False, "tol": 1e6,
                                      "chord_max": 1}),
    ("rigid, 9 states, one step per solve", {"shapes": 0, "position_states": False, "bias_states": False,
                                             "tol": 1e6, "chord_max": 1}),
)


def _segment(log_path, n):
    from flexbearing.replay import read_segment

    seg = read_segment(log_path, n)
    if seg[0].shape[0] < n + 100:
        raise SystemExit(f"{log_path}: {seg[0].shape[0]} samples, need at least {n + 100} for --samples {n}")
    return seg


def time_row(seg, n, **overrides) -> dict:
    """Best-of-three µs per sample of the compiled step with ``BearingUKFConfig(**BENCH_UKF, M = 6,
    **overrides)``."""
    from flexbearing.estimator import BearingUKFConfig
    from flexbearing.replay import BENCH_UKF, ReplayConfig, build_ukf, time_fast_path

    z, v, w, dt, fs = seg
    ukf = build_ukf(ReplayConfig(ukf=BearingUKFConfig(**{"shapes": 6, **BENCH_UKF, **overrides})))
    us, steps, _ = time_fast_path(ukf, z, v, w, dt, n)
    return {"us_per_sample": us, "realtime_factor": 1e6 / fs / us, "n_states": ukf.layout.n,
            "n_sigma": 2 * ukf.layout.n + 1, "steps_mean": steps["mean"],
            "steps_sigma_points": steps["sigma_points"], "config": overrides}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", default=str(Path(__file__).resolve().parents[1] / "recordings" / "rig-case-1.mcap"))
    ap.add_argument("--samples", type=int, default=2000, help="samples timed per row (default 2000)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    seg = _segment(args.log, args.samples)
    rows = {name: time_row(seg, args.samples, **kw) for name, kw in ROWS}
    if args.json:
        print(json.dumps({"log": args.log, "samples": args.samples, "sample_rate_hz": seg[4], "rows": rows},
                         indent=1))
        return 0
    print(f"bearing UKF step with parts of its work removed, {args.samples} samples of {args.log}, 1 thread")
    print(f"{'row':36s} {'states':>6s} {'sigma':>5s} {'steps mean':>10s} {'steps sigma':>11s} "
          f"{'us/sample':>9s} {'x real time':>11s}")
    for name, r in rows.items():
        print(f"{name:36s} {r['n_states']:6d} {r['n_sigma']:5d} {r['steps_mean']:10.2f} "
              f"{r['steps_sigma_points']:11.2f} {r['us_per_sample']:9.1f} {r['realtime_factor']:11.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
