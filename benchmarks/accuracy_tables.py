"""Accuracy of the UKF on every simulator scenario for M = 0, 4, 6 (the tables of docs/estimation.md).

Run: ``python benchmarks/accuracy_tables.py [--dir DIR] [--seed 11]``: simulates each scenario at its default
duration (reference truth, seed 11) into DIR (kept, reused if present), replays it with ``flexbearing replay
--shapes M --json`` and prints one Markdown table per scenario: RMSE, normalised RMSE, bias and 2σ coverage
per load, average NIS per gauge, µs per sample. Also a twin experiment (reduced truth, 4 s, seed 12).

``--calibrate``: also simulates the ``calibration`` scenario of the same seed (the same physical bearing and
gauges: deviations and sensor errors are drawn per seed), fits it with ``flexbearing calibrate`` and adds a
row "6 cal" per scenario replayed with ``--calibration`` (not for the twin, whose gauges are nominal).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

SCEN = ("rig-case-1", "rig-case-2", "radial-sweep", "steps", "manoeuvre", "contact-loss", "slip", "faults")
LOADS = ("Fx", "Fy", "Fz", "Mx", "My")


def _run(args):
    return subprocess.run([sys.executable, "-m", "flexbearing.replay.cli", *args], check=True,
                          capture_output=True, text=True).stdout


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="accuracy-runs")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--shapes", type=int, nargs="+", default=[0, 4, 6])
    ap.add_argument("--calibrate", action="store_true", help="add M = 6 rows with a calibration of this seed")
    a = ap.parse_args()
    d = Path(a.dir)
    d.mkdir(exist_ok=True)
    cal = None
    if a.calibrate:
        cal = d / "calibration.toml"
        if not cal.exists():
            clog = d / "calibration.mcap"
            if not clog.exists():
                _run(["simulate", "--scenario", "calibration", "--seed", str(a.seed), "--out", str(clog)])
            _run(["calibrate", str(clog), "--out", str(cal)])
    runs = [(s, s, ["--seed", str(a.seed)]) for s in SCEN]
    runs.append(("twin", "rig-case-1", ["--seed", "12", "--duration", "4", "--truth-model", "reduced"]))
    twin_cfg = d / "twin.toml"  # the twin's truth is the estimator's own model: no model-error allowance
    twin_cfg.write_text("[replay]\nmodel_error_loads = [0.0, 0.0, 0.0, 0.0, 0.0]\n")
    for name, scen, extra in runs:
        log = d / f"{name}.mcap"
        if not log.exists():
            _run(["simulate", "--scenario", scen, "--out", str(log), *extra])
        print(f"\n### {name}\n")
        print("| M | " + " | ".join(f"{x} rmse (nrmse) / bias / cov2σ" for x in LOADS) + " | NIS/gauge | µs/sample |")
        print("|---|" + "---|" * (len(LOADS) + 2))
        rows = [(str(M), f"{name}.M{M}.json", ["--shapes", str(M)] + (["--config", str(twin_cfg)] if name == "twin"
                                                                     else [])) for M in a.shapes]
        if cal is not None and name != "twin":
            rows.append(("6 cal", f"{name}.M6.cal.json", ["--shapes", "6", "--calibration", str(cal)]))
        for M, fname, opts in rows:
            out = d / fname
            if not out.exists():
                out.write_text(_run(["replay", str(log), *opts, "--json"]))
            r = json.loads(out.read_text())
            cells = []
            for x in LOADS:
                q = r["accuracy"][x]
                nr = f" ({q['nrmse']:.2f})" if q.get("nrmse") is not None and q.get("varies") else ""
                cells.append(f"{q['rmse']:.0f}{nr} / {q['bias']:+.0f} / {q['coverage_2sigma']:.2f}")
            print(f"| {M} | " + " | ".join(cells) + f" | {r['anis_per_dof']:.2f} | {r['us_per_sample']:.0f} |")


if __name__ == "__main__":
    main()
