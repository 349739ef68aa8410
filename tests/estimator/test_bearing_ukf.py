"""The bearing UKF (estimator/_bearing_ukf.py): filterpy equivalence, the NumPy-model oracle, contracts.

Oracles: ``filterpy.kalman.UnscentedKalmanFilter`` with the same single-point model (``run_filterpy_reference``)
and the generic NumPy UKF (``estimator/_ukf.py``, itself tested against filterpy and the Kalman filter).
Tolerance for equivalence: 1e-9 of each state's scale (its prior 1σ), flexible solves converged to 1e-9 N.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexbearing.estimator._bearing_ukf import BearingUKF, BearingUKFConfig, run_filterpy_reference
from flexbearing.model import ball_set, hbu3
from flexbearing.model._measurement import StrainMeasurement
from flexbearing.model._strain import StrainModel
from flexbearing.replay._ringfile import default_ring_model


@pytest.fixture(scope="module")
def meas(fe_cache):
    """The estimator's model: M = 6, direction-resolved strain with its axial derivative."""
    from flexbearing.replay import _truth

    sm = _truth.estimator_strain_model()
    assert sm.G_rz is not None and sm.G_rz_dz is not None
    return StrainMeasurement(ball_set(hbu3()), default_ring_model().truncated(6), sm)


def _data(ukf, K, seed, masked=True):
    """Strain of slowly varying loads (with gauge offsets) plus 1 µε noise; some gauges masked."""
    rng = np.random.default_rng(seed)
    lay = ukf.layout
    x, _, cw = ukf.initial([0.03, -0.05], [4900.0, -700.0, 300.0, -100.0, -900.0])
    speed, dt = 104.7, 5e-4
    z = np.empty((K, ukf.n_gauges))
    xt = x.copy()
    if lay.bias:
        xt[lay.i_bias:lay.i_bias + ukf.n_gauges] = rng.normal(0, 3e-6, ukf.n_gauges)
    for k in range(K):
        xt = ukf.fx_point(xt, dt, speed)
        xt[lay.loads] += rng.normal(0, 1.0, 5) * [1, 1, 1, 0.1, 0.1]
        z[k] = ukf.hx_point(xt, cw) + rng.normal(0, 1e-6, ukf.n_gauges)
    valid = np.ones(z.shape, bool)
    if masked:
        valid[5:9, 2] = False
        valid[12, :] = False
        z[20, 6] = np.nan
    return x, z, valid, np.full(K, speed), np.full(K, dt)


def test_fast_path_equals_filterpy(meas):
    cfg = BearingUKFConfig(gate="off", tol=1e-9, gauge_errors="estimate", position_mode="estimate")
    ukf = BearingUKF(meas, cfg, theta="series")
    x0, z, valid, speed, dt = _data(ukf, 40, 1)
    _, P0, cw0 = ukf.initial(x0[:2], x0[ukf.layout.loads])
    P0 = P0 * 0.05
    r = ukf.run_block(x0.copy(), P0.copy(), cw0.copy(), z, valid, speed, dt)
    xs, Ps, nis = run_filterpy_reference(ukf, x0, P0, cw0, z, valid, speed, dt)
    scale = np.sqrt(np.diag(P0))
    err = np.abs(r.x - xs) / scale
    assert err.max() < 1e-9, f"max relative state difference {err.max():.2e}"
    assert np.allclose(r.sigma, np.sqrt(np.einsum("kii->ki", Ps)), rtol=1e-7, atol=0)
    ok = np.isfinite(nis)
    assert np.array_equal(ok, np.isfinite(r.nis))
    assert np.allclose(r.nis[ok], nis[ok], rtol=1e-7)
    assert r.nis_dof[12] == 0 and r.nis_dof[5] == 7 and r.nis_dof[20] == 7


def test_kernel_equals_numpy_ukf(meas):
    """One block of the compiled filter equals the generic UKF with the single-point model."""
    from flexbearing.estimator._ukf import UKFSettings, run_ukf

    ukf = BearingUKF(meas, BearingUKFConfig(gate="off", tol=1e-10, position_mode="estimate"), theta="series")
    x0, z, valid, speed, dt = _data(ukf, 25, 2)
    _, P0, cw = ukf.initial(x0[:2], x0[ukf.layout.loads])
    P0 = P0 * 0.05
    st = UKFSettings(angle_indices=(0, 1), angle_periods=tuple(ukf.period), process_noise="density")
    fx = lambda s, dt_, p: np.array([ukf.fx_point(v, dt_, p) for v in s])  # noqa: E731
    h = lambda s, p: np.array([ukf.hx_point(v, cw) for v in s])  # noqa: E731
    ref = run_ukf(x0, P0, z, h, np.diag(ukf.q), np.diag(ukf.rdiag), fx=fx, dt=dt, params=list(speed),
                  masks=valid, settings=st)
    r = ukf.run_block(x0.copy(), P0.copy(), cw.copy(), z, valid, speed, dt)
    scale = np.sqrt(np.diag(P0))
    assert (np.abs(r.x - ref.x) / scale).max() < 1e-7


def test_displacement_against_posterior_push(meas):
    """The displacement conditioned like an augmented state agrees with the bearing model's inverse at the
    posterior mean within a tenth of its 1σ, and the loads are the load states."""
    ukf = BearingUKF(meas, BearingUKFConfig(), theta="series")
    x0, z, valid, speed, dt = _data(ukf, 60, 3, masked=False)
    _, P0, cw = ukf.initial(x0[:2], x0[ukf.layout.loads])
    x, P = x0.copy(), P0 * 0.05
    r = ukf.run_block(x, P, cw, z, valid, speed, dt)
    _, d_mean, _ = ukf.solve_point(r.x[-1], cw)
    sd = np.sqrt(np.diag(r.P_delta[-1]))
    assert np.all(np.abs(r.delta[-1] - d_mean) < 0.1 * sd)
    assert np.array_equal(r.loads, r.x[:, ukf.layout.loads])
    assert np.allclose(r.P_loads[-1], P[ukf.layout.loads, ukf.layout.loads])


def test_per_gauge_gate_drops_a_spike(meas):
    ukf = BearingUKF(meas, BearingUKFConfig(gate="per_gauge"), theta="series")
    x0, z, valid, speed, dt = _data(ukf, 30, 4, masked=False)
    z[25, 3] += 200e-6  # a 200 µε spike on gauge 3
    _, P0, cw = ukf.initial(x0[:2], x0[ukf.layout.loads])
    r = ukf.run_block(x0.copy(), P0 * 0.05, cw, z, valid, speed, dt)
    assert r.rejected[25, 3] and r.rejected.sum() == 1
    assert r.nis_dof[25] == 7 and not r.used[25, 3] and r.used[25].sum() == 7


def test_acquisition_finds_the_cage_phases(meas):
    ukf = BearingUKF(meas, BearingUKFConfig(), theta="series")
    x0, z, valid, speed, dt = _data(ukf, 60, 5, masked=False)
    a = ukf.acquire(z, valid, speed, dt)
    T = ukf.period
    err = (a.cage - x0[:2] + T / 2) % T - T / 2
    assert np.all(np.abs(err) < 0.03 * T), err  # 0.7°; the UKF starts with σ = T/24
    # offsets of 3 µε (drawn) are confounded with the loads over one window: within the UKF's initial 1σ
    assert np.all(np.abs(a.loads - x0[ukf.layout.loads]) < [500, 500, 500, 50, 50])


def test_single_point_model_equals_numpy(meas):
    """hx of one state = the NumPy flexible inverse at its loads, direction-resolved strain with the axial
    gauge shifts, gains and offsets (eqs. 1–19 and the observation model)."""
    from flexbearing.model._flexible import solve_flexible

    ukf = BearingUKF(meas, BearingUKFConfig(gain_states=True, tol=1e-10), theta="series")
    lay = ukf.layout
    assert lay.position and lay.gain and lay.bias
    rng = np.random.default_rng(9)
    x, _, cw = ukf.initial([0.11, -0.07], [4900.0, -700.0, -2000.0, -100.0, 1000.0])
    G = ukf.n_gauges
    x[lay.i_bias:lay.i_bias + G] = rng.normal(0, 5e-6, G)
    x[lay.i_gain:lay.i_gain + G] = rng.normal(0, 0.02, G)
    x[lay.i_position:lay.i_position + G] = rng.normal(0, 0.3e-3, G)
    z = ukf.hx_point(x, cw)
    sol, fs = solve_flexible(meas.balls, meas.ring, x[lay.loads], x[lay.cage])
    ref = meas.strain_of(fs.state, 1 + x[lay.i_gain:lay.i_gain + G], x[lay.i_bias:lay.i_bias + G],
                         x[lay.i_position:lay.i_position + G])
    assert np.abs(z - ref).max() < 1e-9 * np.abs(ref).max()
    _, d, _ = ukf.solve_point(x, cw)
    assert np.allclose(d, sol.displacement, rtol=0, atol=1e-12)


def test_config_errors():
    with pytest.raises(ValueError, match="unknown key"):
        BearingUKFConfig.from_dict({"q_lodas": [1, 2, 3, 4, 5]})
    with pytest.raises(ValueError, match="q_loads: expected 5"):
        BearingUKFConfig(q_loads=(1.0, 2.0))
    with pytest.raises(ValueError, match="gate"):
        BearingUKFConfig(gate="sometimes")
    with pytest.raises(ValueError, match="cannot both be 0"):
        BearingUKFConfig(noise_rms=0.0, model_error_rms=0.0)


def test_load_step_is_a_maneuver_not_an_outlier(meas):
    """A 2 kN step in Fx makes every gauge disagree at once: kept (maneuver), not gated; the filter follows.
    A spike on one gauge is still rejected (test_per_gauge_gate_drops_a_spike)."""
    ukf = BearingUKF(meas, BearingUKFConfig(gate="per_gauge"), theta="series")
    lay = ukf.layout
    x0, z, valid, speed, dt = _data(ukf, 200, 6, masked=False)
    xs = x0.copy()
    cw = ukf.initial(x0[:2], x0[lay.loads])[2]
    xs[lay.loads.start] += 2000.0
    for k in range(100, 200):  # the same strain model, loads stepped by +2 kN Fx at sample 100
        xs = ukf.fx_point(xs, dt[k], speed[k]) if k > 100 else xs
    _, P0, cw = ukf.initial(x0[:2], x0[lay.loads])
    z2 = z.copy()
    xt = x0.copy()
    rng = np.random.default_rng(11)
    for k in range(200):
        xt = ukf.fx_point(xt, dt[k], speed[k])
        if k == 100:
            xt[lay.loads.start] += 2000.0
        if k >= 100:
            z2[k] = ukf.hx_point(xt, cw) + rng.normal(0, 1e-6, ukf.n_gauges)
    r = ukf.run_block(x0.copy(), P0 * 0.05, cw, z2, valid, speed, dt)
    assert r.n_maneuver > 0
    assert not r.gated[100:110].all()
    assert abs(r.loads[-1, 0] - xt[lay.loads.start]) < 300.0
