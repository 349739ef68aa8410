"""Contracts of the bearing MHE (estimator/_bearing_mhe.py) on data from its own model (fixed seeds).

The loads are random walks of the MHE's process; the strain is the estimator's model at those loads and at
known per-row cage phases, plus gauge offsets and 1 µε white noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexbearing.estimator import BearingMHE, BearingMHEConfig, BearingUKF, BearingUKFConfig, tangent_batch
from flexbearing.model import StrainMeasurement, ball_set, hbu3
from flexbearing.replay import default_ring_model

F_TRUE = np.array([4900.0, -700.0, 2000.0, -100.0, -900.0])


@pytest.fixture(scope="module")
def ukf(fe_cache):
    from flexbearing.replay import estimator_strain_model

    meas = StrainMeasurement(ball_set(hbu3()), default_ring_model().truncated(6), estimator_strain_model())
    return BearingUKF(meas, BearingUKFConfig(), theta="table")


def _data(ukf, K, seed, sigma=1e-6, F_base=F_TRUE):
    rng = np.random.default_rng(seed)
    t = np.arange(K) * 5e-4
    cage = np.column_stack([0.04 + 43.0 * t, -0.02 + 42.6 * t])  # per-row cage phases [rad]
    F = F_base + np.column_stack([300 * np.sin(2 * np.pi * 3 * t), 100 * np.sin(2 * np.pi * 2 * t),
                                  200 * np.cos(2 * np.pi * 1.5 * t), 10 * np.sin(2 * np.pi * t),
                                  20 * np.cos(2 * np.pi * 2.5 * t)])
    U = np.zeros((K, 5 + ukf.fast.n_coords))
    eps, *_ = tangent_batch(ukf.fast, F, cage, U, tol=1e-6)
    bias = rng.normal(0, 3e-6, ukf.n_gauges)
    y = eps + bias + rng.normal(0, sigma, eps.shape)
    return y, cage, F, bias, U[:, :5].copy()


def _run(bm, y, cage, delta, F0, b0, dt=5e-4, mask=None):
    bm.start(F0, np.diag([500.0, 500.0, 500.0, 50.0, 50.0]) ** 2, b0=b0)
    mask = np.ones(y.shape, bool) if mask is None else mask
    return bm.run(y, mask, cage, delta, np.full(y.shape[0], dt))


def test_tracks_its_own_model(ukf):
    """gn-rti (the default): after half a window the loads are within 4σ of the truth at every sample,
    the average NIS per gauge is near 1 (below: R also holds the gauge-position term), no update fails, and the reported 1σ is not vacuous."""
    # noise at the MHE's R (gauge noise and model error, 1 µε each)
    y, cage, F, bias, delta = _data(ukf, 400, seed=1, sigma=np.sqrt(2) * 1e-6)
    bm = BearingMHE(ukf, BearingMHEConfig())
    r = _run(bm, y, cage, delta, F[0] + [300, -200, 400, 20, -30], bias + 1e-6)
    k = slice(100, None)
    z = np.abs(r.loads[k] - F[k]) / np.sqrt(np.einsum("kii->ki", r.P_loads[k]))
    assert z.max() < 4.0, z.max(0)
    sig = np.sqrt(np.einsum("kii->ki", r.P_loads[k])).mean(0)
    assert np.all(sig < [400, 400, 800, 60, 60]), sig
    nis = np.nanmean(r.nis[k] / r.nis_dof[k])
    assert 0.6 < nis < 1.3, nis
    assert bm.summary()["failed_updates"] == 0
    assert r.solved.sum() == 40  # every stride (10) samples
    # the displacement output carries the loads (eq. 12 through the flexible inverse)
    # (within 4σ of its own covariance S P Sᵀ, S = ∂δ/∂F)
    zd = np.abs(r.delta[k] - delta[k]) / np.sqrt(np.einsum("kii->ki", r.P_delta[k]))
    assert zd.max() < 4.0, zd.max(0)
    # the offsets are estimated
    assert np.abs(r.bias[-1] - bias).max() < 2e-6


def test_tangent_equals_exact_casadi_model(ukf):
    """The relinearised tangent and the CasADi rootfinder in the NLP give the same converged solution
    (gn-sqp) of the first window, to the relinearisation tolerance (1 N, 0.1 N m); the generic version of
    this (a nonlinear h and its tangent, every window, 1e-7) is in test_mhe.py.

    Later windows are not compared: the SQP on the exact model converges slowly there (seen: 100 iterations
    without meeting tol 1e-6 at the second window, where the relinearised tangent converges in 3 re-solves),
    and a failed window changes the arrival history of the next."""
    y, cage, F, bias, delta = _data(ukf, 10, seed=2, F_base=np.array([3000.0, -500.0, 8000.0, -100.0, -600.0]))
    cfg = BearingMHEConfig(window=10, stride=10, solver="gn-sqp", huber=None, tol=1e-6, max_iter=100)
    a = _run(BearingMHE(ukf, cfg), y, cage, delta, F[0] + 200.0, bias)
    b = _run(BearingMHE(ukf, cfg.replace(model="exact")), y, cage, delta, F[0] + 200.0, bias)
    assert a.solved[0] and b.solved[0] and not a.failed.any() and not b.failed.any()
    d = np.abs(a.loads[0] - b.loads[0])
    assert np.all(d < [1.0, 1.0, 1.0, 0.1, 0.1]), d
    assert np.abs(a.P_loads[0] - b.P_loads[0]).max() < 1e-3 * np.abs(b.P_loads[0]).max()
    # and both moved away from the 200 N start (the check is not trivial)
    assert np.abs(a.loads[0] - (F[0] + 200.0)).max() > 20.0


def test_masked_gauge_and_huber_outlier(ukf):
    """A masked gauge drops out (the estimate does not see its garbage); a 300 µε spike on one gauge moves
    the Huber MHE's loads by less than 10 % of what it moves the quadratic one."""
    y, cage, F, bias, delta = _data(ukf, 120, seed=3)
    mask = np.ones(y.shape, bool)
    mask[:, 3] = False
    ybad = y.copy()
    ybad[:, 3] = 5e-3
    r0 = _run(BearingMHE(ukf, BearingMHEConfig()), y, cage, delta, F[0], bias, mask=mask)
    r1 = _run(BearingMHE(ukf, BearingMHEConfig()), ybad, cage, delta, F[0], bias, mask=mask)
    assert np.allclose(r0.loads, r1.loads, rtol=0, atol=1e-6)
    assert np.all(r1.nis_dof == ukf.n_gauges - 1)
    spike = y.copy()
    spike[59:61, 5] += 300e-6
    base = _run(BearingMHE(ukf, BearingMHEConfig(huber=3.0)), y, cage, delta, F[0], bias)
    hub = _run(BearingMHE(ukf, BearingMHEConfig(huber=3.0)), spike, cage, delta, F[0], bias)
    quad = _run(BearingMHE(ukf, BearingMHEConfig(huber=None)), spike, cage, delta, F[0], bias)
    quad0 = _run(BearingMHE(ukf, BearingMHEConfig(huber=None)), y, cage, delta, F[0], bias)
    k = slice(60, 100)
    dh = np.abs(hub.loads[k] - base.loads[k]).max(0)
    dq = np.abs(quad.loads[k] - quad0.loads[k]).max(0)
    assert dq[0] > 50.0  # the spike matters to the quadratic MHE
    assert np.all(dh <= 0.1 * dq + 1e-6), (dh, dq)


def test_config_validation():
    with pytest.raises(ValueError, match="stride"):
        BearingMHEConfig(window=10, stride=20)
    with pytest.raises(ValueError, match="solver"):
        BearingMHEConfig(solver="newton")
    with pytest.raises(ValueError, match="unknown key"):
        BearingMHEConfig.from_dict({"windw": 40})
    assert BearingMHEConfig.from_dict({"window": 50, "load_limit": [1, 2, 3, 4, 5]}).load_limit == (1, 2, 3, 4, 5)


def test_position_states_take_up_axial_gauge_offsets(ukf):
    """Strain of gauges mounted 0.3–0.5 mm off their axial place (first order: ε + dε/dz · Δz, the FE
    study's derivative; 0.5–1.5 µε here, systematic): with position states the MHE's force error is lower
    than with the white R term, and the estimated offsets mostly have the sign of the true ones where the
    strain is most sensitive to them."""
    K = 600
    y, cage, F, bias, delta = _data(ukf, K, seed=5)
    rng = np.random.default_rng(6)
    dz_true = rng.choice([-1.0, 1.0], ukf.n_gauges) * rng.uniform(3e-4, 5e-4, ukf.n_gauges)
    U = np.zeros((K, 5 + ukf.fast.n_coords))
    *_, dedz = tangent_batch(ukf.fast, F, cage, U, tol=1e-6)
    y = y + dedz * dz_true
    errs = {}
    for pos in (False, True):
        bm = BearingMHE(ukf, BearingMHEConfig(position_states=pos))
        r = _run(bm, y, cage, delta, F[0], bias)
        errs[pos] = np.sqrt(((r.loads[200:] - F[200:]) ** 2).mean(0))
        if pos:
            z = bm.mhe.window[1][-1][bm._iz] * bm._D[bm._iz]
            sens = np.abs(dedz).mean(0) * 4e-4 > 0.8e-6  # 0.4 mm moves the strain by > 0.8 µε (noise: 1 µε)
            assert sens.sum() >= 3
            agree = np.sign(z[sens]) == np.sign(dz_true[sens])
            assert agree.mean() >= 0.75, (z, dz_true, sens)
    assert errs[True][:3].sum() < 0.7 * errs[False][:3].sum(), errs
    with pytest.raises(ValueError, match="position_states"):
        BearingMHE(ukf, BearingMHEConfig(position_states=True, bias_states=False))
