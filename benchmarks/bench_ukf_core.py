"""UKF filter overhead: µs per step of the fast UKF (estimator/_ukf.py) vs filterpy 2.0's UnscentedKalmanFilter.

Run: ``python benchmarks/bench_ukf_core.py`` (prints a table; ``--json`` for one JSON object).
Same synthetic problem for both, measured in the same run: n_x = 7 (5 random-walk displacements, a cage
phase with period 2π/15 and its rate), n_z = 8, a deliberately cheap h (linear in the displacements plus a
ball-pass cosine of the phase) so that the filter's own overhead is what is timed. Each step is
predict + update with a per-step shaft angle passed to h. Per-step times: median and p99 over the run;
"RT factor" is the 2 kHz sample period (500 µs) divided by the median.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from flexbearing.estimator import UKF, UKFSettings, sigma_weights, weighted_mean, wrap_residual

N_X, N_Z, Z_BALLS, DT = 7, 8, 15, 5e-4
T_CAGE = 2 * math.pi / Z_BALLS
_rng = np.random.default_rng(0)
H = _rng.normal(size=(N_Z, 5))
PHI_G = np.linspace(0, 2 * math.pi, N_Z, endpoint=False)


def fx(x, dt, p=None):
    """Phase advances with its rate; the rest is a random walk (leading batch dims)."""
    y = np.array(x, dtype=float, copy=True)
    y[..., 5] += y[..., 6] * dt
    return y


def h(x, psi):
    """Cheap strain surrogate: linear in displacement (scaled by the shaft angle), plus a ball-pass term."""
    return (1.0 + 0.1 * math.cos(psi)) * (x[..., :5] @ H.T) + np.cos(Z_BALLS * x[..., 5:6] + PHI_G)


def _problem(K, seed=1):
    rng = np.random.default_rng(seed)
    Q = np.diag(np.r_[np.full(5, 1e-4), 1e-8, 1e-2])
    R = 0.05**2 * np.eye(N_Z)
    x0 = np.r_[np.zeros(5), 0.1, 40.0]
    P0 = np.diag(np.r_[np.full(5, 0.1), 1e-4, 4.0])
    xt = x0.copy()
    psis = 80.0 * DT * np.arange(K)
    zs = np.empty((K, N_Z))
    for k in range(K):
        xt = fx(xt, DT) + np.sqrt(np.diag(Q)) * rng.normal(size=N_X)
        zs[k] = h(xt, psis[k]) + 0.05 * rng.normal(size=N_Z)
    return x0, P0, Q, R, zs, psis


def _stats(ts_ns):
    us = np.asarray(ts_ns) / 1e3
    return float(np.median(us)), float(np.percentile(us, 99))


def time_fast(K, settings, random_walk=False):
    x0, P0, Q, R, zs, psis = _problem(K)
    f = UKF(x0, P0, h, Q, R, fx=None if random_walk else fx, dt=DT, settings=settings)
    ts, xs = np.empty(K), np.empty((K, N_X))
    clock = time.perf_counter_ns
    for k in range(K):
        t0 = clock()
        f.predict(psis[k])
        f.update(zs[k], psis[k])
        ts[k] = clock() - t0
        xs[k] = f.x
    return ts, xs


def time_filterpy(K, settings, random_walk=False):
    x0, P0, Q, R, zs, psis = _problem(K)
    w = sigma_weights(N_X, settings)
    pts = MerweScaledSigmaPoints(N_X, settings.alpha, settings.beta, settings.kappa)
    ukf = UnscentedKalmanFilter(
        N_X,
        N_Z,
        DT,
        hx=h,
        fx=(lambda s, dt: s) if random_walk else fx,
        points=pts,
        x_mean_fn=lambda s, Wm: weighted_mean(s, Wm, w.ang, w.per),
        residual_x=lambda a, b: wrap_residual(a - b, w.ang, w.per),
        state_add=lambda a, b: wrap_residual(a + b, w.ang, w.per),
    )
    ukf.x, ukf.P, ukf.Q, ukf.R = x0.copy(), P0.copy(), Q, R
    ts, xs = np.empty(K), np.empty((K, N_X))
    clock = time.perf_counter_ns
    for k in range(K):
        t0 = clock()
        ukf.predict()
        ukf.update(zs[k], psi=psis[k])
        ts[k] = clock() - t0
        xs[k] = ukf.x
    return ts, xs


def _max_rel(a, b):
    d = a - b
    d[:, 5] = (d[:, 5] + T_CAGE / 2) % T_CAGE - T_CAGE / 2
    return float(np.max(np.abs(d) / (np.max(np.abs(b), axis=0) + 1e-300)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="steps per filter (default 2000)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    a = ap.parse_args(argv)
    base = UKFSettings(angle_indices=(5,), angle_periods=(T_CAGE,))
    fast_rw = UKFSettings(angle_indices=(5,), angle_periods=(T_CAGE,), filterpy_compatible=False)
    K = a.steps
    rows = []
    ts_ref, xs_ref = time_filterpy(K, base)
    rows.append(("filterpy 2.0 UKF (hx per sigma point)", *_stats(ts_ref), 0.0))
    ts, xs = time_fast(K, base)
    rows.append(("fast UKF, filterpy_compatible", *_stats(ts), _max_rel(xs, xs_ref)))
    ts_rw_ref, xs_rw_ref = time_filterpy(K, base, random_walk=True)
    rows.append(("filterpy 2.0 UKF, random walk f", *_stats(ts_rw_ref), 0.0))
    ts, xs = time_fast(K, base, random_walk=True)
    rows.append(("fast UKF, random walk, compatible", *_stats(ts), _max_rel(xs, xs_rw_ref)))
    ts, xs = time_fast(K, fast_rw, random_walk=True)
    rows.append(("fast UKF, random walk, closed-form predict", *_stats(ts), _max_rel(xs, xs_rw_ref)))
    ref_med = {0: rows[0][1], 1: rows[0][1], 2: rows[2][1], 3: rows[2][1], 4: rows[2][1]}
    if a.json:
        print(json.dumps({"n_x": N_X, "n_z": N_Z, "steps": K, "rows": [
            {"filter": r[0], "median_us": r[1], "p99_us": r[2], "speedup": ref_med[i] / r[1],
             "max_rel_diff_vs_filterpy": r[3]} for i, r in enumerate(rows)]}))
        return
    print(f"UKF core, n_x = {N_X}, n_z = {N_Z}, cheap h, {K} steps each (predict + update per step)")
    print(f"{'filter':<44}{'median µs':>10}{'p99 µs':>9}{'speedup':>9}{'RT factor':>10}{'max rel diff':>14}")
    for i, (name, med, p99, err) in enumerate(rows):
        print(f"{name:<44}{med:>10.1f}{p99:>9.1f}{ref_med[i] / med:>8.1f}x{500.0 / med:>10.1f}{err:>14.1e}")
    print("speedup: against the filterpy row of the same model; max rel diff: state, per state's max |x|.")


if __name__ == "__main__":
    main()
