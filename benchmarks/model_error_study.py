"""The reduced model's own load error: the default ``[replay] model_error_loads`` (docs/estimation.md).

Run: ``python benchmarks/model_error_study.py [--dir DIR] [--seeds 21 22 23] [--duration 5.5]``.

For each seed, simulates the ``calibration`` scenario (11 holds over the load envelope; reference truth:
finer ring model, per-seed bearing and sensor deviations), replays it with the **true** calibration of that
bearing (gains, gauge places, preload read from the log's truth record: an oracle, so that the gauges'
errors are out of the way) and ``model_error_loads = 0``, and compares the estimated loads with the truth
after the burn-in. What remains is the reduced model's own error (M = 6 against the reference ring, Hertz
and ring compliance of the estimator's model) plus the filter's noise, which its σ already covers. Per load
it prints the RMS error e, the RMS filter σ and the model-error 1σ

    σ_model = sqrt(max(mean(e²) − mean(σ²), 0))   pooled over the seeds' samples,

the value that, added in quadrature to the filter's σ (``[replay] model_error_loads``), makes the reported 1σ cover
the error on this program. The scored scenarios of the accuracy tables are other load programs and seeds.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

LOADS = ("Fx", "Fy", "Fz", "Mx", "My")
#: Settling time after a load change [s]: samples closer to one are left out.
SETTLE_S = 0.15


def _oracle(log, out, shapes):
    from flexbearing.replay import oracle_calibration, write_calibration

    write_calibration(oracle_calibration(log, shapes=shapes), out, {"source": "simulator truth record (oracle)"})


def _errors(log, cal, work, shapes):
    """(errors (K, 5), filter σ (K, 5)) after the burn-in of one replay with the oracle calibration."""
    from flexbearing.replay import open_log

    cfg = work / "zero.toml"
    cfg.write_text("[replay]\nmodel_error_loads = [0.0, 0.0, 0.0, 0.0, 0.0]\n")
    csv = work / (log.stem + ".csv")
    out = subprocess.run([sys.executable, "-m", "flexbearing.replay.cli", "replay", str(log), "--calibration",
                          str(cal), "--config", str(cfg), "--shapes", str(shapes), "--csv", str(csv), "--json"],
                         check=True, capture_output=True, text=True).stdout
    burn = json.loads(out)["burn_in_s"]
    est = np.genfromtxt(csv, delimiter=",", names=True)
    with open_log(log) as lg:
        t0 = float(next(lg.iter_blocks()).t[0])  # the CSV's t_s counts from the first strain sample
        tb = [(b.t, np.column_stack([b.data[k] for k in ("fx", "fy", "fz", "mx", "my")]))
              for b in lg.iter_topic("/truth/loads")]
    t_tr = np.concatenate([t for t, _ in tb])
    f_tr = np.concatenate([f for _, f in tb])
    t = est["t_s"] + t0
    tr = np.stack([np.interp(t, t_tr, f_tr[:, i]) for i in range(5)], axis=1)
    # settled samples only: the truth constant (within 1 N, 1 N m) over the last SETTLE_S (the filter's lag
    # after a load step is tracking, not model error)
    n_set = int(round(SETTLE_S / np.median(np.diff(t))))
    win = np.lib.stride_tricks.sliding_window_view(np.vstack([np.repeat(tr[:1], n_set - 1, 0), tr]), n_set, axis=0)
    settled = np.all(win.max(-1) - win.min(-1) <= 1.0, axis=1)
    keep = (est["t_s"] >= burn) & settled
    err = np.stack([est[k][keep] - tr[keep, i] for i, k in enumerate(LOADS)], axis=1)
    sig = np.stack([est["sigma_" + k][keep] for k in LOADS], axis=1)
    return err, sig


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="model-error-runs")
    ap.add_argument("--seeds", type=int, nargs="+", default=[21, 22, 23])
    ap.add_argument("--duration", type=float, default=5.5)
    ap.add_argument("--shapes", type=int, default=6, help="ring shapes M of the estimator (default 6)")
    a = ap.parse_args()
    d = Path(a.dir)
    d.mkdir(exist_ok=True)

    from flexbearing.replay import default_truth_models, simulate

    tm = None
    errs, sigs = [], []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for s in a.seeds:
            log = d / f"calibration.s{s}.mcap"
            if not log.exists():
                tm = tm or default_truth_models()
                simulate(tm, "calibration", a.duration, s, log, progress=False)
            cal = d / f"oracle.s{s}.toml"
            _oracle(log, cal, a.shapes)
            e, sg = _errors(log, cal, work, a.shapes)
            errs.append(e)
            sigs.append(sg)
            print(f"seed {s}: RMS error " + ", ".join(f"{k} {v:.0f}" for k, v in zip(LOADS, np.sqrt((e**2).mean(0)))),
                  file=sys.stderr)
    e = np.concatenate(errs)
    sg = np.concatenate(sigs)
    rms_e = np.sqrt((e**2).mean(0))
    rms_s = np.sqrt((sg**2).mean(0))
    bias = e.mean(0)
    sm = np.sqrt(np.maximum(rms_e**2 - rms_s**2, 0.0))
    print(f"calibration scenario, seeds {a.seeds}, {a.duration:g} s, UKF M = {a.shapes} with the true calibration; "
          f"{e.shape[0]} samples after burn-in\n")
    print("| load | RMS error | bias | RMS filter σ | σ_model |\n|---|---|---|---|---|")
    for i, k in enumerate(LOADS):
        u = "N" if k.startswith("F") else "N m"
        print(f"| {k} [{u}] | {rms_e[i]:.0f} | {bias[i]:+.0f} | {rms_s[i]:.0f} | {sm[i]:.0f} |")
    print("\n[replay]\nmodel_error_loads = [" + ", ".join(f"{v:.0f}.0" for v in sm) + "]")


if __name__ == "__main__":
    main()
