"""MHE update cost: ms per update of estimator/_mhe.py for gn-rti, gn-sqp and Ipopt at N = 10, 20, 50.

Run: ``python benchmarks/bench_mhe_core.py`` (prints a table; ``--json`` for one JSON object; ``-K`` samples).
Same synthetic problem for every row, measured in the same run: n_x = 5 random-walk displacements, m = 8
gauges, a deliberately cheap h (linear in the displacements, modulated by the ball passes of a per-sample cage
angle, plus a small quadratic term) so that the estimator's own cost is what is timed. S = 1 (a solve at every
sample), UKF arrival update. "total" is the whole update (arrival UKF step, NLP, GN covariance, Python
glue); "nlpsol" the solver call alone. Median and p99 over the run, after a warm-up of N samples; the
"RT factor" is the 2 kHz sample period (0.5 ms) divided by the median total.
"""

from __future__ import annotations

import argparse
import json
import math

import casadi as ca
import numpy as np

from flexbearing.estimator import MHESettings, run_mhe

N_X, N_Z, Z_BALLS, DT = 5, 8, 15, 5e-4


def _model():
    rng = np.random.default_rng(0)
    G = rng.normal(size=(N_Z, N_X))
    G2 = rng.normal(size=(N_Z, N_X)) / math.sqrt(N_X)
    phi = np.linspace(0, 2 * math.pi, N_Z, endpoint=False)
    x, psi = ca.SX.sym("x", N_X), ca.SX.sym("psi", 1)
    y = (1.0 + 0.3 * ca.cos(Z_BALLS * psi + ca.DM(phi))) * ca.mtimes(ca.DM(G), x) + 0.1 * ca.mtimes(ca.DM(G2), x) ** 2
    return ca.Function("h", [x, psi], [y], ["x", "psi"], ["y"])


def _data(h, K, seed=1):
    rng = np.random.default_rng(seed)
    ts = np.arange(K) * DT
    xs = 0.5 * np.sin(2 * math.pi * np.array([2.0, 3.0, 1.5, 2.5, 1.0]) * ts[:, None] + np.arange(N_X))
    psis = (2 * math.pi * 8.0 * ts)[:, None]
    ys = np.array([np.asarray(h(xs[k], psis[k])).ravel() for k in range(K)]) + 0.05 * rng.normal(size=(K, N_Z))
    return xs, psis, ys


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-K", type=int, default=250, help="samples per configuration")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    h = _model()
    xs, ps, ys = _data(h, a.K)
    rows = []
    for solver in ("gn-rti", "gn-sqp", "ipopt"):
        for N in (10, 20, 50):
            st = MHESettings(Q=20.0 * np.eye(N_X), R=0.05**2 * np.eye(N_Z), dt=DT, N=N, S=1, solver=solver, tol=1e-8)
            r = run_mhe(h, st, xs[0], 0.01 * np.eye(N_X), ys, ps)
            ms = r.ms[N:]  # after the window has filled
            rmse = float(np.sqrt(np.mean((r.x[N:] - xs[N:]) ** 2)))
            rows.append(
                dict(
                    solver=solver,
                    N=N,
                    total_median_ms=float(np.median(ms)),
                    total_p99_ms=float(np.percentile(ms, 99)),
                    nlpsol_median_ms=r.summary.ms_solver_median,
                    iters_mean=float(np.mean(r.iterations[N:])),
                    failed=r.summary.n_failed,
                    rmse=rmse,
                    rt_factor=0.5 / float(np.median(ms)),
                )
            )
    if a.json:
        print(json.dumps(rows))
        return
    print(f"MHE ms per update, n_x={N_X}, m={N_Z}, S=1, K={a.K} samples per row (median after warm-up)")
    hdr = f"{'solver':8s} {'N':>3s} {'total':>8s} {'p99':>8s} {'nlpsol':>8s} {'iters':>6s} {'RT fac':>7s} {'fail':>5s} {'RMSE':>8s}"
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(
            f"{r['solver']:8s} {r['N']:3d} {r['total_median_ms']:8.3f} {r['total_p99_ms']:8.3f} "
            f"{r['nlpsol_median_ms']:8.3f} {r['iters_mean']:6.2f} {r['rt_factor']:7.3f} {r['failed']:5d} {r['rmse']:8.4f}"
        )


if __name__ == "__main__":
    main()
