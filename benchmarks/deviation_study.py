"""What each deviation of the simulated bearing costs the UKF (the first table of docs/calibration.md).

Run: ``python benchmarks/deviation_study.py [--dir DIR] [--seed 0] [--duration 3]``. Simulates rig-case-1
once per deviation of the simulator (reference truth; the other deviations and the sensor errors off, so
only that one acts; white noise always), then all of them (the default simulator), replays each with
``flexbearing replay --json`` (nominal gauges) and prints Fx and Fz RMSE / bias. Last row, an oracle: the
all-deviations log replayed with a calibration file holding the simulator's true gains, gauge places and
preload (read from the log's truth record, which the estimator itself never reads): what a perfect
calibration could give.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

VARIANTS = ("none", "gain", "axial", "circumferential", "preload", "all")


def _replay(log, *extra):
    out = subprocess.run([sys.executable, "-m", "flexbearing.replay.cli", "replay", str(log), "--json", *extra],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)["accuracy"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="deviation-runs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=3.0)
    a = ap.parse_args()
    d = Path(a.dir)
    d.mkdir(exist_ok=True)

    from flexbearing.replay import (
        DeviationSpec, SensorSpec, SimSettings, default_truth_models, oracle_calibration, simulate,
        write_calibration)

    tm = None
    noise = SensorSpec.noise_only()
    specs = {
        "none": (DeviationSpec.none(), noise),
        "gain": (DeviationSpec.none(), SensorSpec(1e-6, 0.02, 0.0, 0.0, 600.0, 0.0)),
        "axial": (DeviationSpec(0, 0, 0, 0, 0.5e-3), noise),
        "circumferential": (DeviationSpec(0, 0, 0, 0.5e-3, 0), noise),
        "preload": (DeviationSpec(5e-6, 0, 0, 0, 0), noise),
        "all": (DeviationSpec(), SensorSpec()),
    }
    rows = []
    for name in VARIANTS:
        log = d / f"rig-case-1.s{a.seed}.{name}.mcap"
        if not log.exists():
            tm = tm or default_truth_models()
            dev, sen = specs[name]
            simulate(tm, "rig-case-1", a.duration, a.seed, log, settings=SimSettings(deviations=dev, sensor=sen),
                     progress=False)
        rows.append((name, _replay(log)))
    # the oracle: the true gains, places and preload of the all-deviations log as a calibration
    log = d / f"rig-case-1.s{a.seed}.all.mcap"
    oracle = oracle_calibration(log)
    cal = d / f"oracle.s{a.seed}.toml"
    write_calibration(oracle, cal, {"source": "simulator truth record (oracle)"})
    rows.append(("all, true calibration (oracle)", _replay(log, "--calibration", str(cal))))
    print(f"rig-case-1, seed {a.seed}, {a.duration:g} s, UKF M = 6; RMSE / bias [N]\n")
    print("| deviation | Fx | Fz |\n|---|---|---|")
    for name, acc in rows:
        print(f"| {name} | {acc['Fx']['rmse']:.0f} / {acc['Fx']['bias']:+.0f} | "
              f"{acc['Fz']['rmse']:.0f} / {acc['Fz']['bias']:+.0f} |")


if __name__ == "__main__":
    main()
