"""Robustness contracts of the generic UKF (estimator/_ukf.py, issue 17 item 11).

(a) non-finite P, fx output, h output, S and z are detected, counted and recovered, or raise by setting;
(b) a scalar R (and Q) means R·I as in filterpy, a wrongly shaped one is refused;
(c) filterpy's hooks (``residual_z``, ``z_mean_fn``, ...) on a bearing-only track crossing ±π, where the
    result must equal filterpy's with the same hooks.
Oracle: filterpy 2.0's ``UnscentedKalmanFilter``. Fixed seeds; tolerances are stated at each assertion.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from scipy.linalg.lapack import dpotrf

from flexbearing.estimator import (
    NONFINITE_KINDS, UKF, NonFiniteError, UKFSettings, predict, run_filterpy, run_ukf, sigma_points, update)

RECOVER = UKFSettings(on_nonfinite="recover")


# ----------------------------------------------------------------------------- bearing-only tracking
# A target moving at constant velocity (state px, vx, py, vy [m, m/s]) seen by two bearing-only sensors.
# It passes west of both, so both true bearings cross ±pi (at py = 2000 m and at py = 0).
DT, K_BO = 1.0, 400
SENSORS = np.array([[0.0, 0.0], [0.0, 2000.0]])  # [m]
SIG_B = 0.01  # bearing noise [rad]


def _bo_fx(x, dt, p=None):
    y = np.array(x, dtype=float, copy=True)
    y[..., 0] += dt * y[..., 1]
    y[..., 2] += dt * y[..., 3]
    return y


def _bo_hx(x, p=None):
    """Bearings [rad] in (-pi, pi] of the target from each sensor; leading batch dimensions."""
    return np.arctan2(x[..., 2:3] - SENSORS[:, 1], x[..., 0:1] - SENSORS[:, 0])


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _residual_z(a, b):
    """Bearing difference wrapped into [-pi, pi): one vector or a batch (broadcasts), for filterpy and us."""
    return _wrap(np.subtract(a, b))


def _z_mean_fn(sigmas, Wm):
    """Circular weighted mean of each bearing column."""
    s = np.asarray(sigmas)
    return np.arctan2(Wm @ np.sin(s), Wm @ np.cos(s))


HOOKS = dict(residual_z=_residual_z, z_mean_fn=_z_mean_fn)


def _bo_problem(seed=0):
    rng = np.random.default_rng(seed)
    q = 0.01  # white-noise acceleration density [m^2/s^3]
    Q1 = q * np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]])
    Q = np.zeros((4, 4))
    Q[:2, :2] = Q[2:, 2:] = Q1
    Lq = np.linalg.cholesky(Q)
    xt = np.array([-4000.0, 5.0, 3000.0, -15.0])
    P0 = np.diag([50.0**2, 1.0, 50.0**2, 1.0])
    x0 = xt + np.sqrt(np.diag(P0)) * rng.normal(size=4)
    xs, zs = np.empty((K_BO, 4)), np.empty((K_BO, 2))
    for k in range(K_BO):
        xt = _bo_fx(xt, DT) + Lq @ rng.normal(size=4)
        xs[k] = xt
        zs[k] = _wrap(_bo_hx(xt) + SIG_B * rng.normal(size=2))
    masks = rng.random((K_BO, 2)) >= 0.05  # a sensor drops out now and then
    zs[150, 1] = np.nan
    return dict(x0=x0, P0=P0, Q=Q, R=SIG_B**2 * np.eye(2), xs=xs, zs=zs, masks=masks)


def _rms_pos(x, xs):
    return float(np.sqrt(np.mean(np.sum((x[:, [0, 2]] - xs[:, [0, 2]]) ** 2, axis=1))))


def test_bearing_only_crossing_pi_equals_filterpy_with_hooks():
    """Bearing-only track whose true bearings cross ±pi: with residual_z/z_mean_fn the fast UKF equals
    filterpy with the same hooks and sigma points to 1e-9 relative (state, each column's max |x|; P, to
    sigma_i sigma_j) over all 400 steps, dropped sensors and a NaN included; without the hooks it is lost
    (RMS position error > 20x the hooked filter's and > 500 m)."""
    pb = _bo_problem(seed=0)
    b = _bo_hx(pb["xs"])
    assert np.all(np.sum(np.abs(np.diff(b, axis=0)) > math.pi, axis=0) >= 1)  # both bearings do cross ±pi
    args = (pb["x0"], pb["P0"], pb["zs"], _bo_hx, pb["Q"], pb["R"])
    kw = dict(fx=_bo_fx, dt=DT, masks=pb["masks"])
    plain = run_ukf(*args, **kw)
    ours = run_ukf(*args, **kw, **HOOKS)
    ref = run_filterpy(*args, **kw, **HOOKS)
    scale = np.max(np.abs(ref.x), axis=0)
    sd = np.sqrt(np.einsum("kii->ki", ref.P))
    ex = np.max(np.abs(ours.x - ref.x) / scale)
    eP = np.max(np.abs(ours.P - ref.P) / (sd[:, :, None] * sd[:, None, :]))
    en = np.nanmax(np.abs(ours.nis - ref.nis) / ref.nis)
    r_plain, r_ours, r_ref = (_rms_pos(r.x, pb["xs"]) for r in (plain, ours, ref))
    print(f"RMS position error [m]: ours without hooks {r_plain:.1f}, with hooks {r_ours:.2f}, filterpy {r_ref:.2f};"
          f" max state err/scale {ex:.1e}, P err {eP:.1e}, NIS rel err {en:.1e}")
    assert ex < 1e-9 and eP < 1e-9 and en < 1e-9
    np.testing.assert_array_equal(ours.m, ref.m)
    assert ours.n_nonfinite["z"] == 1 and sum(ours.n_nonfinite.values()) == 1
    assert r_ours < 50.0 and r_plain > max(500.0, 20 * r_ours)


def test_hooks_in_class_equal_run_and_see_full_width():
    """The UKF class with hooks equals run_ukf bit for bit; z hooks get all n_z columns under a mask."""
    pb = _bo_problem(seed=1)
    seen = []

    def rz(a, b):
        seen.append(np.shape(a)[-1])
        return _residual_z(a, b)

    run = run_ukf(pb["x0"], pb["P0"], pb["zs"][:60], _bo_hx, pb["Q"], pb["R"], fx=_bo_fx, dt=DT,
                  masks=pb["masks"][:60], **HOOKS)
    f = UKF(pb["x0"], pb["P0"], _bo_hx, pb["Q"], pb["R"], fx=_bo_fx, dt=DT, residual_z=rz, z_mean_fn=_z_mean_fn)
    for k in range(60):
        f.step(pb["zs"][k], mask=pb["masks"][k])
        np.testing.assert_array_equal(f.x, run.x[k])
        np.testing.assert_array_equal(f.P, run.P[k])
    assert not pb["masks"][:60].all() and set(seen) == {2}


# ------------------------------------------------------------------------------------- non-finite values
N_X, N_Z = 3, 4
_rng = np.random.default_rng(21)
H = _rng.normal(size=(N_Z, N_X))
Q3 = 0.01 * np.eye(N_X)
R4 = 0.1 * np.eye(N_Z)
X0 = _rng.normal(size=N_X)
P0 = np.eye(N_X)
ZS = _rng.normal(size=(20, N_Z))


def _h(s, p=None):
    return s @ H.T


def _fx(s, dt, p=None):
    return 0.9 * s


def _filter(settings=UKFSettings(), **kw):
    return UKF(X0, P0, _h, Q3, R4, fx=_fx, settings=settings, **kw)


def test_dpotrf_accepts_nan():
    """Why the explicit check is needed: LAPACK's Cholesky reports success on a NaN matrix."""
    A = np.eye(3)
    A[1, 0] = A[0, 1] = np.nan
    assert dpotrf(A, lower=1, clean=1)[1] == 0


@pytest.mark.parametrize("where", [(0, 1), (1, 0), (2, 2)], ids=["upper", "lower", "diagonal"])
def test_nan_in_P_restores_last_finite_state(where):
    """A NaN written into P (any triangle: dpotrf reads one only) is detected at the next step, counted,
    logged once, and the filter goes on from its last finite (x, P): the same bits as a filter that never
    saw it. With on_nonfinite='raise' it raises a one-line NonFiniteError (a ValueError and a
    FloatingPointError), counted, the state left as it was."""
    ref = _filter(RECOVER)
    f = _filter(on_nonfinite="recover")
    for z in ZS[:5]:
        ref.step(z)
        f.step(z)
    f.P[where] = np.nan
    for z in ZS[5:]:
        ref.step(z)
        f.step(z)
    np.testing.assert_array_equal(f.x, ref.x)
    np.testing.assert_array_equal(f.P, ref.P)
    assert f.n_nonfinite["P"] == 1 and sum(f.n_nonfinite.values()) == 1

    g = _filter()
    g.step(ZS[0])
    g.P[where] = np.nan
    x_before = g.x.copy()
    with pytest.raises(NonFiniteError) as e:
        g.predict()
    assert isinstance(e.value, ValueError) and isinstance(e.value, FloatingPointError)
    assert e.value.kind == "P" and "\n" not in str(e.value) and "not finite" in str(e.value)
    assert g.n_nonfinite["P"] == 1
    np.testing.assert_array_equal(g.x, x_before)


def test_nan_state_in_pure_steps_always_raises():
    """The stateless predict/update have no finite state to fall back to: NonFiniteError in both modes."""
    P = P0.copy()
    P[0, 2] = np.nan
    for st in (UKFSettings(), RECOVER):
        with pytest.raises(NonFiniteError, match="not finite on entry"):
            predict(X0, P, _fx, Q3, settings=st)
        sig, _ = sigma_points(X0, P0)
        with pytest.raises(NonFiniteError) as e:
            update(X0, P, sig, ZS[0], _h, R4, settings=st)
        assert e.value.kind == "P"
    with pytest.raises(NonFiniteError):
        UKF(X0, P, _h, Q3, R4)
    with pytest.raises(NonFiniteError, match="x0 or P0"):
        run_ukf(X0, P, ZS, _h, Q3, R4)


def test_nonfinite_fx_rejects_prediction(caplog):
    """fx returning NaN (for one sigma point, at two steps): the prediction is rejected, x kept and P + Q
    returned (exactly), counted twice, logged once; 'raise' raises naming the kind."""
    bad = {3, 7}
    step = {"k": 0}

    def fx(s, dt, p=None):
        y = 0.9 * s
        if step["k"] in bad:
            y[2, 0] = np.nan
        return y

    f = UKF(X0, P0, _h, Q3, R4, fx=fx, on_nonfinite="recover")
    with caplog.at_level(logging.WARNING, logger="flexbearing.estimator._ukf"):
        for k, z in enumerate(ZS):
            step["k"] = k
            x, P = f.x.copy(), f.P.copy()
            r = f.predict()
            if k in bad:
                assert r.nonfinite == ("fx",)
                np.testing.assert_array_equal(f.x, x)
                np.testing.assert_array_equal(f.P, 0.5 * ((P + Q3) + (P + Q3).T))
            else:
                assert r.nonfinite == ()
            f.update(z)
    assert f.n_nonfinite["fx"] == 2 and sum(f.n_nonfinite.values()) == 2
    assert [r.message.count("fx returned non-finite") for r in caplog.records] == [1]
    assert np.isfinite(f.x).all() and np.isfinite(f.P).all()

    step["k"] = 3
    g = UKF(X0, P0, _h, Q3, R4, fx=fx)
    with pytest.raises(NonFiniteError, match="fx returned non-finite values at 1 of 7 sigma points") as e:
        g.predict()
    assert e.value.kind == "fx" and g.n_nonfinite["fx"] == 1


def test_nonfinite_hx_skips_update():
    """h returning NaN for a gauge taking part: update skipped, prior returned, no gauge used, counted;
    a NaN only in a masked gauge's column is not a fault. 'raise' raises."""

    def h(s, p=None):
        y = s @ H.T
        y[4, 1] = np.nan
        return y

    f = UKF(X0, P0, h, Q3, R4, fx=_fx, on_nonfinite="recover")
    f.predict()
    xp, Pp = f.x.copy(), f.P.copy()
    r = f.update(ZS[0])
    assert r.nonfinite == ("hx",) and not r.used.any() and r.m == 0 and math.isnan(r.nis)
    np.testing.assert_array_equal(f.x, xp)
    np.testing.assert_array_equal(f.P, Pp)
    assert f.n_nonfinite["hx"] == 1
    mask = np.arange(N_Z) != 1
    r = f.update(ZS[1], mask=mask)  # gauge 1 masked: its NaN column is discarded
    assert r.nonfinite == () and r.used.sum() == N_Z - 1 and f.n_nonfinite["hx"] == 1

    g = UKF(X0, P0, h, Q3, R4, fx=_fx)
    g.predict()
    with pytest.raises(NonFiniteError, match="h returned non-finite") as e:
        g.update(ZS[0])
    assert e.value.kind == "hx"


def test_nonfinite_S_and_z():
    """A non-finite R makes S non-finite: update skipped ('S'). Non-finite z entries are missing data in
    both modes: dropped like a mask (same bits), counted as 'z', never raised."""
    pr = predict(X0, P0, _fx, Q3)
    Rbad = R4.copy()
    Rbad[2, 2] = np.inf
    r = update(pr.x, pr.P, pr.sigmas, ZS[0], _h, Rbad, settings=RECOVER)
    assert r.nonfinite == ("S",)
    np.testing.assert_array_equal(r.x, pr.x)
    with pytest.raises(NonFiniteError, match="innovation covariance S"):
        update(pr.x, pr.P, pr.sigmas, ZS[0], _h, Rbad)
    with pytest.raises(ValueError, match="finite"):
        UKF(X0, P0, _h, Q3, Rbad)

    z = ZS[0].copy()
    z[3] = np.nan
    for st in (UKFSettings(), RECOVER):
        a = update(pr.x, pr.P, pr.sigmas, z, _h, R4, settings=st)
        b = update(pr.x, pr.P, pr.sigmas, ZS[0], _h, R4, mask=np.arange(N_Z) != 3, settings=st)
        assert a.nonfinite == ("z",) and b.nonfinite == ()
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.P, b.P)
    # a NaN only at a masked gauge is not counted
    c = update(pr.x, pr.P, pr.sigmas, z, _h, R4, mask=np.arange(N_Z) != 3)
    assert c.nonfinite == ()
    f = UKF(X0, P0, _h, Q3, R4)
    f.step(np.full(N_Z, np.nan))
    assert f.n_nonfinite["z"] == 1 and f.n_steps == 1


def test_run_ukf_counts_and_raise_names_the_sample(caplog):
    """run_ukf under 'recover' counts every rejected step (each kind logged once per run); under 'raise' the
    error names the sample. On finite data both settings give the same bits."""
    calls = {"n": 0}

    def h(s, p):
        calls["n"] += 1
        y = s @ H.T
        if p in (4, 9):
            y[0, 0] = np.nan
        return y

    params = list(range(len(ZS)))
    with caplog.at_level(logging.WARNING, logger="flexbearing.estimator._ukf"):
        run = run_ukf(X0, P0, ZS, h, Q3, R4, fx=_fx, params=params, settings=RECOVER)
    assert run.n_nonfinite == {**dict.fromkeys(NONFINITE_KINDS, 0), "hx": 2}
    assert len(caplog.records) == 1 and "sample 4" in caplog.records[0].message
    assert run.m[4] == 0 and run.m[9] == 0 and np.isfinite(run.x).all()
    np.testing.assert_array_equal(run.x[4], run.x_prior[4])
    with pytest.raises(NonFiniteError, match=r"^run_ukf, sample 4: UKF update: h returned non-finite"):
        run_ukf(X0, P0, ZS, h, Q3, R4, fx=_fx, params=params)
    a = run_ukf(X0, P0, ZS, _h, Q3, R4, fx=_fx)
    b = run_ukf(X0, P0, ZS, _h, Q3, R4, fx=_fx, settings=RECOVER)
    for u, v in zip(a[:8], b[:8]):
        np.testing.assert_array_equal(u, v)
    assert sum(a.n_nonfinite.values()) == 0


def test_on_nonfinite_validation():
    with pytest.raises(ValueError, match="on_nonfinite"):
        UKFSettings(on_nonfinite="ignore")
    assert UKFSettings().on_nonfinite == "raise"
    assert _filter(on_nonfinite="recover").settings.on_nonfinite == "recover"


# --------------------------------------------------------------------------------------- scalar noise
def _filterpy_one_step(R_arg):
    """One filterpy predict/update of the linear problem with ``update(z, R=R_arg)``."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    pts = MerweScaledSigmaPoints(N_X, 1.0, 2.0, 0.0)
    f = UnscentedKalmanFilter(N_X, N_Z, 1.0, hx=lambda s: s @ H.T, fx=lambda s, dt: 0.9 * s, points=pts)
    f.x, f.P, f.Q = X0.copy(), P0.copy(), Q3.copy()
    f.predict()
    f.update(ZS[0], R=R_arg)
    return f


def test_scalar_R_means_R_times_identity_as_filterpy():
    """A scalar (or 0-d) R equals R·I bit for bit and equals filterpy's update(z, R=scalar) to 1e-12; the old
    reading, R added to every element of S, gives a different answer. Works under a mask too."""
    r = 0.3
    pr = predict(X0, P0, _fx, Q3)
    a = update(pr.x, pr.P, pr.sigmas, ZS[0], _h, r)
    a0 = update(pr.x, pr.P, pr.sigmas, ZS[0], _h, np.array(r))
    b = update(pr.x, pr.P, pr.sigmas, ZS[0], _h, r * np.eye(N_Z))
    for u in (a, a0):
        np.testing.assert_array_equal(u.x, b.x)
        np.testing.assert_array_equal(u.P, b.P)
    fp = _filterpy_one_step(r)
    np.testing.assert_allclose(a.x, fp.x, rtol=0, atol=1e-12 * np.abs(fp.x).max())
    np.testing.assert_allclose(a.P, fp.P, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.S, fp.S, rtol=1e-12)
    old = update(pr.x, pr.P, pr.sigmas, ZS[0], _h, np.full((N_Z, N_Z), r))  # what a broadcast scalar meant
    assert np.max(np.abs(old.x - b.x)) > 1e-3
    m = update(pr.x, pr.P, pr.sigmas, ZS[0], _h, r, mask=np.arange(N_Z) != 2)
    mb = update(pr.x, pr.P, pr.sigmas, ZS[0], _h, r * np.eye(N_Z), mask=np.arange(N_Z) != 2)
    np.testing.assert_array_equal(m.x, mb.x)
    # The class and the runs: scalar R and Q equal their matrices; run_filterpy gives filterpy R·I and Q·I.
    run_s = run_ukf(X0, P0, ZS, _h, 0.01, r, fx=_fx)
    run_m = run_ukf(X0, P0, ZS, _h, Q3, r * np.eye(N_Z), fx=_fx)
    ref = run_filterpy(X0, P0, ZS, _h, 0.01, r, fx=_fx)
    np.testing.assert_array_equal(run_s.x, run_m.x)
    np.testing.assert_allclose(run_s.x, ref.x, rtol=0, atol=1e-11 * np.abs(ref.x).max())
    f = UKF(X0, P0, _h, 0.01, r, fx=_fx)
    for z in ZS:
        f.step(z)
    np.testing.assert_array_equal(f.x, run_s.x[-1])


def test_wrongly_shaped_noise_is_refused():
    """R as (n_z,) would broadcast row-wise into S, Q as (n_x,) into P: both refused with the shape named."""
    pr = predict(X0, P0, _fx, Q3)
    with pytest.raises(ValueError, match=r"R must be a scalar .* \(4, 4\) matrix, got shape \(4,\)"):
        update(pr.x, pr.P, pr.sigmas, ZS[0], _h, np.diag(R4))
    with pytest.raises(ValueError, match=r"got shape \(3, 3\)"):
        update(pr.x, pr.P, pr.sigmas, ZS[0], _h, np.eye(3))
    with pytest.raises(ValueError, match=r"Q must be a scalar .* \(3, 3\) matrix, got shape \(3,\)"):
        predict(X0, P0, _fx, np.diag(Q3))
    with pytest.raises(ValueError, match="Q must be"):
        UKF(X0, P0, _h, np.ones(3), R4)
    with pytest.raises(ValueError, match="R must be"):
        UKF(X0, P0, _h, Q3, np.ones(4))
    with pytest.raises(ValueError, match="R must be"):
        run_ukf(X0, P0, ZS, _h, Q3, np.ones(4))
    np.testing.assert_array_equal(predict(X0, P0, _fx, 0.01).P, predict(X0, P0, _fx, Q3).P)
