"""The bearing UKF (estimator/_bearing_ukf.py): filterpy equivalence, the NumPy-model oracle, contracts.

Oracles: ``filterpy.kalman.UnscentedKalmanFilter`` with the same single-point model (``run_filterpy_reference``)
and the generic NumPy UKF (``estimator/_ukf.py``, itself tested against filterpy and the Kalman filter).
Tolerance for equivalence: 1e-9 of each state's scale (its prior 1σ), flexible solves converged to 1e-9 N.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexbearing.estimator import BearingUKF, BearingUKFConfig, UKFCounters, run_filterpy_reference
from flexbearing.model import StrainMeasurement, ball_set, hbu3
from flexbearing.replay import default_ring_model


@pytest.fixture(scope="module")
def meas(fe_cache):
    """The estimator's model: M = 6, direction-resolved strain with its axial derivative."""
    from flexbearing.replay import estimator_strain_model

    sm = estimator_strain_model()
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
    from flexbearing.estimator import UKFSettings, run_ukf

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
    from flexbearing.model import solve_flexible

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


def test_ambiguity_hypotheses():
    """31 hypotheses: every non-empty subset of the five loads sign-reversed, each once, none the identity."""
    from flexbearing.estimator import BearingUKF as B

    F = np.array([4000.0, 300.0, -3000.0, -1000.0, 1000.0])
    h = B.ambiguity_hypotheses(None, F)
    assert h.shape == (31, 5)
    assert len({tuple(v) for v in h}) == 31
    assert not np.any(np.all(h == F, axis=1))
    assert np.all(np.abs(h) == np.abs(F))


def _window(ukf, F_true, K=40, seed=3):
    """K samples of strain of constant loads ``F_true`` (1 µε noise) and the cage phases they were made with."""
    rng = np.random.default_rng(seed)
    xt, _, cw = ukf.initial([0.02, -0.04], F_true)
    z = np.empty((K, ukf.n_gauges))
    cage = np.empty((K, 2))
    for k in range(K):
        xt = ukf.fx_point(xt, 5e-4, 104.7)
        cage[k] = xt[ukf.layout.cage]
        z[k] = ukf.hx_point(xt, cw) + rng.normal(0, 1e-6, ukf.n_gauges)
    return z, np.ones(z.shape, bool), cage


@pytest.mark.parametrize("F_true, flip", [
    ([4000.0, 0.0, -3000.0, 0.0, 1000.0], [1, 1, -1, 1, -1]),  # (Fz, My) reversed, as seen on the calibration program
    ([4000.0, 0.0, 0.0, -1000.0, 0.0], [1, 1, 1, -1, 1]),  # Mx reversed
    ([3000.0, 500.0, -2000.0, -800.0, 600.0], [1, 1, 1, 1, -1]),  # My reversed
])
def test_ambiguity_check_leaves_a_wrong_sign_basin(meas, F_true, flip):
    """Loads in a sign-reversed basin: the check moves them to the true loads, with their covariance reset to the
    prior. Tolerance 300 N and 50 N m: over the 20 ms window at 1 µε noise Fz is weakly observed and the
    Gauss–Newton refinement fits some of the noise (about 110 N and 220 N of Fz in the first two cases)."""
    ukf = BearingUKF(meas, BearingUKFConfig(), theta="series")
    F_true = np.array(F_true)
    z, valid, cage = _window(ukf, F_true)
    x, P, cw = ukf.initial([0.02, -0.04], F_true * flip)
    P[ukf.layout.loads, ukf.layout.loads] *= 1e-4
    assert ukf.resolve_ambiguity(x, P, cw, z, valid, cage)
    err = np.abs(x[ukf.layout.loads] - F_true)
    assert np.all(err < [300.0, 300.0, 300.0, 50.0, 50.0]), err
    i0 = ukf.layout.loads.start
    np.testing.assert_allclose(np.diag(P)[i0:i0 + 5], np.square(ukf.config.sigma0_loads))


def test_ambiguity_check_keeps_the_right_basin(meas):
    """On the true loads the check does not move the state."""
    ukf = BearingUKF(meas, BearingUKFConfig(), theta="series")
    F_true = np.array([3000.0, 500.0, -2000.0, -800.0, 600.0])
    z, valid, cage = _window(ukf, F_true)
    x, P, cw = ukf.initial([0.02, -0.04], F_true)
    x_before, P_before = x.copy(), P.copy()
    assert not ukf.resolve_ambiguity(x, P, cw, z, valid, cage)
    assert np.array_equal(x, x_before) and np.array_equal(P, P_before)


def test_ambiguity_watch_checks_on_persistent_nis(meas):
    """A filter started with (Fz, My) reversed and a tight load covariance runs away (no sign flip of its loads
    reaches the truth) with NIS per dof well above 2 for the whole 0.6 s. Without the watch
    (``ambiguity_nis = 0``) nothing is checked; with it and no back-off it checks about every window
    (holdoff 1 window); the back-off (waits 1, 2, 4, … windows) cuts that at least in half. All runs return
    finite estimates."""
    F_true = np.array([4000.0, 0.0, -3000.0, 0.0, 1000.0])
    K = 1200
    runs = {}
    for name, kw in (("off", {"ambiguity_nis": 0.0}), ("flat", {"ambiguity_holdoff": 1, "ambiguity_backoff": 1}),
                     ("backoff", {"ambiguity_holdoff": 1})):
        ukf = BearingUKF(meas, BearingUKFConfig(**kw), theta="series")
        z, valid, cage = _window(ukf, F_true, K=K)
        x, P, cw = ukf.initial([0.02, -0.04], F_true * [1, 1, -1, 1, -1])
        P[ukf.layout.loads, ukf.layout.loads] *= 1e-4
        r = ukf.run_block(x, P, cw, z, valid, np.full(K, 104.7), np.full(K, 5e-4))
        assert np.isfinite(r.loads).all()
        runs[name] = (r, ukf.counters.copy())
    r_off, c_off = runs["off"]
    assert np.nanmean(r_off.nis[-40:] / r_off.nis_dof[-40:]) > 2.0
    assert c_off[6] == 0
    n_flat, n_back = runs["flat"][1][6], runs["backoff"][1][6]
    assert n_flat >= 10 and 1 <= n_back <= n_flat // 2, (n_flat, n_back)


def test_ambiguity_check_window_spans_blocks(meas):
    """The check's window is the last ``ambiguity_window`` samples even where they began in earlier blocks: the
    run of the persistent-NIS case above (holdoff 1 window, no back-off) fed in blocks of 25 samples and in
    blocks of 7 (shorter than the 20-sample window) checks after the same samples, on the same strain
    windows (equal) with the same cage phases (to 1e-6 rad), as one block of 1200 samples; the loads agree to
    2 N, N m (the flexible solves start each block from a cold scratch and stop at ``tol`` = 0.1 N, so the
    paths differ within the solver tolerance: 0.05 N measured with blocks of 25, 0.53 N with blocks of 7)."""
    F_true = np.array([4000.0, 0.0, -3000.0, 0.0, 1000.0])
    K = 1200
    out = []
    for n_blocks in (1, K // 25, K // 7):
        ukf = BearingUKF(meas, BearingUKFConfig(ambiguity_holdoff=1, ambiguity_backoff=1), theta="series")
        z, valid, cage = _window(ukf, F_true, K=K)
        x, P, cw = ukf.initial([0.02, -0.04], F_true * [1, 1, -1, 1, -1])
        P[ukf.layout.loads, ukf.layout.loads] *= 1e-4
        seen = []
        orig = ukf.resolve_ambiguity

        def spy(x, P, cw, z, valid, cage, **kw):
            seen.append((z.copy(), cage.copy()))
            return orig(x, P, cw, z, valid, cage, **kw)

        ukf.resolve_ambiguity = spy
        loads = []
        for zb, vb in zip(np.array_split(z, n_blocks), np.array_split(valid, n_blocks)):
            n = zb.shape[0]
            loads.append(ukf.run_block(x, P, cw, zb, vb, np.full(n, 104.7), np.full(n, 5e-4)).loads)
        out.append((int(ukf.counters[6]), seen, np.concatenate(loads)))
    W = BearingUKFConfig().ambiguity_window
    c1, s1, F1 = out[0]
    assert c1 >= 10 and all(w[0].shape[0] == W for w in s1)
    for c2, s2, F2 in out[1:]:
        assert c2 == c1
        for (za, ca), (zb, cb) in zip(s1, s2):
            np.testing.assert_array_equal(zb, za)
            np.testing.assert_allclose(cb, ca, rtol=0, atol=1e-6)
        np.testing.assert_allclose(F2, F1, rtol=0, atol=2.0)


def test_ambiguity_history_is_dropped_after_a_gap(meas):
    """A block that starts more than two sample periods after the previous one (a data gap shorter than the
    re-acquisition gap) starts a new check window: the history then holds only the new block's samples; without
    the gap it reaches back into the previous block (up to ``ambiguity_window`` samples)."""
    F = np.array([4000.0, 0.0, 0.0, 0.0, 0.0])
    W = BearingUKFConfig().ambiguity_window
    sizes = {}
    for gap in (False, True):
        ukf = BearingUKF(meas, BearingUKFConfig(), theta="series")
        z, valid, _ = _window(ukf, F, K=2 * W)
        x, P, cw = ukf.initial([0.02, -0.04], F)
        ukf.run_block(x, P, cw, z[:W], valid[:W], np.full(W, 104.7), np.full(W, 5e-4))
        dt = np.full(3, 5e-4)
        if gap:
            dt[0] = 0.1
        ukf.run_block(x, P, cw, z[W:W + 3], valid[W:W + 3], np.full(3, 104.7), dt)
        sizes[gap] = ukf._amb_hist[0].shape[0]
    assert sizes == {False: W, True: 3}, sizes


def test_ambiguity_config_errors():
    for kw in ({"ambiguity_nis": -1.0}, {"ambiguity_window": 2}, {"ambiguity_ratio": 0.0},
               {"ambiguity_ratio": 1.5}, {"ambiguity_holdoff": -1}, {"ambiguity_backoff": 0}):
        (name, value), = kw.items()
        with pytest.raises(ValueError, match=rf"{name} .*\({value}\)"):
            BearingUKFConfig(**kw)


def test_counters_by_name(meas):
    """The compiled step's counts reach the caller by name: one block's counts in its :class:`BlockResult`
    equal the filter's :class:`UKFCounters` after that block alone; solver steps are counted for the mean and
    the sigma points; no ambiguity check without the watch's trigger; ``reset_counters`` zeroes them."""
    ukf = BearingUKF(meas, BearingUKFConfig(gain_states=True, gauge_errors="consider"), theta="series")
    lay = ukf.layout
    x0, z, valid, speed, dt = _data(ukf, 30, 4)
    x, P, cw = ukf.initial(x0[:2], x0[lay.loads])
    r = ukf.run_block(x, P * 0.05, cw, z, valid, speed, dt)
    c = ukf.stats
    assert isinstance(c, UKFCounters)
    assert (r.n_sqrt_fallback, r.n_unconverged, r.n_chord_fallback, r.n_maneuver) == (
        c.sqrt_fallbacks, c.unconverged, c.chord_fallbacks, c.maneuver_samples)
    assert c.mean_steps > 0 and c.sigma_point_steps > 0
    assert (c.ambiguity_checks, c.ambiguity_switches) == (0, 0)
    ukf.reset_counters()
    assert ukf.stats == UKFCounters(*([0] * len(UKFCounters._fields)))
