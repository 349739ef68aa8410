"""Contracts of the fast UKF (estimator/_ukf.py).

Oracles: a Kalman filter written here (linear-Gaussian reduction) and filterpy 2.0's
``UnscentedKalmanFilter`` (nonlinear equivalence). Fixed seeds; tolerances are stated at each assertion.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from flexbearing.estimator import (
    UKF, UKFSettings, predict, run_filterpy, run_ukf, sigma_points, sigma_weights, update, weighted_mean)

N_X, N_Z = 5, 8
Z_BALLS = 15
T_CAGE = 2 * math.pi / Z_BALLS  # cage-phase period [rad]


# ------------------------------------------------------------------------------------- linear problem
def _linear_problem(seed, K, n_x=N_X, n_z=N_Z, mask_rate=0.0):
    """Random walk x_k = x_{k-1} + w, z = H x + v, truth drawn consistently with (x0, P0)."""
    rng = np.random.default_rng(seed)
    H = rng.normal(size=(n_z, n_x))
    A = rng.normal(size=(n_x, n_x))
    Q = 1e-2 * (A @ A.T / n_x + 0.1 * np.eye(n_x))
    B = rng.normal(size=(n_z, n_z))
    R = 0.5 * (B @ B.T / n_z + 0.5 * np.eye(n_z))
    P0 = np.eye(n_x)
    x0 = rng.normal(size=n_x)
    xt = x0 + np.linalg.cholesky(P0) @ rng.normal(size=n_x)
    Lq, Lr = np.linalg.cholesky(Q), np.linalg.cholesky(R)
    xs, zs = np.empty((K, n_x)), np.empty((K, n_z))
    for k in range(K):
        xt = xt + Lq @ rng.normal(size=n_x)
        xs[k] = xt
        zs[k] = H @ xt + Lr @ rng.normal(size=n_z)
    masks = rng.random((K, n_z)) >= mask_rate
    return dict(H=H, Q=Q, R=R, P0=P0, x0=x0, xs=xs, zs=zs, masks=masks)


def _kalman(x0, P0, zs, H, Q, R, masks):
    """Independent oracle: the linear Kalman filter with the masked rows of H, z and R removed."""
    x, P = x0.copy(), P0.copy()
    out_x, out_P = [], []
    for z, m in zip(zs, masks):
        P = P + Q
        if m.any():
            Hm, Rm = H[m], R[np.ix_(m, m)]
            S = Hm @ P @ Hm.T + Rm
            K = np.linalg.solve(S, Hm @ P).T
            x = x + K @ (z[m] - Hm @ x)
            I_KH = np.eye(len(x)) - K @ Hm
            P = I_KH @ P @ I_KH.T + K @ Rm @ K.T  # Joseph form
        out_x.append(x.copy())
        out_P.append(P.copy())
    return np.array(out_x), np.array(out_P)


def _lin_h(H):
    return lambda x, p=None: x @ H.T  # leading batch dimensions: serves one point and all sigma points


def _rel(a, b, scale):
    return float(np.max(np.abs(a - b) / scale))


@pytest.mark.parametrize("compat", [True, False])
def test_linear_reduces_to_kalman_filter(compat):
    """UKF == KF to round-off (1e-10 relative) on a linear-Gaussian problem, 20 % of gauges masked at random."""
    pb = _linear_problem(seed=1, K=300, mask_rate=0.2)
    pb["masks"][10] = False  # a sample with no usable gauge
    settings = UKFSettings(filterpy_compatible=compat)
    run = run_ukf(pb["x0"], pb["P0"], pb["zs"], _lin_h(pb["H"]), pb["Q"], pb["R"], masks=pb["masks"], settings=settings)
    xk, Pk = _kalman(pb["x0"], pb["P0"], pb["zs"], pb["H"], pb["Q"], pb["R"], pb["masks"])
    sx = np.sqrt(np.einsum("kii->ki", Pk))
    ex = np.max(np.abs(run.x - xk) / sx)  # relative to each state's standard deviation
    eP = np.max(np.abs(run.P - Pk) / (sx[:, :, None] * sx[:, None, :]))
    print(f"compat={compat}: max |x - x_KF|/sigma = {ex:.2e}, max |P - P_KF|/(sigma_i sigma_j) = {eP:.2e}")
    assert ex < 1e-10 and eP < 1e-10
    assert run.m[10] == 0 and np.isnan(run.nis[10])
    np.testing.assert_array_equal(run.m, pb["masks"].sum(1))


# --------------------------------------------------------------------------------- nonlinear problem
# State: 5 displacements [m] (random walk), cage phase phi [rad] (period 2 pi/15), cage rate [rad/s].
D0 = 1e-5  # displacement scale [m]
DT = 5e-4  # 2 kHz [s]
_rng_c = np.random.default_rng(7)
C_A, C_B = _rng_c.normal(size=(2, N_Z, 5))  # strain per displacement, cos/sin of shaft angle [-]
G = _rng_c.normal(size=(N_Z, 5))
PHI_G = np.linspace(0, 2 * math.pi, N_Z, endpoint=False)  # gauge positions [rad]


def _nl_fx(x, dt, p=None):
    """Cage phase advances with its rate; everything else is a random walk. Leading batch dims."""
    y = np.array(x, dtype=float, copy=True)
    y[..., 5] += y[..., 6] * dt
    return y


def _nl_h(x, psi):
    """Strain [1e-6] of 8 gauges: shaft-angle-dependent linear part, quadratic part, ball-pass term."""
    d = x[..., :5] / D0
    c, s = math.cos(psi), math.sin(psi)
    lin = d @ (c * C_A + s * C_B).T
    quad = 0.1 * (d @ G.T) ** 2
    ball = (2.0 + 0.3 * d[..., :1]) * np.cos(Z_BALLS * x[..., 5:6] + PHI_G)
    return lin + quad + ball


def _nl_problem(seed, K):
    rng = np.random.default_rng(seed)
    n = 7
    Q = np.diag(np.r_[np.full(5, (2e-7) ** 2), (1e-4) ** 2, 0.5**2])  # per step
    R = 0.05**2 * np.eye(N_Z)
    x0 = np.r_[rng.normal(scale=D0, size=5), 0.15, 40.0]
    P0 = np.diag(np.r_[np.full(5, (0.3 * D0) ** 2), 0.02**2, 2.0**2])
    xt = x0 + np.sqrt(np.diag(P0)) * rng.normal(size=n)
    psis = np.cumsum(np.full(K, 80.0 * DT)) + rng.uniform(0, 2 * math.pi)  # shaft angle [rad]
    zs = np.empty((K, N_Z))
    for k in range(K):
        xt = _nl_fx(xt, DT) + np.sqrt(np.diag(Q)) * rng.normal(size=n)
        zs[k] = _nl_h(xt, psis[k]) + 0.05 * rng.normal(size=N_Z)
    masks = np.ones((K, N_Z), bool)
    dead = np.flatnonzero(rng.random(K) < 0.05)
    masks[dead, rng.integers(0, N_Z, dead.size)] = False  # a dead gauge on some samples
    masks[dead[::3], (rng.integers(0, N_Z, dead[::3].size))] = False  # sometimes two
    zs[123, 4] = np.nan  # a NaN sample
    return dict(x0=x0, P0=P0, Q=Q, R=R, zs=zs, psis=psis, masks=masks)


NL_SETTINGS = UKFSettings(angle_indices=(5,), angle_periods=(T_CAGE,))


def _angle_diff(a, b):
    return (a - b + T_CAGE / 2) % T_CAGE - T_CAGE / 2


@pytest.mark.parametrize(
    "settings",
    [NL_SETTINGS, replace(NL_SETTINGS, alpha=0.5, beta=2.0, kappa=1.0)],
    ids=["merwe-1-2-0", "merwe-0.5-2-1"],
)
def test_equivalence_with_filterpy(settings):
    """Fast UKF == filterpy's UKF step by step (1e-9 relative to each state's scale) over 400 nonlinear steps
    with per-step shaft angle, a wrapped cage phase, dead gauges and a NaN sample."""
    pb = _nl_problem(seed=3, K=400)
    args = (pb["x0"], pb["P0"], pb["zs"])
    kw = dict(fx=_nl_fx, dt=DT, params=list(pb["psis"]), masks=pb["masks"], settings=settings)
    ours = run_ukf(*args, _nl_h, pb["Q"], pb["R"], **kw)
    ref = run_filterpy(*args, _nl_h, pb["Q"], pb["R"], **kw)
    scale = np.max(np.abs(ref.x), axis=0)
    scale[5] = T_CAGE
    dx = ours.x - ref.x
    dx[:, 5] = _angle_diff(ours.x[:, 5], ref.x[:, 5])
    sd = np.sqrt(np.einsum("kii->ki", ref.P))
    ex = np.max(np.abs(dx) / scale)
    eP = np.max(np.abs(ours.P - ref.P) / (sd[:, :, None] * sd[:, None, :]))
    en = np.nanmax(np.abs(ours.nis - ref.nis) / ref.nis)
    print(f"max state err / scale = {ex:.2e}, max P err / (s_i s_j) = {eP:.2e}, max NIS rel err = {en:.2e}")
    assert ex < 1e-9 and eP < 1e-9 and en < 1e-9
    np.testing.assert_array_equal(ours.m, ref.m)
    # The problem does exercise the wrap and the nonlinearity.
    assert np.ptp(ref.x[:, 5]) > 0.9 * T_CAGE
    assert ours.n_sqrt_fallback == 0


# --------------------------------------------------------------------------------------------- masking
def test_masked_gauge_equals_filter_without_it():
    """An update with gauge k masked equals the update of a filter built without gauge k (1e-13)."""
    pb = _linear_problem(seed=4, K=1)
    k = 3
    keep = np.arange(N_Z) != k
    H, R = pb["H"], pb["R"]
    pr = predict(pb["x0"], pb["P0"], None, pb["Q"])
    mask = keep.copy()
    a = update(pr.x, pr.P, pr.sigmas, pb["zs"][0], _lin_h(H), R, mask)
    b = update(pr.x, pr.P, pr.sigmas, pb["zs"][0][keep], _lin_h(H[keep]), R[np.ix_(keep, keep)])
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-13 * np.abs(b.x).max())
    np.testing.assert_allclose(a.P, b.P, rtol=0, atol=1e-13 * np.abs(b.P).max())
    assert a.nis == pytest.approx(b.nis, rel=1e-12) and a.m == b.m == N_Z - 1
    assert np.isnan(a.innovation[k]) and np.all(np.isnan(a.S[k])) and not a.used[k]
    # A NaN in z drops out in the same way.
    z = pb["zs"][0].copy()
    z[k] = np.nan
    c = update(pr.x, pr.P, pr.sigmas, z, _lin_h(H), R)
    np.testing.assert_array_equal(c.x, a.x)
    np.testing.assert_array_equal(c.P, a.P)


def test_sequential_updates_equal_joint_update():
    """Two updates of the class at one instant (gauges 0-3, then 4-7) equal one update with all 8 when the
    gauges' noises are independent (linear problem, 1e-12): the second update re-draws its sigma points."""
    pb = _linear_problem(seed=8, K=1)
    R = np.diag(np.diag(pb["R"]))
    h = _lin_h(pb["H"])
    a = UKF(pb["x0"], pb["P0"], h, pb["Q"], R)
    a.step(pb["zs"][0])
    b = UKF(pb["x0"], pb["P0"], h, pb["Q"], R)
    b.predict()
    b.update(pb["zs"][0], mask=np.arange(N_Z) < 4)
    b.update(pb["zs"][0], mask=np.arange(N_Z) >= 4)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-12 * np.abs(a.x).max())
    np.testing.assert_allclose(b.P, a.P, rtol=0, atol=1e-12 * np.abs(a.P).max())


# ------------------------------------------------------------------------------------------ NIS gate
def test_nis_gate_rejects_outlier():
    """A 30-sigma outlier on one gauge is gated out (x, P unchanged, flag set); all other samples pass."""
    pb = _linear_problem(seed=5, K=200)
    zs = pb["zs"].copy()
    k_out, g_out = 120, 2
    zs[k_out, g_out] += 30 * math.sqrt(pb["R"][g_out, g_out] + 1.0)
    h = _lin_h(pb["H"])
    s = UKFSettings(gate="joint", gate_probability=0.9999)
    run = run_ukf(pb["x0"], pb["P0"], zs, h, pb["Q"], pb["R"], settings=s)
    assert np.flatnonzero(run.gated).tolist() == [k_out]
    assert run.nis[k_out] > chi2.ppf(0.9999, N_Z)
    np.testing.assert_array_equal(run.x[k_out], run.x_prior[k_out])
    np.testing.assert_array_equal(run.P[k_out], run.P_prior[k_out])
    # Per-gauge gate: only the bad gauge is dropped and the sample still updates with the other 7.
    sg = replace(s, gate="per_gauge")
    f = UKF(run.x[k_out - 1], run.P[k_out - 1], h, pb["Q"], pb["R"], settings=sg)
    f.predict()
    xp, Pp, sig = f.x, f.P, f.sigmas
    r = f.update(zs[k_out])
    assert not r.gated and r.used.sum() == N_Z - 1 and not r.used[g_out]
    mask = np.arange(N_Z) != g_out
    ref = update(xp, Pp, sig, zs[k_out], h, pb["R"], mask)
    np.testing.assert_allclose(r.x, ref.x, rtol=0, atol=1e-14 * np.abs(ref.x).max())
    assert f.n_gated == 0


def test_nis_and_anees_within_95_percent_bands():
    """Consistent linear problem (m = 8): time-averaged NIS over K = 2000 in chi2(mK)/K's 95 % band
    ([7.825, 8.175], the notes' [7.83, 8.18] rounded); ANEES over M = 50 seeds at the last step in
    chi2(nM)/M's band ([4.16, 5.91] for n = 5)."""
    K, m = 2000, N_Z
    pb = _linear_problem(seed=11, K=K)
    run = run_ukf(pb["x0"], pb["P0"], pb["zs"], _lin_h(pb["H"]), pb["Q"], pb["R"])
    lo, hi = chi2.ppf([0.025, 0.975], m * K) / K
    assert (round(lo, 2), round(hi, 2)) == (7.83, 8.18)
    print(f"time-averaged NIS = {run.nis.mean():.3f} in [{lo:.3f}, {hi:.3f}]")
    assert lo <= run.nis.mean() <= hi

    M, Kn = 50, 60
    nees = np.empty(M)
    for i in range(M):
        p = _linear_problem(seed=100 + i, K=Kn)
        r = run_ukf(p["x0"], p["P0"], p["zs"], _lin_h(p["H"]), p["Q"], p["R"])
        e = p["xs"][-1] - r.x[-1]
        nees[i] = e @ np.linalg.solve(r.P[-1], e)
    lo, hi = chi2.ppf([0.025, 0.975], N_X * M) / M
    print(f"ANEES = {nees.mean():.3f} in [{lo:.3f}, {hi:.3f}]")
    assert lo <= nees.mean() <= hi


# -------------------------------------------------------------------------------- covariance safeguard
def test_non_pd_covariance_falls_back_and_counts():
    """A P with a negative eigenvalue does not raise; the eigenvalue-clipped square root is used and counted."""
    pb = _linear_problem(seed=6, K=3)
    V = np.linalg.qr(np.random.default_rng(0).normal(size=(N_X, N_X)))[0]
    P_bad = (V * np.array([1.0, 0.5, 0.2, 1e-3, -1e-2])) @ V.T
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(P_bad)
    f = UKF(pb["x0"], P_bad, _lin_h(pb["H"]), np.zeros((N_X, N_X)), pb["R"])
    f.predict()
    assert f.n_sqrt_fallback >= 1
    f.update(pb["zs"][0])
    for z in pb["zs"][1:]:
        f.step(z)
    assert np.all(np.isfinite(f.x)) and np.all(np.isfinite(f.P))
    # The clipped square root reproduces P with its negative eigenvalue raised to the floor.
    sig, nf = sigma_points(np.zeros(N_X), P_bad)
    w = sigma_weights(N_X)
    assert nf == 1
    P_sig = (sig.T * w.Wc) @ sig
    wr, Vr = np.linalg.eigh(P_bad)
    np.testing.assert_allclose(P_sig, (Vr * np.maximum(wr, 1e-12 * wr[-1])) @ Vr.T, atol=1e-12)


# ------------------------------------------------------------------------------------------------ wrap
def test_angle_mean_near_half_period():
    """An angle state at +T/2 - 0.01 T with sigma points straddling +-T/2 keeps its mean and variance."""
    s = UKFSettings(angle_indices=(1,), angle_periods=(T_CAGE,))
    x = np.array([0.3, 0.49 * T_CAGE])
    P = np.diag([0.1, (0.05 * T_CAGE) ** 2])
    sig, _ = sigma_points(x, P, s)
    assert sig[:, 1].max() > T_CAGE / 2  # the points do cross the boundary
    w = sigma_weights(2, s)
    assert abs(weighted_mean(sig, w.Wm, w.ang, w.per)[1] - x[1]) < 1e-15
    naive = w.Wm @ ((sig[:, 1] + T_CAGE / 2) % T_CAGE - T_CAGE / 2)
    assert abs(naive - x[1]) > 0.1 * T_CAGE  # what a wrap-unaware mean does
    Q = np.diag([1e-4, (0.01 * T_CAGE) ** 2])
    # Advance the phase across the boundary: fx batched over sigma points.
    fx = lambda sg, dt, p: sg + np.array([0.0, 0.03 * T_CAGE])  # noqa: E731
    r = predict(x, P, fx, Q, settings=s)
    assert -T_CAGE / 2 <= r.x[1] < -0.47 * T_CAGE
    assert r.x[1] == pytest.approx(0.52 * T_CAGE - T_CAGE, abs=1e-14)
    np.testing.assert_allclose(r.P, P + Q, rtol=1e-12)
    # Update from an angle measurement on the other side of the boundary pulls across it, not the long way.
    h = lambda sg, p: np.stack([np.cos(Z_BALLS * sg[:, 1]), np.sin(Z_BALLS * sg[:, 1])], axis=1)  # noqa: E731
    truth = -0.45 * T_CAGE
    z = np.array([math.cos(Z_BALLS * truth), math.sin(Z_BALLS * truth)])
    u = update(r.x, r.P, r.sigmas, z, h, 1e-4 * np.eye(2), settings=s)
    before, after = abs(r.x[1] - truth), abs(u.x[1] - truth)
    assert after < 0.5 * before and -T_CAGE / 2 <= u.x[1] < T_CAGE / 2


def test_settings_validation():
    with pytest.raises(ValueError):
        UKFSettings(angle_indices=(1,))
    with pytest.raises(ValueError):
        UKFSettings(gate="sometimes")
    with pytest.raises(ValueError):
        sigma_weights(3, UKFSettings(alpha=1.0, kappa=-3.0))
    w = sigma_weights(7)
    assert np.all(w.Wm >= 0) and np.all(w.Wc >= 0) and w.Wm.sum() == pytest.approx(1.0)
