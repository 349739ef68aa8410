"""The bearing model in CasADi (estimator/_casadi_model.py) and the compiled tangent (estimator/_tangent.py).

Oracles: the NumPy model ``StrainMeasurement`` (flexible state by Newton, direction-resolved strain) and,
for the tangent, the CasADi rootfinder with its implicit-function derivative. The equations are the same,
so agreement is to round-off; the stated tolerance is 1e-9 of each quantity's scale (max |.| of the batch).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from flexbearing.estimator import CasadiBearingModel, FastStrainMeasurement, tangent_batch
from flexbearing.model import StrainMeasurement, ball_set, hbu3
from flexbearing.replay import default_ring_model

RTOL = 1e-9


@pytest.fixture(scope="module")
def meas(fe_cache):
    from flexbearing.replay import estimator_strain_model

    return StrainMeasurement(ball_set(hbu3()), default_ring_model().truncated(6), estimator_strain_model())


@pytest.fixture(scope="module")
def cm(meas):
    # the exact Fourier compliance, so the NumPy model is the oracle without the table's 1e-6
    return CasadiBearingModel(FastStrainMeasurement(meas, theta="series"))


def _cases(seed, n=6):
    rng = np.random.default_rng(seed)
    d = np.column_stack([rng.normal(0, 20e-6, (n, 3)), rng.normal(0, 1e-4, (n, 2))])
    cage = rng.uniform(-np.pi, 3 * np.pi, (n, 2))
    return d, cage


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size == b.size:
        a, b = a.reshape(b.shape), b
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_forward_equals_numpy_model(meas, cm):
    """Random displacements and per-row cage phases (some balls unloaded): strains, loads (eq. 12) and
    the ring's compatibility residual G at the NumPy model's modal coordinates."""
    d, cage = _cases(1)
    fs = meas.state(d, cage)
    ref_eps = meas.strain_of(fs.state)
    ref_F = fs.state.loads
    geom = cm.geometry(cage)
    for k in range(d.shape[0]):
        G, F, eps = cm.forward(d[k], fs.modal[k], geom[k])
        assert _rel(eps, ref_eps[k]) < RTOL
        assert _rel(F, ref_F[k]) < RTOL
        assert float(np.abs(np.asarray(G)).max()) < 1e-9 * float(np.abs(fs.modal[k]).max())
    # the CasADi Newton on G alone reproduces the NumPy flexible state
    eps_c, F_c = cm.strain(d[0], cage[0])
    assert _rel(eps_c, ref_eps[0]) < RTOL and _rel(F_c, ref_F[0]) < RTOL
    # some of the cases have unloaded balls (the contact law's max(., 0) is exercised)
    assert np.any(fs.state.Q == 0.0)


def test_inverse_recovers_displacement(meas, cm):
    """The rootfinder inverse: the displacement and strains that carry the NumPy model's loads."""
    d, cage = _cases(2, n=4)
    d[:, 2] += 15e-6  # axially preloaded so all cases carry load
    fs = meas.state(d, cage)
    ref_eps = meas.strain_of(fs.state)
    geom = cm.geometry(cage)
    for k in range(d.shape[0]):
        u, eps = cm.inverse(fs.state.loads[k], geom[k], np.zeros(cm.n_u))
        u = np.asarray(u).ravel()
        assert np.abs(u[:5] - d[k]).max() < RTOL * np.abs(d[k]).max() * 10
        assert _rel(eps, ref_eps[k]) < RTOL


def test_tangent_equals_rootfinder_derivative(meas, cm):
    """tangent_batch: value and ∂ε/∂F equal the rootfinder's and its implicit-function derivative."""
    fast = cm.fast
    cage = np.cumsum(np.full((5, 2), 0.37), axis=0)
    F = np.tile([4900.0, -700.0, 3000.0, -100.0, -900.0], (5, 1)) + np.arange(5)[:, None] * 50.0
    U = np.zeros((5, cm.n_u))
    eps0, E, S, ok, dz = tangent_batch(fast, F, cage, U, tol=1e-9)
    assert ok.all()
    x = ca.MX.sym("F", 5)
    g = ca.MX.sym("g", cm.n_geom)
    u0 = ca.MX.sym("u0", cm.n_u)
    uu, e = cm.inverse(x, g, u0)
    f = ca.Function("f", [x, g, u0], [e, ca.jacobian(e, x), ca.jacobian(uu, x)])
    geom = cm.geometry(cage)
    for k in range(5):
        e_c, J_c, S_c = f(F[k], geom[k], np.zeros(cm.n_u))
        assert _rel(eps0[k], e_c) < RTOL
        assert _rel(E[k], J_c) < RTOL
        assert _rel(S[k], S_c) < 1e-8
    # finite-difference check of E, independent of CasADi (central, 1 N / 0.1 N m)
    h = np.array([1.0, 1.0, 1.0, 0.1, 0.1])
    for j in range(5):
        Fp, Fm = F[:1].copy(), F[:1].copy()
        Fp[0, j] += h[j]
        Fm[0, j] -= h[j]
        ep = tangent_batch(fast, Fp, cage[:1], U[:1].copy(), tol=1e-9)[0]
        em = tangent_batch(fast, Fm, cage[:1], U[:1].copy(), tol=1e-9)[0]
        assert _rel((ep - em)[0] / (2 * h[j]), E[0][:, j]) < 1e-5
    # ∂ε/∂z of the gauge positions is returned (the estimator's strain model has it)
    assert np.abs(dz).max() > 0
    # an inverse stopped before convergence is flagged, and its tangent is that of the last iterate (the
    # Jacobian there is factored), not garbage: within a factor 2 of the converged one
    eps1, E1, _, ok1, _ = tangent_batch(fast, F, cage, np.zeros((5, cm.n_u)), tol=1e-9, max_iter=1)
    assert not ok1.any()
    assert np.all(np.isfinite(E1)) and np.abs(E1).max() < 2 * np.abs(E).max()


def test_smoothing_effect_is_bounded(meas, cm):
    """With the smoothed contact law the ball loads move by at most the documented bound."""
    sm = CasadiBearingModel(cm.fast, smooth=1e-8)
    assert 0 < sm.smoothing_bound() < 1.0  # N, for ε = 10 nm
    d, cage = _cases(3)
    fs = meas.state(d, cage)
    geom = cm.geometry(cage)
    u = np.concatenate([d[0], fs.modal[0]])
    Q_exact = np.asarray(cm.residual(u, np.zeros(5), geom[0])[3]).ravel()
    Q_smooth = np.asarray(sm.residual(u, np.zeros(5), geom[0])[3]).ravel()
    assert np.abs(Q_smooth - Q_exact).max() <= sm.smoothing_bound() * (1 + 1e-9)
    assert np.abs(Q_smooth - Q_exact).max() > 0
    with pytest.raises(ValueError, match="smooth"):
        CasadiBearingModel(cm.fast, smooth=-1.0)
