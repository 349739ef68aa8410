"""Contracts of the moving-horizon estimator (estimator/_mhe.py).

Oracles: a Kalman filter written here (linear-Gaussian reduction: MHE with the Kalman arrival update must
equal it), the fast UKF of estimator/_ukf.py (fallback path, nonlinear tracking). Fixed seeds; tolerances are
stated at each assertion.
"""

from __future__ import annotations

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from flexbearing.estimator import MHE, MHESettings, UKFSettings, run_mhe, run_ukf, whitening

N_X, N_Z = 5, 8
Z_BALLS = 15


# ------------------------------------------------------------------------------------------ helpers
def _lin_h(H):
    n = H.shape[1]
    x, p = ca.SX.sym("x", n), ca.SX.sym("p", 1)
    return ca.Function("h", [x, p], [ca.mtimes(ca.DM(H), x)], ["x", "p"], ["y"])


def _linear_problem(seed, K, mask_rate=0.2, jitter=False):
    """Random walk x_t = x_{t-1} + w_t (density q, dt_t), y_t = H x_t + v_t; full R; random masks."""
    rng = np.random.default_rng(seed)
    H = rng.normal(size=(N_Z, N_X))
    A = rng.normal(size=(N_X, N_X))
    q = 20.0 * (A @ A.T / N_X + 0.1 * np.eye(N_X))  # density [units²/s]
    B = rng.normal(size=(N_Z, N_Z))
    R = 0.5 * (B @ B.T / N_Z + 0.5 * np.eye(N_Z))
    dts = 5e-4 * (1.0 + (0.3 * rng.uniform(-1, 1, K) if jitter else np.zeros(K)))
    x0, P0 = rng.normal(size=N_X), np.eye(N_X)
    xt = x0 + rng.normal(size=N_X)
    ys = np.empty((K, N_Z))
    for k in range(K):
        xt = xt + np.linalg.cholesky(q * dts[k]) @ rng.normal(size=N_X)
        ys[k] = H @ xt + np.linalg.cholesky(R) @ rng.normal(size=N_Z)
    masks = rng.random((K, N_Z)) >= mask_rate
    masks[::7] = True
    return dict(H=H, q=q, R=R, dts=dts, x0=x0, P0=P0, ys=ys, masks=masks)


def _kalman(x0, P0, ys, H, Qds, R, masks):
    """Independent oracle: Kalman filter (predict, then update with the unmasked rows); priors and posteriors."""
    x, P = x0.copy(), P0.copy()
    xp, Pp, xf, Pf = [], [], [], []
    for z, m, Qd in zip(ys, masks, Qds):
        P = P + Qd
        xp.append(x.copy())
        Pp.append(P.copy())
        Hm, Rm = H[m], R[np.ix_(m, m)]
        S = Hm @ P @ Hm.T + Rm
        K = np.linalg.solve(S, Hm @ P).T
        x = x + K @ (z[m] - Hm @ x)
        IKH = np.eye(len(x)) - K @ Hm
        P = IKH @ P @ IKH.T + K @ Rm @ K.T
        xf.append(x.copy())
        Pf.append(P.copy())
    return np.array(xp), np.array(Pp), np.array(xf), np.array(Pf)


def _relerr(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# ---------------------------------------------------------------------------- linear-Gaussian exactness
@pytest.mark.parametrize(
    "solver, N, S, arrival, jitter",
    [
        ("gn-rti", 1, 1, "ukf", False),
        ("gn-rti", 4, 1, "ukf", True),
        ("gn-rti", 12, 1, "ekf", False),
        ("gn-rti", 6, 3, "ukf", True),
        ("gn-rti", 5, 5, "ekf", False),
        ("gn-rti", 3, 7, "ukf", False),  # stride longer than the window
        ("gn-sqp", 8, 2, "ukf", False),
        ("ipopt", 6, 2, "ukf", False),
    ],
)
def test_linear_gaussian_equals_kalman(solver, N, S, arrival, jitter):
    K = 45
    d = _linear_problem(3, K, jitter=jitter)
    st = MHESettings(Q=d["q"], R=d["R"], process_noise="density", N=N, S=S, solver=solver, arrival=arrival)
    est = MHE(_lin_h(d["H"]), st, d["x0"], d["P0"])
    xp, Pp, xf, Pf = _kalman(d["x0"], d["P0"], d["ys"], d["H"], [d["q"] * dt for dt in d["dts"]], d["R"], d["masks"])
    worst = 0.0
    n_solved = 0
    for k in range(K):
        r = est.step(d["ys"][k], [0.0], d["masks"][k], dt=d["dts"][k])
        assert not r.failed
        if k % S == 0:
            assert r.solved
            n_solved += 1
            # MHE's x_{N-1} and its marginal GN covariance are the Kalman posterior of sample k
            worst = max(worst, _relerr(r.x, xf[k]), _relerr(r.P, Pf[k]))
            # the arrival prior is the Kalman prior of the window's first sample
            xa, Pa, ta = est.arrival
            assert ta == max(k - N + 1, 0)
            worst = max(worst, _relerr(xa, xp[ta]), _relerr(Pa, Pp[ta]))
        else:
            assert not r.solved
            # held: the Kalman posterior of the last solve, predicted by the random walk to sample k
            ks = k - k % S
            Ph = Pf[ks] + sum(d["q"] * d["dts"][j] for j in range(ks + 1, k + 1))
            worst = max(worst, _relerr(r.x, xf[ks]), _relerr(r.P, Ph))
    assert n_solved == len(range(0, K, S))
    tol = 1e-8  # round-off: the window problem is the exact full-information posterior
    print(f"worst relative deviation {worst:.2e}")
    assert worst < tol, f"max relative deviation from the Kalman filter {worst:.2e} (tolerance {tol:g})"


def test_whitening_is_masked_information():
    rng = np.random.default_rng(1)
    B = rng.normal(size=(N_Z, N_Z))
    R = B @ B.T + N_Z * np.eye(N_Z)
    mask = np.array([1, 0, 1, 1, 0, 1, 1, 1], dtype=bool)
    W = whitening(R, mask)
    expected = np.zeros((N_Z, N_Z))
    expected[np.ix_(mask, mask)] = np.linalg.inv(R[np.ix_(mask, mask)])
    np.testing.assert_allclose(W.T @ W, expected, atol=1e-12)


# ------------------------------------------------------------------------------------- y_0/x_0 alignment
def test_alignment_latest_state_uses_latest_measurement():
    """Ramp in the state with a sign-alternating per-sample gain p_t: an off-by-one between y_k, p_k and x_k
    (y or p taken from the neighbouring sample) gives errors of the order of the state (sign flip) or of the
    ramp step; aligned, the nearly noise-free measurement pins every window state to its own sample."""
    n, m, K, N = 2, 3, 30, 6
    G = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    x, p = ca.SX.sym("x", n), ca.SX.sym("p", 1)
    h = ca.Function("h", [x, p], [p * ca.mtimes(ca.DM(G), x)], ["x", "p"], ["y"])
    ts = np.arange(K)
    xs = np.c_[1.0 + 0.1 * ts, 2.0 - 0.05 * ts]  # ramp: 0.1 per sample
    ps = ((-1.0) ** ts * (1.0 + 0.3 * np.sin(ts)))[:, None]
    ys = np.einsum("k,ij,kj->ki", ps[:, 0], G, xs)
    st = MHESettings(Q=1e2 * np.eye(n), R=1e-10 * np.eye(m), process_noise="discrete", N=N, S=1)
    est = MHE(h, st, np.zeros(n), 1e2 * np.eye(n))
    for k in range(K):
        r = est.step(ys[k], ps[k])
        err = np.max(np.abs(r.x - xs[k]))
        assert err < 1e-4, f"sample {k}: latest estimate off by {err:.2e} (ramp step 0.1)"
        t_sol, X = est.window
        assert t_sol == k
        for j in range(N):
            s = k - N + 1 + j
            if s >= 0:
                assert np.max(np.abs(X[j] - xs[s])) < 1e-4, f"window row {j} is not sample {s}"


# ------------------------------------------------------------------------------------------ nonlinear
def _nl_model():
    rng = np.random.default_rng(11)
    G = rng.normal(size=(N_Z, N_X))
    G2 = rng.normal(size=(N_Z, N_X)) / math.sqrt(N_X)
    phi = np.linspace(0, 2 * math.pi, N_Z, endpoint=False)
    x, p = ca.SX.sym("x", N_X), ca.SX.sym("psi", 1)
    lin = ca.mtimes(ca.DM(G), x)
    quad = ca.mtimes(ca.DM(G2), x)
    y = (1.0 + 0.5 * ca.cos(Z_BALLS * p + ca.DM(phi))) * lin + 0.3 * quad**2 + 0.2 * ca.sin(Z_BALLS * p + ca.DM(phi)) * quad
    h = ca.Function("h", [x, p], [y], ["x", "psi"], ["y"])
    return h


def _np_h(h, n_sigma):
    hm = h.map(n_sigma)

    def f(sig, p):
        return np.asarray(hm(sig.T, np.reshape(p, (-1, 1)))).T

    return f


def _nl_data(h, K, seed, sigma=0.05, dt=5e-4):
    rng = np.random.default_rng(seed)
    ts = np.arange(K) * dt
    freqs = np.array([2.0, 3.0, 1.5, 2.5, 1.0])  # Hz: slowly varying relative to 2 kHz
    xs = 0.8 * np.sin(2 * math.pi * freqs * ts[:, None] + np.arange(N_X))
    psis = 2 * math.pi * 8.0 * ts  # cage at 8 rev/s: ball passes at 120 Hz
    ys = np.array([np.asarray(h(xs[k], psis[k])).ravel() for k in range(K)])
    ys += sigma * rng.normal(size=ys.shape)
    return xs, psis[:, None], ys


def test_gn_rti_tracks_like_ukf():
    h = _nl_model()
    K, dt, sigma = 500, 5e-4, 0.05
    xs, ps, ys = _nl_data(h, K, seed=5, sigma=sigma, dt=dt)
    q = 40.0 * np.eye(N_X)  # [units²/s]: covers the drift (|dx/dt| <= 15 units/s)
    R = sigma**2 * np.eye(N_Z)
    x0, P0 = np.zeros(N_X), 1.0 * np.eye(N_X)
    st = MHESettings(Q=q, R=R, process_noise="density", dt=dt, N=10, S=1, solver="gn-rti")
    run = run_mhe(h, st, x0, P0, ys, ps)
    assert run.summary.n_failed == 0
    ukf_st = UKFSettings(process_noise="density", filterpy_compatible=False)
    ur = run_ukf(x0, P0, ys, _np_h(h, 2 * N_X + 1), q, R, dt=dt, params=list(ps), settings=ukf_st)
    sl = slice(100, None)  # after the initial transient
    rmse_mhe = float(np.sqrt(np.mean((run.x[sl] - xs[sl]) ** 2)))
    rmse_ukf = float(np.sqrt(np.mean((ur.x[sl] - xs[sl]) ** 2)))
    factor = 1.25
    assert rmse_mhe < factor * rmse_ukf, f"gn-rti RMSE {rmse_mhe:.4g} vs UKF {rmse_ukf:.4g} (factor {factor})"
    # the GN covariance is consistent enough to be used for NEES: mean NEES within [0.5, 2] n_x
    e = run.x[sl] - xs[sl]
    nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(run.P[sl]), e)
    assert 0.5 * N_X < nees.mean() < 2.0 * N_X, f"mean NEES {nees.mean():.2f} for n = {N_X}"


def test_warm_start_does_not_change_converged_answer():
    """gn-sqp warm and cold and Ipopt converge to the same window minimiser (with an active bound, so that
    the shifted bound multipliers are exercised)."""
    h = _nl_model()
    K, dt, sigma = 60, 5e-4, 0.05
    xs, ps, ys = _nl_data(h, K, seed=7, sigma=sigma, dt=dt)
    upper = np.full(N_X, np.inf)
    upper[1] = 0.75  # x_1 rises from 0.67 to 0.80 over the run: the bound becomes active inside it
    base = MHESettings(
        Q=40.0 * np.eye(N_X), R=sigma**2 * np.eye(N_Z), dt=dt, N=8, S=2, solver="gn-sqp", upper=upper
    )
    x0, P0 = xs[0], 0.01 * np.eye(N_X)
    runs = {
        "sqp-warm": run_mhe(h, base, x0, P0, ys, ps),
        "sqp-cold": run_mhe(h, replace(base, warm_start=False), x0, P0, ys, ps),
        "ipopt-warm": run_mhe(h, replace(base, solver="ipopt", tol=1e-11), x0, P0, ys, ps),
        "ipopt-cold": run_mhe(h, replace(base, solver="ipopt", tol=1e-11, warm_start=False), x0, P0, ys, ps),
    }
    for name, r in runs.items():
        assert r.summary.n_failed == 0, name
    ref = runs["sqp-warm"]
    assert np.any(ref.x[:, 1] > 0.75 - 1e-9), "the bound should become active"
    assert np.all(ref.x[:, 1] <= 0.75 + 1e-9)
    for name, r in runs.items():
        dx = float(np.max(np.abs(r.x - ref.x)))
        assert dx < 1e-6, f"{name} differs from sqp-warm by {dx:.2e} (tolerance 1e-6, states ~1)"
    # warm start pays off: fewer SQP iterations than cold
    assert runs["sqp-warm"].iterations.sum() < runs["sqp-cold"].iterations.sum()


# ------------------------------------------------------------------------------------------- masking
def test_masked_gauge_does_not_affect_solution():
    d = _linear_problem(8, 40, mask_rate=0.0)
    h = _lin_h(d["H"])
    st = MHESettings(Q=d["q"], R=np.diag(np.diag(d["R"])), N=10, S=1)
    masks = np.ones_like(d["masks"])
    masks[10:25, 3] = False
    outs = {}
    for name, val in [("true", None), ("garbage", 1e6), ("nan", np.nan)]:
        ys = d["ys"].copy()
        if val is not None:
            ys[10:25, 3] = val
        outs[name] = run_mhe(h, st, d["x0"], d["P0"], ys, np.zeros((40, 1)), masks)
    for name in ("garbage", "nan"):
        assert np.array_equal(outs[name].x, outs["true"].x), name  # bit-identical: the gauge drops out
        assert np.array_equal(outs[name].P, outs["true"].P), name
    unmasked = run_mhe(h, st, d["x0"], d["P0"], d["ys"], np.zeros((40, 1)), None)
    assert np.max(np.abs(unmasked.x[10:25] - outs["true"].x[10:25])) > 1e-6  # the mask does something

    # the NLP itself: a mask weight 0 removes the gauge from the cost whatever its measurement
    est = MHE(h, st, d["x0"], d["P0"])
    pb = est.problem
    rng = np.random.default_rng(0)
    w = rng.normal(size=N_X * 10)
    Y = rng.normal(size=(10, N_Z))
    Mk = np.ones((10, N_Z))
    Mk[4, 2] = 0.0
    W1 = np.broadcast_to(np.eye(N_Z), (10, N_Z, N_Z))
    args = (np.zeros((10, 1)), np.zeros(N_X), np.eye(N_X), np.eye(10)[0], np.broadcast_to(np.eye(N_X), (9, N_X, N_X)), W1)
    f1 = float(pb.cost(w, est._pack(Y, Mk, args[0], *args[1:])))
    Y[4, 2] = 1e8
    f2 = float(pb.cost(w, est._pack(Y, Mk, args[0], *args[1:])))
    assert f1 == f2


# --------------------------------------------------------------------------------------------- Huber
def test_huber_rejects_outliers():
    d = _linear_problem(4, 60, mask_rate=0.0)
    R = np.diag(np.diag(d["R"]))
    d["ys"] = d["ys"].copy()
    rng = np.random.default_rng(2)
    xt = d["x0"]  # re-simulate with the diagonal R to have clean truth
    xs = np.empty((60, N_X))
    for k in range(60):
        xt = xt + np.linalg.cholesky(d["q"] * 5e-4) @ rng.normal(size=N_X)
        xs[k] = xt
        d["ys"][k] = d["H"] @ xt + np.sqrt(np.diag(R)) * rng.normal(size=N_Z)
    bad = [30, 31, 32]
    for k in bad:
        d["ys"][k, [1, 5]] += 40.0 * np.sqrt(np.diag(R))[[1, 5]]  # 40 σ outliers on two gauges
    h = _lin_h(d["H"])
    quad = MHESettings(Q=d["q"], R=R, N=10, S=1, solver="gn-sqp")
    hub = replace(quad, huber=1.5)
    rq = run_mhe(h, quad, d["x0"], d["P0"], d["ys"], np.zeros((60, 1)))
    rh = run_mhe(h, hub, d["x0"], d["P0"], d["ys"], np.zeros((60, 1)))
    assert rq.summary.n_failed == rh.summary.n_failed == 0
    sl = slice(30, 45)
    eq = float(np.sqrt(np.mean((rq.x[sl] - xs[sl]) ** 2)))
    eh = float(np.sqrt(np.mean((rh.x[sl] - xs[sl]) ** 2)))
    assert eh < 0.3 * eq, f"Huber error {eh:.3g} vs quadratic {eq:.3g} (required < 0.3x)"
    # without outliers Huber costs little accuracy: compare on the clean stretch before the outliers
    cl = slice(10, 30)
    eq0 = float(np.sqrt(np.mean((rq.x[cl] - xs[cl]) ** 2)))
    eh0 = float(np.sqrt(np.mean((rh.x[cl] - xs[cl]) ** 2)))
    assert eh0 < 1.3 * eq0


# ---------------------------------------------------------------------------------------- failure path
def test_solver_failure_falls_back_to_filter_and_continues():
    """max_iter = 0 makes every gn-sqp solve fail: each sample is flagged, counted, and the output is the
    arrival filter run over the window, i.e. exactly the UKF."""
    h = _nl_model()
    K, dt, sigma = 40, 5e-4, 0.05
    xs, ps, ys = _nl_data(h, K, seed=9, sigma=sigma, dt=dt)
    q, R = 40.0 * np.eye(N_X), sigma**2 * np.eye(N_Z)
    st = MHESettings(Q=q, R=R, dt=dt, N=6, S=1, solver="gn-sqp", max_iter=0)
    run = run_mhe(h, st, np.zeros(N_X), np.eye(N_X), ys, ps)
    assert run.failed.all() and run.summary.n_failed == K == run.summary.n_solves
    assert run.summary.failed_samples == tuple(range(K))
    ur = run_ukf(np.zeros(N_X), np.eye(N_X), ys, _np_h(h, 2 * N_X + 1), q, R, dt=dt, params=list(ps),
                 settings=UKFSettings(process_noise="density", filterpy_compatible=False))
    assert _relerr(run.x, ur.x) < 1e-9
    assert _relerr(run.P, ur.P) < 1e-9


def test_nan_model_parameter_flags_window_and_recovers():
    """A NaN model parameter at one sample makes every window that contains it fail (NaN in the NLP); those
    N samples are flagged, the arrival update skips it, and the run recovers once it left the window."""
    h = _nl_model()
    K, dt, sigma, N = 60, 5e-4, 0.05, 5
    xs, ps, ys = _nl_data(h, K, seed=10, sigma=sigma, dt=dt)
    ps = ps.copy()
    ps[20] = np.nan
    st = MHESettings(Q=40.0 * np.eye(N_X), R=sigma**2 * np.eye(N_Z), dt=dt, N=N, S=1)
    est = MHE(h, st, xs[0], 0.01 * np.eye(N_X))
    for k in range(K):
        r = est.step(ys[k], ps[k])
        assert r.solved
        assert r.failed == (20 <= k < 20 + N), k
        assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.P))
    s = est.summary()
    assert s.n_failed == N and s.failed_samples == tuple(range(20, 20 + N))
    assert s.n_arrival_skipped == 1
    assert np.max(np.abs(r.x - xs[-1])) < 0.1  # tracking again at the end


def test_settings_validation():
    with pytest.raises(ValueError):
        MHESettings()  # Q and R mandatory
    with pytest.raises(ValueError):
        MHESettings(Q=np.eye(2), R=np.eye(3), solver="newton")
    with pytest.raises(ValueError):
        MHESettings(Q=-np.eye(2), R=np.eye(3))


# ------------------------------------------------------------------- diagonal weights, per-sample R, relinearise
@pytest.mark.parametrize("solver", ["gn-rti", "ipopt"])
def test_diagonal_weights_and_per_sample_R_equal_kalman(solver):
    """Diagonal Q, R given per sample (varying), as vectors in the NLP: still the Kalman filter."""
    K, N = 30, 6
    d = _linear_problem(5, K)
    rng = np.random.default_rng(9)
    q = np.diag(np.diag(d["q"]))
    r_k = np.diag(d["R"])[None, :] * rng.uniform(0.5, 2.0, (K, N_Z))  # variances per sample and gauge
    st = MHESettings(Q=q, R=np.diag(np.diag(d["R"])), N=N, S=2, solver=solver, arrival="ekf",
                     diagonal_weights=True)
    est = MHE(_lin_h(d["H"]), st, d["x0"], d["P0"])
    worst = 0.0
    x, P = d["x0"].copy(), d["P0"].copy()
    for k in range(K):
        P = P + q * d["dts"][k]
        m = d["masks"][k]
        Hm, Rm = d["H"][m], np.diag(r_k[k][m])
        Kg = np.linalg.solve(Hm @ P @ Hm.T + Rm, Hm @ P).T
        x = x + Kg @ (d["ys"][k][m] - Hm @ x)
        P = (np.eye(N_X) - Kg @ Hm) @ P @ (np.eye(N_X) - Kg @ Hm).T + Kg @ Rm @ Kg.T
        r = est.step(d["ys"][k], [0.0], m, dt=d["dts"][k], R=r_k[k])
        if r.solved:
            worst = max(worst, _relerr(r.x, x), _relerr(r.P, P))
    assert worst < 1e-7, worst
    with pytest.raises(ValueError, match="diagonal"):
        MHESettings(Q=d["q"], R=d["R"], diagonal_weights=True)
    with pytest.raises(ValueError, match="R"):
        est.step(d["ys"][0], [0.0], None, R=np.ones(3))


def _toy_nonlinear():
    """h(x; ψ) = A(ψ) x + 0.2 (B x)² with a per-sample parameter ψ; and its tangent model at x0 in p."""
    rng = np.random.default_rng(4)
    A0, A1, B = rng.normal(size=(N_Z, N_X)), rng.normal(size=(N_Z, N_X)), rng.normal(size=(N_Z, N_X)) / N_X
    x, psi = ca.SX.sym("x", N_X), ca.SX.sym("psi", 1)
    Ax = ca.mtimes(ca.DM(A0) + ca.cos(psi) * ca.DM(A1), x)
    y = Ax + 0.2 * ca.mtimes(ca.DM(B), x) ** 2
    h = ca.Function("h", [x, psi], [y], ["x", "p"], ["y"])
    hj = ca.Function("hj", [x, psi], [y, ca.jacobian(y, x)])
    n_p = N_Z + N_Z * N_X + N_X + 1  # [y0, J (col-major), x0, psi]
    xt, pt = ca.SX.sym("x", N_X), ca.SX.sym("p", n_p)
    J = ca.reshape(pt[N_Z:N_Z + N_Z * N_X], N_Z, N_X)
    ht = ca.Function("ht", [xt, pt], [pt[:N_Z] + ca.mtimes(J, xt - pt[N_Z + N_Z * N_X:n_p - 1])])

    def tangent(X, Pk):
        out = Pk.copy()
        for i in range(X.shape[0]):
            y0, Jx = hj(X[i], Pk[i, -1])
            out[i] = np.r_[np.asarray(y0).ravel(), np.asarray(Jx).ravel(order="F"), X[i], Pk[i, -1]]
        return out

    return h, ht, tangent, n_p


@pytest.mark.parametrize("solver", ["gn-sqp", "ipopt"])
def test_relinearised_tangent_converges_to_exact_solution(solver):
    """A tangent h relinearised by the callback converges to the MHE on the exact nonlinear h (same data,
    converged solvers); with "gn-rti" one update is one Gauss–Newton step on the exact model."""
    h, ht, tangent, n_p = _toy_nonlinear()
    rng = np.random.default_rng(2)
    K = 24
    psis = 0.4 * np.arange(K)
    xs = 0.5 + 0.1 * np.cumsum(rng.normal(size=(K, N_X)), axis=0)
    ys = np.array([np.asarray(h(xs[k], psis[k])).ravel() for k in range(K)]) + 0.05 * rng.normal(size=(K, N_Z))
    st = MHESettings(Q=0.5 * np.eye(N_X), R=0.05**2 * np.eye(N_Z), process_noise="discrete", N=8, S=4,
                     solver=solver, tol=1e-12, relin_tol=1e-9, max_iter=100)
    exact = MHE(h, st, np.zeros(N_X), np.eye(N_X))
    tang = MHE(ht, st, np.zeros(N_X), np.eye(N_X), relinearize=tangent)
    worst = 0.0
    for k in range(K):
        p = np.r_[np.zeros(n_p - 1), psis[k]]
        r1 = exact.step(ys[k], [psis[k]])
        r2 = tang.step(ys[k], p)
        assert not r1.failed and not r2.failed
        if r1.solved:
            worst = max(worst, _relerr(r2.x, r1.x), _relerr(r2.P, r1.P))
    assert worst < 1e-7, worst
    assert tang.n_relin_cycles == 0
