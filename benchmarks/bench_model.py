"""Bearing-model throughput: rigid model (eqs. 1–12) evaluations and inverse solves per second.

Run: ``python benchmarks/bench_model.py`` (prints a table; ``--json`` for one JSON object).
The baseline is a plain per-ball Python loop of the same equations, timed in the same run.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from flexbearing.model import ball_set, ball_state, hbu3, solve_rigid


def _rate(fn, n_items: int, min_time: float = 0.3) -> float:
    """Items per second of ``fn`` (which processes ``n_items``), best of repeated timing blocks."""
    fn()
    best = math.inf
    t_end = time.perf_counter() + min_time
    while True:
        reps = 0
        t0 = time.perf_counter()
        while reps < 3 or time.perf_counter() - t0 < min_time / 5:
            fn()
            reps += 1
        best = min(best, (time.perf_counter() - t0) / reps)
        if time.perf_counter() > t_end:
            break
    return n_items / best


def _python_loop(balls, delta):
    """Baseline: eqs. (1)–(12) ball by ball in plain Python."""
    dx, dy, dz, gx, gy = (float(v) for v in delta)
    F = [0.0] * 5
    for n in range(balls.n):
        psi = float(balls.azimuth0[n])
        c, s = math.cos(psi), math.sin(psi)
        R, z = float(balls.R_i[n]), float(balls.z_i[n])
        dr = R - float(balls.R_o[n]) + dx * c + dy * s + z * (gy * c - gx * s)
        dzz = z - float(balls.z_o[n]) + dz + R * (gx * s - gy * c)
        sn = math.hypot(dr, dzz)
        dn = sn - float(balls.A[n])
        if dn <= 0:
            continue
        Q = float(balls.K_n[n]) * dn**1.5
        qr, qz = Q * dr / sn, Q * dzz / sn
        F[0] += qr * c
        F[1] += qr * s
        F[2] += qz
        F[3] += (qz * R - qr * z) * s
        F[4] -= (qz * R - qr * z) * c
    return F


def run() -> list[dict]:
    balls = ball_set(hbu3())
    rng = np.random.default_rng(0)
    scale = np.array([10e-6, 10e-6, 10e-6, 3e-4, 3e-4])
    rows = []
    d1 = rng.normal(size=5) * scale
    rows.append({"case": "rigid, python loop (baseline)", "batch": 1,
                 "per_s": _rate(lambda: _python_loop(balls, d1), 1)})
    for n in (1, 11, 1000):
        d = rng.normal(size=(n, 5)) * scale if n > 1 else d1
        rows.append({"case": "rigid loads", "batch": n, "per_s": _rate(lambda: ball_state(balls, d), n)})
        rows.append({"case": "rigid loads + stiffness", "batch": n,
                     "per_s": _rate(lambda: ball_state(balls, d, stiffness=True), n)})
    F1 = np.array([5e3, -700.0, 1e3, 200.0, 900.0])
    rows.append({"case": "inverse solve (Newton)", "batch": 1, "per_s": _rate(lambda: solve_rigid(balls, F1), 1)})
    F = rng.uniform(-1, 1, (1000, 5)) * np.array([10e3, 10e3, 10e3, 3e3, 3e3])
    rows.append({"case": "inverse solve (Newton)", "batch": 1000,
                 "per_s": _rate(lambda: solve_rigid(balls, F), 1000, min_time=1.0)})
    # Flexible model (eqs. 9, 13-19) with the shipped HBU3 ring model
    from flexbearing.model import flexible_state, solve_flexible
    from flexbearing.replay import default_ring_model

    ring = default_ring_model()
    d_mid = solve_rigid(balls, F1).displacement
    for M in (4, 6, 10):
        rm = ring.truncated(M)
        for n in (1, 1000):
            d = d_mid if n == 1 else d_mid + rng.normal(size=(n, 5)) * scale * 0.2
            rows.append({"case": f"flexible M={M} (Newton, converged)", "batch": n,
                         "per_s": _rate(lambda: flexible_state(balls, rm, d), n)})
    rm = ring.truncated(6)
    for method in ("fixed-point", "newton"):
        fs = flexible_state(balls, rm, d_mid, method=method, tol=1e-6, max_iter=500)
        rows.append({"case": f"flexible M=6 {method}, {int(fs.iterations)} it", "batch": 1,
                     "per_s": _rate(lambda: flexible_state(balls, rm, d_mid, method=method, tol=1e-6,
                                                           max_iter=500), 1)})
    rows.append({"case": "flexible inverse M=6 (coupled Newton)", "batch": 1,
                 "per_s": _rate(lambda: solve_flexible(balls, rm, F1), 1)})
    # Strain observation model (tabulated FE influence, 8 gauges) and the full measurement function
    from flexbearing.model import StrainMeasurement, StrainModel
    from flexbearing.replay import default_layout_from, ring_study

    fe = ring_study()
    sm = StrainModel(fe.strain_azimuth, fe.strain, default_layout_from(fe.gauges))
    st = ball_state(balls, d_mid)
    meas = StrainMeasurement(balls, rm, sm)
    for n in (1, 15, 1000):
        psi = st.azimuth + (rng.uniform(0, 0.4, (n, 1)) if n > 1 else 0.0)
        Q = np.broadcast_to(st.Q, psi.shape)
        rows.append({"case": "strain model (8 gauges)", "batch": n,
                     "per_s": _rate(lambda: sm.strain(balls.row, psi, Q), n)})
        d = d_mid if n == 1 else d_mid + rng.normal(size=(n, 5)) * scale * 0.2
        rows.append({"case": "h(δ, cage): flexible M=6 + strain", "batch": n,
                     "per_s": _rate(lambda: meas.h(d), n)})
    return rows


def fe_timing() -> list[dict]:
    """One uncached run of the default FE study (the ring-model study)."""
    from flexbearing.replay import ring_study

    t0 = time.perf_counter()
    res = ring_study(cache=False)
    return [{"case": f"FE study, default mesh ({res.meta['n_dofs']} DOFs)", "batch": 1,
             "per_s": 1.0 / (time.perf_counter() - t0)}]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--fe", action="store_true", help="also time one uncached FE study (about a minute)")
    args = ap.parse_args(argv)
    rows = run() + (fe_timing() if args.fe else [])
    if args.json:
        print(json.dumps({"rows": rows}, indent=2))
        return 0
    print(f"{'case':34s} {'batch':>6s} {'evaluations/s':>15s} {'µs/evaluation':>14s}")
    for r in rows:
        if r["per_s"] < 1.0:  # whole studies: seconds are the readable unit
            print(f"{r['case']:34s} {r['batch']:6d} {'':15s} {1.0 / r['per_s']:12.1f} s")
            continue
        print(f"{r['case']:34s} {r['batch']:6d} {r['per_s']:15.0f} {1e6 / r['per_s']:14.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
