"""Gauge calibration: ``StrainModel.calibrated`` (model/_strain.py) and ``fit_calibration``
(estimator/_calibration.py).

Physics checked: a gain scales the strain exactly; an axial shift is the first-order term of the
influence's axial derivative; a circumferential shift by whole grid steps is an exact shift of the
table, by part of a step within the cubic interpolation's error. The fit recovers known gains,
positions and preload from strain generated with that same model (1 µε noise, fixed seed) within
a few posterior σ, and its posterior σ is of the size of the actual error.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexbearing.estimator import CalibrationData, CalibrationPrior, GaugeCalibration, fit_calibration
from flexbearing.model import ball_set, hbu3, solve_flexible
from flexbearing.replay import default_ring_model


@pytest.fixture(scope="module")
def sm(fe_cache):
    from flexbearing.replay import estimator_strain_model

    return estimator_strain_model()


def _balls_state(F, cage, bearing=None):
    b = bearing or hbu3()
    balls = ball_set(b)
    _, fs = solve_flexible(balls, default_ring_model().truncated(6), F, cage)
    return balls, fs.state


def test_calibrated_gain_dz_dpsi_contracts(sm):
    rng = np.random.default_rng(3)
    F = np.array([[4900.0, -700.0, 0.0, -100.0, -900.0], [4000.0, 2000.0, -3000.0, 0.0, 1000.0]])
    balls, st = _balls_state(F, np.array([[0.01, 0.2], [0.3, -0.1]]))
    n_g = sm.n_gauges
    gain = 1 + 0.03 * rng.standard_normal(n_g)
    dz = rng.uniform(-0.5e-3, 0.5e-3, n_g)
    eps0 = sm.strain_rz(balls.row, st.azimuth, st.Q_r, st.Q_z)
    # gain: exact scaling
    e = sm.calibrated(gain=gain).strain_rz(balls.row, st.azimuth, st.Q_r, st.Q_z)
    np.testing.assert_allclose(e, eps0 * gain, rtol=1e-13, atol=1e-20)
    # axial: the same first-order term as strain_rz(dz=...)
    e = sm.calibrated(dz=dz).strain_rz(balls.row, st.azimuth, st.Q_r, st.Q_z)
    np.testing.assert_allclose(e, sm.strain_rz(balls.row, st.azimuth, st.Q_r, st.Q_z, dz), rtol=1e-12, atol=1e-20)
    # circumferential by whole grid steps: exactly the nominal model at ψ − dψ
    step = 2 * np.pi / sm.azimuth.size
    k = rng.integers(-3, 4, n_g)
    c = sm.calibrated(dpsi=k * step)
    e = c.strain_rz(balls.row, st.azimuth, st.Q_r, st.Q_z)
    for g in range(n_g):
        want = sm.strain_rz(balls.row, st.azimuth - k[g] * step, st.Q_r, st.Q_z)[:, g]
        np.testing.assert_allclose(e[:, g], want, rtol=1e-12, atol=1e-20)
    # by part of a step: within the cubic's interpolation error (a 1° table; 1e-3 of the peak strain)
    d = rng.uniform(-0.3, 0.3, n_g) * step
    e = sm.calibrated(dpsi=d).strain_rz(balls.row, st.azimuth, st.Q_r, st.Q_z)
    for g in range(n_g):
        want = sm.strain_rz(balls.row, st.azimuth - d[g], st.Q_r, st.Q_z)[:, g]
        assert np.abs(e[:, g] - want).max() <= 1e-3 * np.abs(eps0).max()
    # nothing changed: the same tables (the nominal-angle G through its exact projection)
    same = sm.calibrated()
    np.testing.assert_allclose(same.G, sm.G, rtol=0, atol=1e-12 * np.abs(sm.G).max())
    np.testing.assert_array_equal(same.G_rz, sm.G_rz)


def test_calibrated_errors(sm):
    with pytest.raises(ValueError, match="gain must be 8 finite values"):
        sm.calibrated(gain=np.ones(7))
    with pytest.raises(ValueError, match="dpsi must be 8 finite values"):
        sm.calibrated(dpsi=np.full(8, np.nan))
    from flexbearing.model import StrainModel

    bare = StrainModel(sm.azimuth, sm.G, sm.layout)
    with pytest.raises(ValueError, match="axial gauge shift needs G_rz"):
        bare.calibrated(dz=np.full(8, 1e-4))


def _programme(K):
    """Holds of a rig calibration (as the simulator's ``calibration`` scenario), K samples in all."""
    lv = np.array([[1000, 0, 0, 0, 0], [8000, 0, 0, 0, 0], [4000, 3000, 0, 0, 0], [4000, -3000, 0, 0, 0],
                   [4000, 0, 3000, 0, 1000], [4000, 0, -3000, 0, -1000], [4000, 0, 3000, 0, -1000],
                   [4000, 0, -3000, 0, 1000], [4000, 0, 0, 1000, 0], [4000, 0, 0, -1000, 0]], float)
    return np.repeat(lv, K // len(lv), axis=0)


def test_fit_recovers_known_calibration(sm):
    """Strain from the estimator's own model with known gains, positions and preload (+1 µε noise):
    the fit finds them within 4 posterior σ each, and the σ are small against the mounting tolerance
    (400 samples: gain ±0.003, axial place σ < 0.1 mm of the ±0.5 mm tolerance, preload ±0.3 µm)."""
    rng = np.random.default_rng(11)
    n_g = sm.n_gauges
    true_gain = 1 + 0.02 * rng.standard_normal(n_g)
    true_dz = rng.uniform(-0.5e-3, 0.5e-3, n_g)
    true_dpsi = rng.uniform(-0.5e-3, 0.5e-3, n_g) / 42e-3
    true_di = 3.0e-6
    F = _programme(400)
    K = len(F)
    cage = np.column_stack([np.linspace(0, 40, K), np.linspace(0.7, 40.9, K)])  # the balls pass every gauge
    b = hbu3().replace(axial_interference=hbu3().axial_interference + true_di)
    balls, st = _balls_state(F, cage, b)
    cal_sm = sm.calibrated(true_gain, true_dz, true_dpsi)
    # two runs (power-ups): their own offsets, a drift in the second, and gauge 5 dead in the second
    run = (np.arange(K) >= K // 2).astype(int)
    t = np.where(run == 0, np.arange(K), np.arange(K) - K // 2) * 5e-3
    offs = rng.uniform(-10e-6, 10e-6, (2, n_g))
    drift = np.where(run[:, None] == 1, 2e-6 * t[:, None], 0.0)
    z = (cal_sm.strain_rz(balls.row, st.azimuth, st.Q_r, st.Q_z) + offs[run] + drift
         + 1e-6 * rng.standard_normal((K, n_g)))
    valid = np.ones_like(z, bool)
    valid[::17, 3] = False  # masked samples are left out, not fitted
    valid[run == 1, 5] = False
    z[~valid] = np.nan
    data = CalibrationData(F, cage, z, valid, t, run)
    cal = fit_calibration(data, sm, default_ring_model().truncated(6), hbu3())
    assert cal.n_samples == K
    full = np.arange(n_g) != 5  # gauge 5 has only the first run
    np.testing.assert_allclose(cal.gain[full], true_gain[full], atol=3e-3)
    np.testing.assert_allclose(cal.dz[full], true_dz[full], atol=0.25e-3)
    np.testing.assert_allclose(cal.dpsi[full] * 42e-3, true_dpsi[full] * 42e-3, atol=0.2e-3)
    assert np.all(cal.sigma_dz[full] < 0.1e-3) and np.all(cal.sigma_dpsi[full] * 42e-3 < 0.1e-3)
    assert cal.sigma_gain[5] > 2 * cal.sigma_gain[full].max()  # half the data, half the load programme
    assert cal.interference == pytest.approx(true_di, abs=0.3e-6)
    for name, est, true, sig in (("gain", cal.gain, true_gain, cal.sigma_gain), ("dz", cal.dz, true_dz, cal.sigma_dz),
                                 ("dpsi", cal.dpsi, true_dpsi, cal.sigma_dpsi)):
        assert np.all(np.abs(est - true) <= 4 * sig + 1e-12), name
    assert abs(cal.interference - true_di) <= 4 * cal.sigma_interference
    # the residual is the noise: the model is the truth here
    np.testing.assert_allclose(cal.residual_rms, 1e-6, rtol=0.15)
    # without the preload search the interference stays nominal
    cal0 = fit_calibration(data, sm, default_ring_model().truncated(6), hbu3(),
                           prior=CalibrationPrior(interference_range=0.0))
    assert cal0.interference == 0.0 and cal0.sigma_interference == 0.0


def test_calibration_table_roundtrip_and_errors(sm):
    names = tuple(sm.layout.names)
    cal = GaugeCalibration(names, np.full(8, 1.01), np.full(8, 1e-4), np.full(8, -2e-3), 2e-6,
                           np.full(8, 1e-3), np.full(8, 2e-5), np.full(8, 1e-4), 1e-7, np.full(8, 1.1e-6), 500)
    back = GaugeCalibration.from_dict(cal.to_dict())
    for k in ("gain", "dz", "dpsi", "sigma_dz", "residual_rms"):
        np.testing.assert_array_equal(getattr(back, k), getattr(cal, k))
    assert back.interference == cal.interference and back.names == names and back.n_samples == 500
    assert cal.position_sigma == pytest.approx(2e-5)
    b, s = cal.apply(hbu3(), sm)
    assert b.axial_interference == pytest.approx(hbu3().axial_interference + 2e-6)
    np.testing.assert_allclose(s.G_rz, sm.calibrated(cal.gain, cal.dz, cal.dpsi).G_rz)
    d = cal.to_dict()
    with pytest.raises(ValueError, match="unknown key"):
        GaugeCalibration.from_dict(dict(d, gains=[1.0] * 8))
    with pytest.raises(ValueError, match="missing key 'dz_m'"):
        GaugeCalibration.from_dict({k: v for k, v in d.items() if k != "dz_m"})
    with pytest.raises(ValueError, match="gain: expected 8 finite values"):
        GaugeCalibration.from_dict(dict(d, gain=[1.0] * 7))
    with pytest.raises(ValueError, match=r"outside \(0.5, 1.5\)"):
        GaugeCalibration.from_dict(dict(d, gain=[1.0] * 7 + [2.0]))
    other = GaugeCalibration.from_dict(dict(d, names=[f"g{k}" for k in range(8)]))
    with pytest.raises(ValueError, match="do not match the gauges"):
        other.apply(hbu3(), sm)
    with pytest.raises(ValueError, match="interference: expected a finite number"):
        GaugeCalibration.from_dict(dict(d, interference_m=float("nan")))
    with pytest.raises(ValueError, match="names: expected a list of gauge names"):
        GaugeCalibration.from_dict(dict(d, names="abcdefgh"))
    with pytest.raises(ValueError, match="n_samples: expected an integer"):
        GaugeCalibration.from_dict(dict(d, n_samples=1.5))
    # no posterior σ recorded: the filter gets the mounting tolerance back
    bare = GaugeCalibration.from_dict({k: d[k] for k in ("names", "gain", "dz_m", "dpsi_rad")})
    assert bare.position_sigma == 0.29e-3


def test_fit_contract_errors(sm):
    K = 60
    good = dict(loads=np.tile([4000.0, 0, 0, 0, 0], (K, 1)), cage=np.zeros((K, 2)), strain=np.zeros((K, 8)),
                valid=np.ones((K, 8), bool), t=np.arange(K) * 1e-3, run=np.zeros(K, int))
    with pytest.raises(ValueError, match="loads must have shape"):
        CalibrationData(**dict(good, loads=np.zeros((K, 4))))
    with pytest.raises(ValueError, match="too few"):
        CalibrationData(**{k: v[:10] for k, v in good.items()})
    from flexbearing.model import StrainModel

    with pytest.raises(ValueError, match="direction-resolved"):
        fit_calibration(CalibrationData(**good), StrainModel(sm.azimuth, sm.G, sm.layout),
                        default_ring_model().truncated(6), hbu3())
