"""Accuracy and consistency statistics (replay/_accuracy.py) on errors with known statistics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexbearing.model import LOAD_NAMES as MODEL_LOAD_NAMES
from flexbearing.replay import (
    ACCURACY_LOAD_NAMES as LOAD_NAMES, FULL_SCALE, CsvColumnError, CsvEstimateWriter, EstimateChunk, Gauge,
    LogMetadata, StrainLogWriter, accuracy_from_csv, anees, anees_band, export_topic_csv, load_accuracy,
    nees, nis_stats, open_log, truth_at, whiteness)

FS = 2000.0


def varying_truth(n, seed=0):
    """Loads with a 1 kN / 300 N m sine on an offset (varies by more than 5 % of full scale)."""
    t = np.arange(n) / FS
    base = np.array([4.9e3, 0.0, 2.9e3, 0.9e3, 0.0])
    amp = np.array([1e3, 1e3, 1e3, 3e2, 3e2])
    return t, base + amp * np.sin(2 * np.pi * 1.3 * t[:, None] + np.arange(5))


def test_constants():
    assert LOAD_NAMES == tuple(MODEL_LOAD_NAMES)
    np.testing.assert_array_equal(0.02 * FULL_SCALE, [300, 300, 300, 100, 100])


def test_constant_bias():
    t, truth = varying_truth(5000)
    b = np.array([120.0, -80.0, 5.0, -30.0, 12.5])
    r = load_accuracy(t, truth + b, np.full_like(truth, 100.0), truth, burn_in_s=0.0)
    assert set(r) == set(LOAD_NAMES)
    for i, name in enumerate(LOAD_NAMES):
        s = r[name]
        assert s["n"] == 5000
        assert s["rmse"] == pytest.approx(abs(b[i]), rel=1e-9)
        assert s["bias"] == pytest.approx(b[i], rel=1e-9)
        assert s["max_abs"] == pytest.approx(abs(b[i]), rel=1e-9)
        assert s["coverage_2sigma"] == (1.0 if abs(b[i]) <= 200 else 0.0)
        assert s["truth_std"] == pytest.approx(np.std(truth[:, i]), rel=1e-12)
        assert s["nrmse"] == pytest.approx(abs(b[i]) / np.std(truth[:, i]), rel=1e-9)
        assert s["varies"] is True
    json.dumps(r, allow_nan=False)  # JSON-safe


def test_gaussian_coverage():
    rng = np.random.default_rng(42)
    n = 200_000
    t, truth = varying_truth(n)
    sigma = np.array([150.0, 80.0, 300.0, 40.0, 25.0]) * np.ones((n, 5))
    est = truth + rng.normal(size=(n, 5)) * sigma
    r = load_accuracy(t, est, sigma, truth, burn_in_s=0.0)
    for i, name in enumerate(LOAD_NAMES):
        assert r[name]["coverage_2sigma"] == pytest.approx(0.9545, abs=0.01)
        assert r[name]["rmse"] == pytest.approx(sigma[0, i], rel=0.01)
        assert abs(r[name]["bias"]) < 4 * sigma[0, i] / np.sqrt(n)
    # an overconfident sigma (half the true error) covers far less
    r = load_accuracy(t, est, 0.5 * sigma, truth, burn_in_s=0.0)
    assert r["Fx"]["coverage_2sigma"] == pytest.approx(0.6827, abs=0.01)


def test_burn_in_and_non_finite_samples_excluded():
    t, truth = varying_truth(4000)  # 2 s
    est = truth + 10.0
    est[t < 0.5] += 1e6  # wild start
    est[3000, 0] = np.nan
    tr = truth.copy()
    tr[3001, 1] = np.inf
    r = load_accuracy(t, est, None, tr, burn_in_s=0.5)
    assert r["Fx"]["n"] == 3000 - 1 and r["Fy"]["n"] == 3000 - 1 and r["Fz"]["n"] == 3000
    assert r["Fx"]["max_abs"] == pytest.approx(10.0) and r["Fx"]["coverage_2sigma"] is None
    # the burn-in is measured from the first estimate time and includes its boundary
    r = load_accuracy(t + 7.0, est, None, tr, burn_in_s=0.5)
    assert r["Fz"]["n"] == 3000 and r["Fz"]["rmse"] == pytest.approx(10.0)


def test_constant_truth_has_no_nrmse():
    n = 1000
    t = np.arange(n) / FS
    truth = np.tile([4.9e3, 0.0, 2.9e3, 0.9e3, 0.0], (n, 1))
    est = truth + np.random.default_rng(1).normal(0, 50, (n, 5))
    r = load_accuracy(t, est, np.full((n, 5), 50.0), truth, burn_in_s=0.0)
    for name in LOAD_NAMES:
        assert r[name]["nrmse"] is None and r[name]["varies"] is False
        assert r[name]["truth_range"] == 0.0 and r[name]["rmse"] > 0
    # a small step (below 5 % of full scale) varies the truth but is not "varies"
    truth[500:, 0] += 700.0  # 4.7 % of 15 kN
    assert load_accuracy(t, est, None, truth, 0.0)["Fx"]["varies"] is False
    truth[500:, 0] += 100.0
    assert load_accuracy(t, est, None, truth, 0.0)["Fx"]["varies"] is True
    # nothing left after the burn-in
    r = load_accuracy(t, est, None, truth, burn_in_s=10.0)
    assert r["Fx"]["n"] == 0 and r["Fx"]["rmse"] is None
    json.dumps(r, allow_nan=False)


def test_truth_at_exact_interpolated_and_outside():
    tt = np.arange(100) * 5e5 * 1e-9
    y = np.exp(np.sin(37.0 * tt))[:, None] * np.arange(1, 4)  # nonlinear, (100, 3)
    # the same grid up to nanosecond rounding: exact values, no interpolation
    t = tt[10:60] + np.array([1e-10, -1e-10] * 25)
    assert np.array_equal(truth_at(tt, y, t), y[10:60])
    # half-way times: linear interpolation
    mid = 0.5 * (tt[:-1] + tt[1:])
    got = truth_at(tt, y, mid)
    for k in range(3):
        np.testing.assert_allclose(got[:, k], np.interp(mid, tt, y[:, k]), rtol=1e-14)
    # outside the span: NaN; 1-D truth keeps its shape
    out = truth_at(tt, y[:, 0], np.array([-1e-3, tt[-1] + 1e-4, tt[50]]))
    assert out.shape == (3,) and np.isnan(out[:2]).all() and out[2] == y[50, 0]
    # a gap in the truth is not bridged
    keep = np.r_[0:40, 60:100]
    g = truth_at(tt[keep], y[keep], np.array([tt[45], tt[38] + 1e-4, tt[60]]))
    assert np.isnan(g[0]).all() and np.isfinite(g[1]).all() and np.array_equal(g[2], y[60])


def test_nees_matches_oracle_and_chi2():
    rng = np.random.default_rng(7)
    n, k = 20_000, 5
    A = rng.normal(size=(n, k, k))
    P = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(k)
    e = np.einsum("nij,nj->ni", np.linalg.cholesky(P), rng.normal(size=(n, k)))
    v = nees(e, P)
    oracle = np.array([e[i] @ np.linalg.inv(P[i]) @ e[i] for i in range(200)])
    np.testing.assert_allclose(v[:200], oracle, rtol=1e-9)
    lo, hi = anees_band(k, n, p=0.99)
    assert lo < anees(e, P) < hi
    e[3] = np.nan
    assert np.isnan(nees(e, P)[3]) and np.isfinite(anees(e, P))


def test_anees_band_reference_numbers():
    lo, hi = anees_band(5, 50)
    assert lo == pytest.approx(4.16, abs=0.01) and hi == pytest.approx(5.91, abs=0.01)


def test_nis_stats_of_chi2_samples():
    rng = np.random.default_rng(3)
    n = 200_000
    dof = rng.integers(1, 9, n)
    nis = rng.chisquare(dof)
    nis[::50] = np.nan  # steps without update
    dof[1::97] = 0
    s = nis_stats(nis, dof)
    assert s["fraction_outside_95"] == pytest.approx(0.05, abs=0.003)
    assert s["anis_per_dof"] == pytest.approx(1.0, abs=0.01)
    assert s["anis"] == pytest.approx(np.nanmean(nis[dof > 0]), rel=1e-12)
    lo, hi = s["band_mean_95"]
    assert lo < s["pooled_per_dof"] < hi and lo < 1.0 < hi
    assert s["n"] == int((np.isfinite(nis) & (dof > 0)).sum())
    # an overconfident filter (innovation covariance too small by 2) is flagged
    bad = nis_stats(2.0 * nis, dof)
    assert bad["fraction_outside_95"] > 0.2 and bad["pooled_per_dof"] > hi
    json.dumps(s, allow_nan=False)


def test_whiteness_white_and_ar1():
    rng = np.random.default_rng(11)
    K, m = 20_000, 8
    x = rng.normal(size=(K, m))
    x[rng.random((K, m)) < 0.1] = np.nan  # masked gauges
    w = whiteness(x, max_lag=20)
    assert w["lags"] == list(range(1, 21)) and w["bound"] == pytest.approx(1.96 / np.sqrt(K))
    assert max(abs(a) for a in w["autocorr"]) < w["bound"]
    assert w["fraction_outside"] < 0.1
    # AR(1), phi = 0.5: rho(l) = 0.5^l
    e = rng.normal(size=(K, m))
    y = np.empty_like(e)
    y[0] = e[0]
    for k in range(1, K):
        y[k] = 0.5 * y[k - 1] + e[k]
    y[rng.random((K, m)) < 0.1] = np.nan
    a = whiteness(y, max_lag=20)
    assert a["autocorr"][0] == pytest.approx(0.5, abs=0.02)
    assert a["autocorr"][1] == pytest.approx(0.25, abs=0.02)
    assert abs(a["autocorr"][0]) > a["bound"] and a["fraction_outside"] >= 0.25


def _log_and_estimate(tmp_path, n=3000, seed=0):
    """A strain log with /truth/loads, its truth CSV export and an estimate CSV on its grid."""
    rng = np.random.default_rng(seed)
    gauges = tuple(Gauge(azimuth_rad=0.7 * i, row=i % 2, axial_m=0.0) for i in range(8))
    meta = LogMetadata(bearing="test", sample_rate_hz=FS, gauges=gauges)
    t, truth = varying_truth(n)
    log = tmp_path / "run.mcap"
    with StrainLogWriter(log, meta, time_origin_ns=1_700_000_000_000_000_000) as w:
        w.write_strain(0.0, rng.normal(0, 1e-5, (n, 8)))
        w.write_shaft(0.0, np.zeros(n), np.full(n, 40.0))
        w.write_loads(0.0, truth)
    truth_csv = tmp_path / "truth.csv"
    export_topic_csv(log, "/truth/loads", truth_csv)
    with open_log(log) as lg:
        t_log = lg.read_topic("/truth/loads").t  # the replay's time axis
    est = truth + rng.normal(0, 100, (n, 5))
    sigma = np.full((n, 5), 100.0)
    est_csv = tmp_path / "est.csv"
    with CsvEstimateWriter(est_csv, n_gauges=8, n_rows=2) as w:
        for a in range(0, n, 1000):
            s = slice(a, a + 1000)
            k = len(t_log[s])
            w.write(EstimateChunk(
                t=t_log[s], loads=est[s], sigma_loads=sigma[s], delta=np.zeros((k, 5)),
                sigma_delta=np.zeros((k, 5)), cage=np.zeros((k, 2)), cage_rate=np.zeros((k, 2)),
                nis=np.full(k, np.nan), nis_dof=np.zeros(k, int), gated=np.zeros(k, bool),
                used=np.ones((k, 8), bool), invalid=np.zeros((k, 8), bool),
                rejected=np.zeros((k, 8), bool), bias=None, failed=np.zeros(k, bool)))
    return t_log, est, sigma, truth, est_csv, truth_csv


def test_accuracy_from_csv_equals_load_accuracy(tmp_path):
    t, est, sigma, truth, est_csv, truth_csv = _log_and_estimate(tmp_path)
    assert accuracy_from_csv(est_csv, truth_csv, burn_in_s=0.3) == load_accuracy(
        t, est, sigma, truth, burn_in_s=0.3)


def test_accuracy_from_csv_missing_column(tmp_path):
    _, _, _, _, est_csv, truth_csv = _log_and_estimate(tmp_path, n=100)
    lines = est_csv.read_text().splitlines()
    bad = tmp_path / "bad-est.csv"
    bad.write_text("\n".join([lines[0].replace("sigma_Fy", "sigma_Fq")] + lines[1:]) + "\n")
    with pytest.raises(CsvColumnError, match=r"bad-est\.csv: column 'sigma_Fy' missing"):
        accuracy_from_csv(bad, truth_csv, 0.0)
    lines = truth_csv.read_text().splitlines()
    bad_truth = tmp_path / "bad-truth.csv"
    bad_truth.write_text("\n".join([lines[0].replace(",My", ",Myy")] + lines[1:]) + "\n")
    with pytest.raises(ValueError, match=r"bad-truth\.csv: column 'My' missing"):
        accuracy_from_csv(est_csv, bad_truth, 0.0)
