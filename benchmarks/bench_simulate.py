"""Simulator throughput (replay/_simulate.py): simulated samples per second and multiple of real time.

For every scenario, simulates a short log (default 1 s; ``steps`` is scaled to 6 s so its ramps keep their
100 ms) and writes it to a temporary MCAP file; prints nodes, truth solves, wall time, output samples per
second and the multiple of real time, plus the phase-grid error against the direct solve for one case.
Uses ``flexbearing.replay.default_truth_models()`` (the FE bundle) when it exists, else the
closed-form test bundle of ``tests/replay/conftest.py``.

    python benchmarks/bench_simulate.py [--duration 1] [--scenario NAME ...] [--reduced] [--no-check]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import tempfile
import time
from pathlib import Path

from flexbearing.replay import SCENARIOS, shortcut_error, simulate


def _bundle():
    try:
        from flexbearing.replay import default_truth_models
        return default_truth_models(), "FE (replay/_truth.py)"
    except ImportError:
        path = Path(__file__).resolve().parents[1] / "tests" / "replay" / "conftest.py"
        spec = importlib.util.spec_from_file_location("_sim_conftest", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod.make_truth_models(), "closed form (tests/replay/conftest.py)"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=1.0, help="log duration per scenario [s]")
    p.add_argument("--scenario", nargs="*", default=list(SCENARIOS))
    p.add_argument("--reduced", action="store_true", help="also time --truth-model reduced")
    p.add_argument("--no-check", action="store_true", help="skip the phase-grid vs direct error")
    args = p.parse_args(argv)
    bundle, what = _bundle()
    print(f"truth bundle: {what}; {os.cpu_count()} cores")
    print(f"{'scenario':<14} {'model':<9} {'T [s]':>6} {'nodes':>6} {'solves':>7} {'wall [s]':>9} "
          f"{'samples/s':>10} {'x real time':>11}")
    runs = [(n, "reference") for n in args.scenario]
    if args.reduced:
        runs += [("rig-case-1", "reduced")]
    with tempfile.TemporaryDirectory() as tmp:
        for name, model in runs:
            T = max(args.duration, 6.0) if name == "steps" else args.duration
            t0 = time.perf_counter()
            r = simulate(bundle, name, T, seed=1, out=Path(tmp) / f"{name}.mcap", truth_model=model,
                         progress=False)
            wall = time.perf_counter() - t0
            print(f"{name:<14} {model:<9} {T:>6.1f} {r.n_nodes:>6d} {r.n_solves:>7d} {wall:>9.2f} "
                  f"{r.n_samples / wall:>10.0f} {T / wall:>11.2f}")
    if not args.no_check:
        t0 = time.perf_counter()
        e = shortcut_error(bundle, "rig-case-1", 1.0, n_check=48)
        print(f"phase grid vs direct solve_reference (rig-case-1, 48 samples, {time.perf_counter() - t0:.1f} s): "
              f"element load {e['element_load_N']:.2f} N, strain {e['strain'] * 1e6:.3f} µε "
              f"(peak {e['strain_peak'] * 1e6:.0f} µε)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
