"""Measurement function h for the UKF's sigma points: NumPy model vs the numba kernel (estimator/_fast_h.py).

Run: ``python benchmarks/bench_fast_h.py`` (prints a table; ``--json`` for one JSON object).
Per sample: 15 sigma points (n_x = 7) around a loaded operating point, warm-started from the converged
modal coordinates of the mean (as the previous sample would give). Two cage-angle patterns: "distinct"
(every sigma point its own cage angle: worst case) and "shared" (13 of 15 at the mean cage angle, as when
only the phase sigma points move it). Times are medians over repeated calls, all measured in this run;
"per σ" is per sigma point; the real-time budget is 25 µs per sample (20× the 500 µs of 2 kHz).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

N_SIG = 15


def _measurement(M, K=None):
    from flexbearing.model import StrainMeasurement, StrainModel, ball_set, hbu3
    from flexbearing.replay import default_ring_model, default_layout_from, ring_study

    fe = ring_study()
    sm = StrainModel(fe.strain_azimuth, fe.strain, default_layout_from(fe.gauges))
    ring = default_ring_model()
    ring = ring.truncated(0).without_uniform() if M == 0 else ring.truncated(M, K)
    return StrainMeasurement(ball_set(hbu3()), ring, sm)


def _sigma(seed=0):
    rng = np.random.default_rng(seed)
    mean = np.array([20e-6, -10e-6, 15e-6, 5e-5, -3e-5])
    d = mean + np.column_stack([rng.normal(0, 2e-6, (N_SIG, 3)), rng.normal(0, 1e-5, (N_SIG, 2))])
    d[0] = mean
    cage0 = 0.37
    distinct = cage0 + rng.normal(0, 0.01, N_SIG)
    distinct[0] = cage0
    shared = np.full(N_SIG, cage0)
    shared[5], shared[12] = cage0 + 0.01, cage0 - 0.01
    return d, distinct, shared


def _time(fn, min_time=0.3, reps=5):
    fn()
    n, t = 1, 0.0
    while True:  # calls per repeat
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        t = time.perf_counter() - t0
        if t > min_time / reps:
            break
        n *= 2
    best = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best.append((time.perf_counter() - t0) / n)
    return float(np.median(best)) * 1e6  # µs per call


def run(quick=False):
    from flexbearing.estimator import FastStrainMeasurement
    from flexbearing.model import flexible_state

    out = {"rows": []}
    d, distinct, shared = _sigma()
    # first-call JIT compile (cache=True: a later process loads it from __pycache__)
    from flexbearing.estimator import _fast_h
    t0 = time.perf_counter()
    meas6 = _measurement(6)
    f6 = FastStrainMeasurement(meas6)
    f6.h(d, distinct)
    out["first_call_s"] = time.perf_counter() - t0
    out["kernel_signatures"] = len(_fast_h._h_kernel.signatures)
    configs = [(0, None, "series"), (4, None, "series"), (6, None, "series"), (6, 8, "series"),
               (6, None, "table"), (10, None, "series")]
    if quick:
        configs = configs[:3]
    for M, K, mode in configs:
        meas = _measurement(M, K)
        f = FastStrainMeasurement(meas, theta=mode)
        ring = meas.ring
        c_mean = meas.state(d[:1], distinct[:1]).modal[0]
        label = f"M={M}" + ("" if ring.n_coords == 0 else f" K={ring.K}{' m0' if ring.m0 else ''}") + \
            ("" if mode == "series" else " table")
        row = {"config": label, "n_c": ring.n_coords}
        row["numpy_conv"] = _time(lambda: meas.h(d, distinct, modal0=c_mean))
        if ring.n_coords:
            row["numpy_1"] = _time(lambda: flexible_state(meas.balls, ring, d, distinct, tol=0, max_iter=1,
                                                          modal0=c_mean))
        for tag, cage in (("distinct", distinct), ("shared", shared)):
            for n in ((1, 2, None) if ring.n_coords else (None,)):
                key = f"fast_{n or 'conv'}_{tag}"
                row[key] = _time(lambda: f.h(d, cage, c_mean, n_iter=n))
            if ring.n_coords:
                for n in (1, 2):
                    row[f"fastJ_{n}_{tag}"] = _time(lambda: f.h(d, cage, c_mean, n_iter=n, shared_jacobian=True))
        if ring.n_coords:
            conv = f.h(d, distinct, c_mean)[0]
            for n in (1, 2, 3):
                for sj in (False, True):
                    e = f.h(d, distinct, c_mean, n_iter=n, shared_jacobian=sj)[0]
                    row[f"err_{'J' if sj else 'N'}{n}"] = float(np.abs(e - conv).max() / np.abs(conv).max())
        its = f.h_full(d, distinct, c_mean)[2]
        row["conv_iters"] = float(np.mean(its))
        ref = meas.h(d, distinct)
        got = f.h(d, distinct)[0]
        row["rel_err_conv"] = float(np.abs(got - ref).max() / np.abs(ref).max())
        if mode == "table":
            row["theta_table_err"] = f.theta_table_error()
        out["rows"].append(row)
    return out


def _print(out):
    print(f"first call (FE study cache load + JIT compile or cache load): {out['first_call_s']:.2f} s")
    print(f"{N_SIG} sigma points per sample; µs per sample (µs per sigma point in brackets)")
    cols = [("numpy_conv", "NumPy conv"), ("numpy_1", "NumPy 1 it"),
            ("fast_1_distinct", "fast 1 it"), ("fast_2_distinct", "fast 2 it"), ("fast_conv_distinct", "fast conv"),
            ("fast_1_shared", "fast 1 it sh"), ("fast_2_shared", "fast 2 it sh"), ("fast_conv_shared", "fast conv sh"),
            ("fastJ_1_distinct", "chord 1"), ("fastJ_2_distinct", "chord 2"), ("fastJ_1_shared", "chord 1 sh"),
            ("fastJ_2_shared", "chord 2 sh")]
    print(f"{'config':<18}{'n_c':>4}" + "".join(f"{h:>19}" for _, h in cols) + f"{'conv its':>9}{'rel err':>10}")
    for r in out["rows"]:
        cells = []
        for k, _ in cols:
            v = r.get(k)
            if v is None and k.startswith("fast") and r["n_c"] == 0:
                v = r.get("fast_conv_" + k.rsplit("_", 1)[1])
            cells.append(f"{'-':>19}" if v is None else f"{v:>11.1f} ({v / N_SIG:>5.2f})")
        extra = f"  Θ-table err {r['theta_table_err']:.1e}" if "theta_table_err" in r else ""
        print(f"{r['config']:<18}{r['n_c']:>4}" + "".join(cells) + f"{r['conv_iters']:>9.1f}{r['rel_err_conv']:>10.1e}"
              + extra)
    print("\nerror of a fixed iteration count vs converged (max |Δε| / max |ε|), Newton (N) and chord (J):")
    for r in out["rows"]:
        if r["n_c"]:
            print(f"  {r['config']:<18}" + "  ".join(f"{k[4:]}={r[k]:.1e}" for k in sorted(r) if k.startswith("err_")))
    print("'sh' = shared cage angle (13 of 15 sigma points at the mean); others: distinct cage angles. "
          "conv = to tol 1e-9 N from the warm start; chord = shared_jacobian (Newton on σ0, chord steps "
          "with its LU for the others).")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    res = run(a.quick)
    print(json.dumps(res, indent=1)) if a.json else _print(res)
