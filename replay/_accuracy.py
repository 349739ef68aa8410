"""Accuracy and consistency statistics of load estimates against the truth (numpy, scipy.stats).

* :func:`truth_at` puts the truth on the estimate's time grid; :func:`load_accuracy` gives RMSE,
  normalised RMSE, bias, maximum error and 2σ coverage per load after a burn-in;
  :func:`accuracy_from_csv` does both from a ``CsvEstimateWriter`` file
  (:mod:`flexbearing.replay._estimates`) and a ``flexbearing log export FILE --topic /truth/loads
  --csv`` file.
* Filter consistency (Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking
  and Navigation*, §5.4): the normalised estimation error squared

      NEES_k = e_kᵀ P_k⁻¹ e_k ~ χ²(n_x)     (:func:`nees`, :func:`anees`, :func:`anees_band`),

  the normalised innovation squared NIS_k = ν_kᵀ S_k⁻¹ ν_k ~ χ²(m_k) (:func:`nis_stats`) and the
  whiteness of the normalised innovations (:func:`whiteness`).

Every returned number is a plain ``float`` (``None`` for NaN or undefined), so the dicts go to
JSON as they are.
"""

from __future__ import annotations

import csv
import os

import numpy as np
from scipy.stats import chi2

__all__ = ["FULL_SCALE", "LOAD_NAMES", "CsvColumnError", "accuracy_from_csv", "anees",
           "anees_band", "load_accuracy", "nees", "nis_stats", "truth_at", "whiteness"]

#: Load components, in the order of every (n, 5) load array.
LOAD_NAMES = ("Fx", "Fy", "Fz", "Mx", "My")
#: Full scale of the rig per load: 15 kN for Fx, Fy, Fz [N], 5 kN m for Mx, My [N m]. An accuracy
#: of 2 % of full scale is 300 N and 100 N m.
FULL_SCALE = np.array([15e3, 15e3, 15e3, 5e3, 5e3])
#: ``nrmse`` is None when the truth's standard deviation is below this fraction of full scale.
CONSTANT_TRUTH = 1e-9
#: A load ``varies`` when its range over the evaluated samples exceeds this fraction of full scale.
VARIES = 0.05
#: Estimate times within this fraction of the truth's median period of a truth sample take that
#: sample's value (no interpolation).
MATCH_TOL = 1e-3
#: Truth samples further apart than this many median periods are a gap: no interpolation across.
TRUTH_GAP = 1.5


class CsvColumnError(ValueError):
    """A CSV file lacks a column; the message names the file and the column."""


def _f(x) -> float | None:
    """A JSON-safe float: None for NaN or inf."""
    x = float(x)
    return x if np.isfinite(x) else None


# --------------------------------------------------------------------------------------------
# Truth on the estimate's grid
# --------------------------------------------------------------------------------------------
def truth_at(t_truth, truth, t) -> np.ndarray:
    """Truth values at the estimate times ``t``.

    Parameters
    ----------
    t_truth
        (m,) truth sample times [s], increasing.
    truth
        (m,) or (m, k) truth values.
    t
        (n,) estimate times [s], on the same clock.

    Returns
    -------
    ndarray, shape (n,) or (n, k)
        Where an estimate time lies within ``MATCH_TOL`` (1e-3) of the truth's median period of a
        truth sample, i.e. where the grids coincide up to nanosecond rounding, that sample's value
        exactly; elsewhere linear interpolation between the neighbouring truth samples. NaN
        outside the truth's span and inside truth gaps (neighbours more than ``TRUTH_GAP`` = 1.5
        median periods apart).
    """
    tt = np.asarray(t_truth, dtype=np.float64)
    y = np.asarray(truth, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if tt.ndim != 1 or y.shape[:1] != tt.shape:
        raise ValueError(f"truth must have shape ({tt.size}, ...) like t_truth, got {y.shape}")
    if tt.size > 1 and np.any(np.diff(tt) <= 0):
        raise ValueError("t_truth must increase strictly")
    y2 = y.reshape(tt.size, -1)
    out = np.full((t.size, y2.shape[1]), np.nan)
    if tt.size == 0 or t.size == 0:
        return out.reshape((t.size, *y.shape[1:]))
    period = float(np.median(np.diff(tt))) if tt.size > 1 else 0.0
    tol = MATCH_TOL * period
    j = np.clip(np.searchsorted(tt, t), 1, max(tt.size - 1, 1))
    lo = j - 1
    hi = np.minimum(j, tt.size - 1)
    near = np.where(np.abs(tt[lo] - t) <= np.abs(tt[hi] - t), lo, hi)
    exact = np.abs(tt[near] - t) <= tol
    out[exact] = y2[near[exact]]
    inside = (~exact) & (t > tt[0]) & (t < tt[-1])
    if tt.size > 1:
        inside &= (tt[hi] - tt[lo]) <= TRUTH_GAP * period
    if inside.any():
        a, b = lo[inside], hi[inside]
        w = ((t[inside] - tt[a]) / (tt[b] - tt[a]))[:, None]
        out[inside] = (1.0 - w) * y2[a] + w * y2[b]
    return out.reshape((t.size, *y.shape[1:]))


# --------------------------------------------------------------------------------------------
# Accuracy
# --------------------------------------------------------------------------------------------
def load_accuracy(t, est, sigma, truth, burn_in_s: float) -> dict:
    """Error statistics of estimated loads against the truth, per load, after a burn-in.

    Parameters
    ----------
    t
        (n,) estimate times [s].
    est, truth
        (n, 5) estimated and true loads at the times ``t`` (Fx, Fy, Fz [N], Mx, My [N m]);
        see :func:`truth_at`.
    sigma
        (n, 5) 1σ of the estimate, same units, or None (no coverage).
    burn_in_s
        Samples before ``t[0] + burn_in_s`` are left out [s].

    Returns
    -------
    dict
        ``LOAD_NAMES`` -> dict over the samples after the burn-in with finite truth and estimate
        (their count ``n``), with err = est − truth:

        * ``rmse`` = sqrt(mean err²); ``bias`` = mean err; ``max_abs`` = max |err|
        * ``nrmse`` = rmse / ``truth_std`` (None if ``truth_std`` < 1e-9 × ``FULL_SCALE``)
        * ``coverage_2sigma``: fraction with |err| ≤ 2σ, over those samples whose σ is finite
          (0.954 for a consistent Gaussian estimate)
        * ``truth_std`` (population, ddof = 0), ``truth_range`` = max − min, ``varies`` =
          ``truth_range`` > 5 % of ``FULL_SCALE``

        Numbers are floats, None when undefined (no samples).
    """
    t = np.asarray(t, dtype=np.float64)
    est = np.asarray(est, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    n = t.size
    for name, a in (("est", est), ("truth", truth)):
        if a.shape != (n, 5):
            raise ValueError(f"{name} must have shape ({n}, 5), got {a.shape}")
    if sigma is not None:
        sigma = np.asarray(sigma, dtype=np.float64)
        if sigma.shape != (n, 5):
            raise ValueError(f"sigma must have shape ({n}, 5), got {sigma.shape}")
    after = t >= (t[0] + float(burn_in_s)) if n else np.zeros(0, bool)
    out = {}
    for i, name in enumerate(LOAD_NAMES):
        keep = after & np.isfinite(est[:, i]) & np.isfinite(truth[:, i])
        e = est[keep, i] - truth[keep, i]
        y = truth[keep, i]
        k = int(keep.sum())
        if k == 0:
            out[name] = {"rmse": None, "nrmse": None, "bias": None, "max_abs": None,
                         "coverage_2sigma": None, "truth_std": None, "truth_range": None,
                         "varies": False, "n": 0}
            continue
        rmse = float(np.sqrt(np.mean(e * e)))
        std = float(np.std(y))
        rng = float(np.max(y) - np.min(y))
        cov = None
        if sigma is not None:
            s = sigma[keep, i]
            fin = np.isfinite(s)
            if fin.any():
                cov = float(np.mean(np.abs(e[fin]) <= 2.0 * s[fin]))
        out[name] = {
            "rmse": _f(rmse),
            "nrmse": _f(rmse / std) if std >= CONSTANT_TRUTH * FULL_SCALE[i] else None,
            "bias": _f(np.mean(e)),
            "max_abs": _f(np.max(np.abs(e))),
            "coverage_2sigma": cov,
            "truth_std": _f(std),
            "truth_range": _f(rng),
            "varies": bool(rng > VARIES * FULL_SCALE[i]),
            "n": k,
        }
    return out


# --------------------------------------------------------------------------------------------
# Consistency
# --------------------------------------------------------------------------------------------
def nees(err, cov) -> np.ndarray:
    """Normalised estimation error squared NEES_k = e_kᵀ P_k⁻¹ e_k.

    Parameters
    ----------
    err
        (n, k) estimation errors (estimate − truth).
    cov
        (n, k, k) estimated covariances P_k.

    Returns
    -------
    ndarray, shape (n,)
        χ²(k)-distributed for a consistent estimator; NaN where ``err`` is not finite.
    """
    e = np.asarray(err, dtype=np.float64)
    P = np.asarray(cov, dtype=np.float64)
    if e.ndim != 2 or P.shape != (*e.shape, e.shape[1]):
        raise ValueError(f"err must be (n, k) and cov (n, k, k); got {e.shape} and {P.shape}")
    out = np.full(e.shape[0], np.nan)
    ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(P), axis=(1, 2))
    if ok.any():
        x = np.linalg.solve(P[ok], e[ok][..., None])[..., 0]
        out[ok] = np.einsum("ij,ij->i", e[ok], x)
    return out


def anees(err, cov) -> float | None:
    """Average NEES over the samples (NaN samples left out); expected value k."""
    v = nees(err, cov)
    v = v[np.isfinite(v)]
    return _f(np.mean(v)) if v.size else None


def anees_band(n_states: int, n_runs: int, p: float = 0.95) -> list[float]:
    """Two-sided probability-``p`` band of the ANEES averaged over ``n_runs`` Monte-Carlo runs.

    ``n_runs`` × ANEES ~ χ²(``n_runs`` × ``n_states``), so the band is
    ``chi2.ppf([(1 − p)/2, (1 + p)/2], n_runs n_states) / n_runs``; 5 states, 50 runs:
    [4.16, 5.91].
    """
    dof = int(n_states) * int(n_runs)
    lo, hi = chi2.ppf([(1.0 - p) / 2.0, (1.0 + p) / 2.0], dof) / int(n_runs)
    return [float(lo), float(hi)]


def nis_stats(nis, dof) -> dict:
    """Consistency of the normalised innovation squared.

    Parameters
    ----------
    nis
        (n,) NIS per step; NaN = no update (left out).
    dof
        (n,) int, degrees of freedom of each step (gauges in the update); steps with 0 are left
        out.

    Returns
    -------
    dict
        ``anis`` mean NIS; ``anis_per_dof`` mean of NIS/dof; ``pooled_per_dof`` = Σ NIS / Σ dof;
        ``n`` steps used; ``fraction_outside_95``: fraction of steps whose NIS is outside the
        2.5-97.5 % band of χ²(dof) (0.05 if consistent); ``band_mean_95``: the 95 % band of
        ``pooled_per_dof`` treating steps as independent, ``chi2.ppf([.025, .975], Σ dof) / Σ dof``
        (for constant dof it is also the band of ``anis_per_dof``).
    """
    v = np.asarray(nis, dtype=np.float64).ravel()
    d = np.asarray(dof).ravel()
    if v.shape != d.shape:
        raise ValueError(f"nis and dof must have the same shape, got {v.shape} and {d.shape}")
    keep = np.isfinite(v) & (d > 0)
    v, d = v[keep], d[keep].astype(np.float64)
    if not v.size:
        return {"anis": None, "anis_per_dof": None, "pooled_per_dof": None, "n": 0,
                "fraction_outside_95": None, "band_mean_95": None}
    lo, hi = chi2.ppf(0.025, d), chi2.ppf(0.975, d)
    total = float(d.sum())
    band = chi2.ppf([0.025, 0.975], total) / total
    return {
        "anis": _f(np.mean(v)),
        "anis_per_dof": _f(np.mean(v / d)),
        "pooled_per_dof": _f(v.sum() / total),
        "n": int(v.size),
        "fraction_outside_95": _f(np.mean((v < lo) | (v > hi))),
        "band_mean_95": [float(band[0]), float(band[1])],
    }


def whiteness(innov_normalised, max_lag: int = 20) -> dict:
    """Sample autocorrelation of normalised innovations, a whiteness test.

    Parameters
    ----------
    innov_normalised
        (K, m) innovations of m channels (e.g. gauges) over K steps, each normalised to unit
        variance (ν_j / sqrt(S_jj)); NaN = channel not updated at that step.
    max_lag
        Largest lag (steps).

    Returns
    -------
    dict
        ``lags`` 1..max_lag; ``autocorr``: per lag the mean over channels of
        ρ_j(l) = Σ_k x_jk x_j,k+l / Σ_k x_jk² (x demeaned per channel, sums over the finite
        samples and finite pairs, scaled to per-sample means); ``bound`` = 1.96 / sqrt(K), the 95 %
        band of ρ for white noise; ``fraction_outside``: fraction of the per-channel ρ_j(l), all
        lags and channels, with |ρ| > ``bound`` (about 0.05 for white innovations). The channel
        mean ``autocorr`` of white innovations lies inside ``bound`` by a margin of sqrt(m).
    """
    x = np.asarray(innov_normalised, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"innov_normalised must have shape (K, m), got {x.shape}")
    K, m = x.shape
    max_lag = int(max_lag)
    if max_lag < 1 or max_lag >= K:
        raise ValueError(f"max_lag must be in 1..{K - 1}, got {max_lag}")
    fin = np.isfinite(x)
    cnt = fin.sum(axis=0)
    mean = np.where(cnt > 0, np.nansum(x, axis=0) / np.maximum(cnt, 1), 0.0)
    z = np.where(fin, x - mean, 0.0)
    var = (z * z).sum(axis=0) / np.maximum(cnt, 1)
    rho = np.full((max_lag, m), np.nan)
    for i, lag in enumerate(range(1, max_lag + 1)):
        pairs = (fin[:-lag] & fin[lag:]).sum(axis=0)
        s = (z[:-lag] * z[lag:]).sum(axis=0)
        ok = (pairs > 0) & (var > 0)
        rho[i, ok] = s[ok] / pairs[ok] / var[ok]
    bound = 1.96 / np.sqrt(K)
    good = np.isfinite(rho)
    n_good = good.sum(axis=1)
    mean_rho = np.where(n_good > 0, np.where(good, rho, 0.0).sum(axis=1) / np.maximum(n_good, 1),
                        np.nan)
    return {
        "lags": list(range(1, max_lag + 1)),
        "autocorr": [_f(r) for r in mean_rho],
        "bound": float(bound),
        "fraction_outside": _f(np.mean(np.abs(rho[good]) > bound)) if good.any() else None,
    }


# --------------------------------------------------------------------------------------------
# From files
# --------------------------------------------------------------------------------------------
def _read_columns(path, columns: list[str]) -> dict[str, np.ndarray]:
    """Columns of a CSV with a header line, as float arrays (:class:`CsvColumnError` if absent)."""
    try:
        with open(path, newline="") as f:
            header = next(csv.reader(f), None)
    except OSError as exc:
        raise CsvColumnError(f"{path}: cannot open: {exc.strerror or exc}") from None
    if not header:
        raise CsvColumnError(f"{path}: empty file, expected a header with columns {columns}")
    header = [h.strip() for h in header]
    for col in columns:
        if col not in header:
            raise CsvColumnError(f"{path}: column '{col}' missing (header: {','.join(header)})")
    idx = [header.index(c) for c in columns]
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=idx, ndmin=2,
                          dtype=np.float64)
    except ValueError as exc:
        raise ValueError(f"{path}: cannot read columns {columns}: {exc}") from None
    return {c: data[:, k] for k, c in enumerate(columns)}


def accuracy_from_csv(estimate_csv: str | os.PathLike, truth_csv: str | os.PathLike,
                      burn_in_s: float) -> dict:
    """:func:`load_accuracy` of an estimate CSV against a truth-loads CSV.

    Parameters
    ----------
    estimate_csv
        A :class:`~flexbearing.replay._estimates.CsvEstimateWriter` file (columns ``t_s``,
        ``Fx`` .. ``My``, ``sigma_Fx`` .. ``sigma_My`` are used).
    truth_csv
        ``flexbearing log export FILE --topic /truth/loads --csv OUT`` (``t_s,Fx,Fy,Fz,Mx,My``),
        on the same time axis (both from the log's first strain sample).
    burn_in_s
        As in :func:`load_accuracy` [s].

    Raises
    ------
    CsvColumnError
        (a ``ValueError``) naming the file and the missing column.
    """
    est = _read_columns(estimate_csv, ["t_s", *LOAD_NAMES, *(f"sigma_{n}" for n in LOAD_NAMES)])
    tru = _read_columns(truth_csv, ["t_s", *LOAD_NAMES])
    t = est["t_s"]
    loads = np.stack([est[n] for n in LOAD_NAMES], axis=1)
    sigma = np.stack([est[f"sigma_{n}"] for n in LOAD_NAMES], axis=1)
    truth = truth_at(tru["t_s"], np.stack([tru[n] for n in LOAD_NAMES], axis=1), t)
    return load_accuracy(t, loads, sigma, truth, burn_in_s)
