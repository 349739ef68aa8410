"""Accuracy and consistency statistics of load estimates against the truth (numpy, scipy.stats).

* :func:`truth_at` puts the truth on the estimate's time grid; :func:`load_accuracy` gives RMSE,
  normalised RMSE, bias, maximum error and 2σ coverage per load after a burn-in;
  :func:`accuracy_from_csv` does both from a ``CsvEstimateWriter`` file
  (:mod:`flexbearing.replay.formats._estimates`) and a ``flexbearing log export FILE --topic /truth/loads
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

__all__ = ["FULL_SCALE", "LOAD_NAMES", "CsvColumnError", "LoadAccuracy", "TruthStream", "accuracy_from_csv", "anees",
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
class LoadAccuracy:
    """Streaming error statistics of the five loads: the one scorer of replays, comparisons and files.

    :meth:`add` takes chunks of (estimate, 1σ, truth) samples in any split; :meth:`result` gives the same
    dict as :func:`load_accuracy` of the concatenation (the truth's spread merged by Chan, Golub and
    LeVeque's pairwise update, so a long log loses no digits to the sums of squares). :meth:`merge` pools
    accumulators (several logs).
    """

    def __init__(self, k: int = 5):
        self.k = k
        self.n = np.zeros(k, dtype=np.int64)
        self.sum_e = np.zeros(k)
        self.sum_ee = np.zeros(k)
        self.max_abs = np.zeros(k)
        self.cov_hits = np.zeros(k, dtype=np.int64)
        self.cov_n = np.zeros(k, dtype=np.int64)
        self.t_mean = np.zeros(k)
        self.t_m2 = np.zeros(k)
        self.t_min = np.full(k, np.inf)
        self.t_max = np.full(k, -np.inf)

    def add(self, est, sigma, truth) -> None:
        """Add (m, k) estimates, their (m, k) 1σ (or None) and the (m, k) truth at the same times; samples
        whose estimate or truth is not finite are left out, per load."""
        est = np.asarray(est, dtype=np.float64)
        truth = np.asarray(truth, dtype=np.float64)
        if est.ndim != 2 or est.shape[1] != self.k or truth.shape != est.shape:
            raise ValueError(f"est and truth must have shape (m, {self.k}), got {est.shape} and {truth.shape}")
        if sigma is not None:
            sigma = np.asarray(sigma, dtype=np.float64)
            if sigma.shape != est.shape:
                raise ValueError(f"sigma must have shape {est.shape}, got {sigma.shape}")
        for i in range(self.k):
            keep = np.isfinite(est[:, i]) & np.isfinite(truth[:, i])
            m = int(keep.sum())
            if m == 0:
                continue
            y = truth[keep, i]
            e = est[keep, i] - y
            self.sum_e[i] += float(np.sum(e))
            self.sum_ee[i] += float(np.sum(e * e))
            self.max_abs[i] = max(self.max_abs[i], float(np.max(np.abs(e))))
            if sigma is not None:
                s = sigma[keep, i]
                fin = np.isfinite(s)
                self.cov_n[i] += int(fin.sum())
                self.cov_hits[i] += int(np.sum(np.abs(e[fin]) <= 2.0 * s[fin]))
            mean_b = float(np.mean(y))
            m2_b = float(np.sum((y - mean_b) ** 2))
            self._merge_truth(i, m, mean_b, m2_b)
            self.t_min[i] = min(self.t_min[i], float(np.min(y)))
            self.t_max[i] = max(self.t_max[i], float(np.max(y)))

    def _merge_truth(self, i, m, mean_b, m2_b):
        n_a = int(self.n[i])
        n = n_a + m
        d = mean_b - self.t_mean[i]
        self.t_mean[i] += d * m / n
        self.t_m2[i] += m2_b + d * d * n_a * m / n
        self.n[i] = n

    def merge(self, other: "LoadAccuracy") -> None:
        """Pool ``other`` into this accumulator (as if its samples had been added here)."""
        for i in range(self.k):
            m = int(other.n[i])
            if m == 0:
                continue
            self.sum_e[i] += other.sum_e[i]
            self.sum_ee[i] += other.sum_ee[i]
            self.max_abs[i] = max(self.max_abs[i], other.max_abs[i])
            self.cov_n[i] += other.cov_n[i]
            self.cov_hits[i] += other.cov_hits[i]
            self._merge_truth(i, m, float(other.t_mean[i]), float(other.t_m2[i]))
            self.t_min[i] = min(self.t_min[i], other.t_min[i])
            self.t_max[i] = max(self.t_max[i], other.t_max[i])

    def result(self) -> dict:
        """The statistics per load (:func:`load_accuracy` says which)."""
        out = {}
        for i, name in enumerate(LOAD_NAMES[:self.k]):
            k = int(self.n[i])
            if k == 0:
                out[name] = {"rmse": None, "nrmse": None, "bias": None, "max_abs": None,
                             "coverage_2sigma": None, "truth_std": None, "truth_range": None,
                             "varies": False, "n": 0}
                continue
            rmse = float(np.sqrt(self.sum_ee[i] / k))
            std = float(np.sqrt(max(self.t_m2[i], 0.0) / k))
            rng = float(self.t_max[i] - self.t_min[i])
            out[name] = {
                "rmse": _f(rmse),
                "nrmse": _f(rmse / std) if std >= CONSTANT_TRUTH * FULL_SCALE[i] else None,
                "bias": _f(self.sum_e[i] / k),
                "max_abs": _f(self.max_abs[i]),
                "coverage_2sigma": float(self.cov_hits[i] / self.cov_n[i]) if self.cov_n[i] else None,
                "truth_std": _f(std),
                "truth_range": _f(rng),
                "varies": bool(rng > VARIES * FULL_SCALE[i]),
                "n": k,
            }
        return out


class TruthStream:
    """A truth topic put on the estimate's time grid block by block (:func:`truth_at` on a bounded buffer).

    ``blocks``: an iterator of ``(t (m,), values (m, k))`` in time order (a log's truth topic).
    """

    def __init__(self, blocks, k: int):
        self._it = iter(blocks)
        self._t = np.empty(0)
        self._v = np.empty((0, k))
        self._done = False

    def at(self, t) -> np.ndarray:
        """The truth (n, k) at the times ``t`` (n,), increasing and later than the previous call's."""
        t = np.asarray(t, dtype=np.float64)
        if t.size == 0:
            return np.empty((0, self._v.shape[1]))
        while not self._done and (self._t.size == 0 or self._t[-1] <= t[-1]):
            try:
                bt, bv = next(self._it)
            except StopIteration:
                self._done = True
                break
            self._t = np.r_[self._t, np.asarray(bt, float)]
            self._v = np.vstack([self._v, np.asarray(bv, float).reshape(len(bt), -1)])
        out = truth_at(self._t, self._v, t)
        j = max(int(np.searchsorted(self._t, t[-1])) - 2, 0)  # keep the neighbours of the last time
        self._t, self._v = self._t[j:], self._v[j:]
        return out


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
    acc = LoadAccuracy()
    acc.add(est[after], None if sigma is None else sigma[after], truth[after])
    return acc.result()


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
    from scipy.stats import chi2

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
    from scipy.stats import chi2  # on first use: scipy.stats costs the command line ~1 s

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
    with open(path, "rb") as f:  # a row cut by a killed writer keeps the right field count: its newline is missing
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - 1))
        if size and f.read(1) != b"\n":
            f.seek(0)
            n_lines = f.read().count(b"\n") + 1
            raise CsvColumnError(f"{path}: line {n_lines}: the last row is cut (no newline at its end): the file is "
                                 f"incomplete")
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
        A :class:`~flexbearing.replay.formats._estimates.CsvEstimateWriter` file (columns ``t_s``,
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
