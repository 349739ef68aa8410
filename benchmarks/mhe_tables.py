"""Accuracy of the MHE beside the UKF on every simulator scenario (the tables of docs/mhe.md).

Run: ``python benchmarks/mhe_tables.py [--dir DIR] [--seed 11] [--config F.toml] [--label NAME]``: simulates
each scenario at its default duration (reference truth, seed 11; the same logs as
``benchmarks/accuracy_tables.py``, reused if present in DIR), replays each with ``flexbearing replay
--estimator mhe --json`` (whose ``ukf`` key holds the UKF of the same run) and prints one Markdown table:
RMSE (normalised RMSE where the truth varies) / 2σ coverage per load, ANEES, failed updates and restarts of
the lost detector. ``--config`` passes an ``[mhe]`` variant (e.g. ``position_states = true``); results are
cached in DIR as ``<scenario>.mhe.<label>.json``. Also the shipped sample logs (``recordings/``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

SCEN = ("rig-case-1", "rig-case-2", "radial-sweep", "steps", "manoeuvre", "contact-loss", "slip", "faults")
LOADS = ("Fx", "Fy", "Fz", "Mx", "My")
SAMPLES = ("rig-case-1.mcap", "twin-rig-case-1.mcap", "faults.mcap")


def _run(args):
    return subprocess.run([sys.executable, "-m", "flexbearing.replay.cli", *args], check=True,
                          capture_output=True, text=True).stdout


def _cells(acc):
    out = []
    for x in LOADS:
        q = acc[x]
        r = f"{q['rmse']:.0f}" if q["rmse"] >= 10 else f"{q['rmse']:.1f}"
        nr = f" ({q['nrmse']:.2f})" if q.get("nrmse") is not None and q.get("varies") else ""
        out.append(f"{r}{nr} / {q['coverage_2sigma']:.2f}")
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="accuracy-runs")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--config", default=None, help="TOML config (e.g. an [mhe] variant)")
    ap.add_argument("--label", default="default", help="name of the config in the cached results")
    a = ap.parse_args()
    d = Path(a.dir)
    d.mkdir(exist_ok=True)
    rec = Path(__file__).resolve().parent.parent / "recordings"
    logs = []
    for s in SCEN:
        log = d / f"{s}.mcap"
        if not log.exists():
            _run(["simulate", "--scenario", s, "--out", str(log), "--seed", str(a.seed)])
        logs.append((s, log))
    logs += [(f"recordings/{n}", rec / n) for n in SAMPLES if (rec / n).exists()]
    print("| log | estimator | " + " | ".join(LOADS) + " | ANEES | failed / lost restarts |")
    print("|---|---|" + "---|" * (len(LOADS) + 2))
    for name, log in logs:
        stem = Path(name).stem if name in SCEN else "sample-" + Path(name).stem
        out = d / f"{stem}.mhe.{a.label}.json"
        if not out.exists():
            extra = ["--config", a.config] if a.config else []
            out.write_text(_run(["replay", str(log), "--estimator", "mhe", "--json", *extra]))
        r = json.loads(out.read_text())
        u = r["ukf"]
        print(f"| {name} | UKF | " + " | ".join(_cells(u["accuracy"])) + f" | {u['anees']:.0f} | |")
        print(f"| | MHE | " + " | ".join(_cells(r["accuracy"])) + f" | {r['anees']:.0f} | "
              f"{r['failed_updates']} / {r['lost_restarts']} |")


if __name__ == "__main__":
    main()
