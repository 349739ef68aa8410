"""The UKF's ambiguity watch on the calibration programme: wrong holds and whole-log accuracy per setting.

Run: ``python benchmarks/ambiguity_study.py [--dir DIR] [--seeds 21 22 23] [--windows 40 20]
[--nis 2.0]`` (about 1 min per seed and setting; logs are kept in DIR and reused).

Per seed: simulates the ``calibration`` scenario (11 holds over the envelope: the load steps that can leave
the filter in a sign-reversed basin), writes the simulator's true gauge gains, places and preload as a
calibration (``oracle_calibration``: the filter's model as good as a calibration can make it, so that
what remains is the watch's doing), and replays it with each ``ambiguity_window`` (``--nis 0``: the watch
off). A hold is a run of constant truth longer than 0.2 s; it is **wrong** when the RMS error over its second
half exceeds 1 kN in Fx or Fy, 1.5 kN in Fz or 200 N m in a moment (a filter stuck in a wrong basin; a
settled one is at 0.1–0.3 kN). Printed per run: holds, wrong holds, the RMS error over the holds' second
halves, checks and switches, NIS per dof, and the whole-log RMSE after the burn-in (which includes the
transients after each step: how fast a wrong basin is left).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

LOADS = ("Fx", "Fy", "Fz", "Mx", "My")
#: Error over a hold's second half above which the hold counts as wrong [N, N, N, N m, N m].
WRONG = np.array([1000.0, 1000.0, 1500.0, 200.0, 200.0])


def _cli(*args):
    subprocess.run([sys.executable, "-m", "flexbearing.replay.cli", *map(str, args)], check=True,
                   capture_output=True, text=True)


def holds(t, T, min_s=0.2):
    """(start, end) index pairs of the runs of constant truth ``T`` (n, 5) longer than ``min_s``."""
    const = np.r_[False, np.all(np.abs(np.diff(T, axis=0)) <= 1e-6, axis=1)]
    out, i = [], 0
    while i < t.size:
        if const[i]:
            j = i
            while j < t.size and const[j]:
                j += 1
            if t[j - 1] - t[i] > min_s:
                out.append((i, j))
            i = j
        else:
            i += 1
    return out


def run_one(log, cal, cfg_text, truth_csv):
    from flexbearing.replay import load_replay_config, replay

    cfg_path = log.with_suffix(".study.toml")
    cfg_path.write_text(cfg_text)
    rec = {"t": [], "F": []}

    def cb(c):
        rec["t"].append(c.t)
        rec["F"].append(c.loads)

    out = replay(log, load_replay_config(cfg_path, calibration=cal), callbacks=(cb,))
    tr = np.genfromtxt(truth_csv, delimiter=",", names=True)
    t, F = np.concatenate(rec["t"]), np.concatenate(rec["F"])
    T = np.column_stack([np.interp(t, tr["t_s"], tr[k]) for k in LOADS])
    errs = []
    for a, b in holds(t, T):
        h = (a + b) // 2
        errs.append(np.sqrt(((F[h:b] - T[h:b]) ** 2).mean(0)))
    E = np.array(errs)
    return {"holds": len(errs), "wrong": int(np.sum(np.any(E > WRONG, axis=1))),
            "hold_rms": np.sqrt((E**2).mean(0)), "checks": out["ambiguity_checks"],
            "switches": out["ambiguity_switches"], "nis_per_dof": out["anis_per_dof"],
            "rmse": np.array([out["accuracy"][k]["rmse"] for k in LOADS])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dir", default="ambiguity-runs")
    ap.add_argument("--seeds", type=int, nargs="+", default=[21, 22, 23])
    ap.add_argument("--windows", type=int, nargs="+", default=[40, 20], help="ambiguity_window values")
    ap.add_argument("--nis", type=float, default=2.0, help="ambiguity_nis (0: the watch off)")
    a = ap.parse_args(argv)
    from flexbearing.replay import oracle_calibration, write_calibration

    d = Path(a.dir)
    d.mkdir(exist_ok=True)
    print(f"calibration programme, oracle calibration, ambiguity_nis {a.nis:g}")
    print(f"{'seed':>4s} {'window':>6s} {'holds':>5s} {'wrong':>5s} {'hold 2nd-half rms Fx Fy Fz Mx My':>34s} "
          f"{'checks':>6s} {'switch':>6s} {'NIS/dof':>7s}  whole-log RMSE Fx Fy Fz Mx My")
    for seed in a.seeds:
        log = d / f"calibration-{seed}.mcap"
        if not log.exists():
            _cli("simulate", "--scenario", "calibration", "--seed", seed, "--out", log)
        cal = d / f"oracle-{seed}.toml"
        write_calibration(oracle_calibration(log), cal, {"source": "simulator truth record (oracle)"})
        truth = d / f"truth-{seed}.csv"
        if not truth.exists():
            _cli("log", "export", log, "--topic", "/truth/loads", "--csv", truth)
        for w in a.windows:
            r = run_one(log, cal, f"[ukf]\nambiguity_window = {w}\nambiguity_nis = {a.nis}\n", truth)
            hr = " ".join(f"{v:6.0f}" for v in r["hold_rms"])
            rm = " ".join(f"{v:6.0f}" for v in r["rmse"])
            print(f"{seed:4d} {w:6d} {r['holds']:5d} {r['wrong']:5d} {hr:>34s} {r['checks']:6d} {r['switches']:6d} "
                  f"{r['nis_per_dof']:7.2f}  {rm}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
