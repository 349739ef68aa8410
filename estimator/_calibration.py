"""In-situ calibration of an instrumented bearing from a run with known loads (a rig calibration).

Why: the gauges of a real bearing are not where the drawing puts them and do not read what the FE
study predicts. Replaying simulated logs with one deviation at a time (docs/estimation.md) shows that
a 2 % gain error, a ±0.5 mm mounting tolerance or a ±5 µm preload deviation each bias Fx by 300–700 N:
more than the whole error budget, and not identifiable from the strain alone (a gauge's gain, its axial
place and the local ball load all scale the same ball-pass waveform). A run with known loads (the rig's
load cells) separates them. This module fits, by maximum a posteriori least squares,

    z_g(t) = a_g [E_g(t; dψ_g) + dz_g ∂E_g/∂z(t; dψ_g)] + b_g + β_g t + v_g(t),

with E_g(t; dψ) = Σ_n G_rz,g(ψ_n(t) − dψ) · (Q_r,n(t), Q_z,n(t)) the direction-resolved strain model
(``StrainModel.strain_rz``, the FE influence of :mod:`flexbearing.model._strain`) of the element loads
that the estimator's flexible model (eqs. 1–19, :func:`flexbearing.model.solve_flexible`) gives at the
known bearing loads F(t) and ball azimuths ψ_n(t):

- per gauge: gain a_g [-], axial shift dz_g [m], circumferential shift dψ_g [rad], offset b_g [m/m] and
  drift rate β_g [m/m/s] (the offsets are nuisance: they change at every power-up and the filter
  estimates them anyway);
- for the bearing: the axial interference (preload) deviation Δi [m], on a grid refined by a parabola.

For fixed dψ the model is linear in (a, c = a·dz, b, β), so each gauge is a linear MAP fit on a grid of
dψ (refined by a parabola), and the gauges separate given the element loads. The ball azimuths come
from the cage phases the filter tracks on the same run (the rig knows the loads, not the cage): a
common shift of a row's cage phase and of the gauges' dψ is not identifiable, which the dψ prior
resolves (its mean stays near zero). The fitted influence functions also absorb part of the reduced
model's own error, which is intended: they are the best strain model of *this* bearing at the nominal
structure.

The posterior 1σ is reported per parameter: for (a, c) from the normal matrix of the linear fit at the
best dψ and preload, for dψ and the preload from the objective's curvature on their grids, each scaled by
the residual rms over the noise (never below 1). They are conditional (the correlations between the
gain, dψ and the preload are not propagated), so they understate the uncertainty somewhat. The filter
should carry them (``sigma0_position``), not the mounting tolerance.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from flexbearing.model import (BallSet, Bearing, RingModel, StrainModel, ball_set, bearing_hash, check_recorded_bearing,
                               solve_flexible)

log = logging.getLogger("flexbearing.calibrate")

__all__ = ["CalibrationPrior", "GaugeCalibration", "CalibrationData", "fit_calibration"]


@dataclass(frozen=True)
class CalibrationPrior:
    """Prior 1σ of the calibrated quantities (mounting tolerances, not the posterior)."""

    #: Relative gain error [-].
    gain: float = 0.05
    #: Axial gauge position [m].
    dz: float = 0.5e-3
    #: Circumferential gauge position [m] (converted with the gauge radius).
    circumferential: float = 0.5e-3
    #: Search half-width of the circumferential shift [m].
    circumferential_range: float = 1.5e-3
    #: Axial interference deviation: search grid half-width [m] (0: not fitted).
    interference_range: float = 10e-6
    #: Grid points of each of the two stages of the interference search (odd, >= 3).
    interference_points: int = 5


@dataclass(frozen=True)
class CalibrationData:
    """Samples of a run with known loads (any number of runs concatenated)."""

    #: Known bearing loads (K, 5) [N, N m].
    loads: np.ndarray
    #: Cage phase per row (K, n_rows) [rad] (from the filter; only modulo the ball spacing matters).
    cage: np.ndarray
    #: Measured strains (K, n_g) [m/m].
    strain: np.ndarray
    #: Valid samples (K, n_g).
    valid: np.ndarray
    #: Time within its run (K,) [s] (for the drift term).
    t: np.ndarray
    #: Run index of every sample (K,) [-] (each run has its own offsets and drift).
    run: np.ndarray

    def __post_init__(self):
        K = len(self.loads)
        for name, v, shape in (("loads", self.loads, (K, 5)), ("t", self.t, (K,)), ("run", self.run, (K,))):
            if np.shape(v) != shape:
                raise ValueError(f"calibration data: {name} must have shape {shape}, got {np.shape(v)}")
        if np.shape(self.strain) != np.shape(self.valid) or len(self.strain) != K or len(self.cage) != K:
            raise ValueError("calibration data: strain, valid and cage must have one row per load sample")
        if K < 50:
            raise ValueError(f"calibration data: {K} samples are too few (at least 50)")


@dataclass(frozen=True)
class GaugeCalibration:
    """A fitted calibration of one instrumented bearing (TOML table ``[calibration]``)."""

    #: Gauge names, in the order of the other arrays.
    names: tuple[str, ...]
    #: Gain per gauge [-] (1 = the FE prediction).
    gain: np.ndarray
    #: Axial shift per gauge [m].
    dz: np.ndarray
    #: Circumferential shift per gauge [rad].
    dpsi: np.ndarray
    #: Axial interference deviation from the bearing's description [m].
    interference: float = 0.0
    #: Posterior 1σ of gain, dz [m], dpsi [rad] per gauge and of the interference [m].
    sigma_gain: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sigma_dz: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sigma_dpsi: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sigma_interference: float = 0.0
    #: Residual rms per gauge [m/m] after the fit.
    residual_rms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: Samples used.
    n_samples: int = 0
    #: Ring shapes M of the model the fit used (0: rigid or not recorded); a replay with another M is
    #: warned about.
    shapes: int = 0
    #: The bearing it was fitted for: its name and content hash (:func:`flexbearing.model.bearing_hash`);
    #: "" if not recorded (then it is applied to any bearing with these gauges).
    bearing: str = ""
    bearing_hash: str = ""

    def __post_init__(self):
        if isinstance(self.names, str) or not all(isinstance(x, str) for x in self.names):
            raise ValueError(f"names: expected a list of gauge names, got {self.names!r}")
        object.__setattr__(self, "names", tuple(self.names))
        n = len(self.names)
        for name in ("interference", "sigma_interference"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise ValueError(f"{name}: expected a finite number [m], got {v!r}")
            object.__setattr__(self, name, float(v))
        for name in ("bearing", "bearing_hash"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"{name}: expected a string, got {getattr(self, name)!r}")
        for name in ("n_samples", "shapes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name}: expected an integer >= 0, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in ("gain", "dz", "dpsi", "sigma_gain", "sigma_dz", "sigma_dpsi", "residual_rms"):
            v = np.asarray(getattr(self, name), float)
            if name.startswith(("sigma", "residual")) and v.size == 0:
                v = np.zeros(n)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name}: expected {n} finite values (one per gauge), got "
                                 f"{v.tolist() if v.size < 20 else v.shape}")
            object.__setattr__(self, name, v)
        if not np.all(self.gain > 0.5) or not np.all(self.gain < 1.5):
            raise ValueError(f"gain: values outside (0.5, 1.5): {self.gain.tolist()}")

    @property
    def position_sigma(self) -> float:
        """1σ [m] of the gauges' axial positions after this calibration, for the filter's consider states
        (``sigma0_position``): the rms of the posterior σ of dz, at least 10 µm; the ±0.5 mm mounting
        tolerance's 0.29 mm when the calibration has no σ (all zero)."""
        if not np.any(self.sigma_dz > 0):
            return 0.29e-3
        return max(10e-6, float(np.sqrt(np.mean(self.sigma_dz ** 2))))

    def check_bearing(self, bearing: Bearing, allow_other: bool = False) -> str | None:
        """Whether this calibration was fitted for ``bearing`` (as described, before calibration): a recorded
        name or content hash that differs is an error naming both (:class:`ValueError`), or with
        ``allow_other`` the returned warning (one line); None when it matches or records no bearing."""
        return check_recorded_bearing(self.bearing, self.bearing_hash, bearing, "calibration: fitted",
                                      "calibrate this bearing", allow_other)

    def apply(self, bearing: Bearing, strain: StrainModel,
              allow_other_bearing: bool = False) -> tuple[Bearing, StrainModel]:
        """The calibrated bearing (interference) and strain model (gains, positions). ``bearing`` is the
        bearing as described; one that is not the calibration's is refused (:meth:`check_bearing`)."""
        self.check_bearing(bearing, allow_other_bearing)
        if strain.layout.names and tuple(strain.layout.names) != tuple(self.names):
            raise ValueError(f"calibration: gauge names {list(self.names)} do not match the gauges of the strain "
                             f"model {list(strain.layout.names)}")
        b = bearing.replace(axial_interference=bearing.axial_interference + self.interference)
        return b, strain.calibrated(self.gain, self.dz, self.dpsi)

    def to_dict(self) -> dict:
        return {"names": list(self.names), "gain": self.gain.tolist(), "dz_m": self.dz.tolist(),
                "dpsi_rad": self.dpsi.tolist(), "interference_m": float(self.interference),
                "sigma_gain": self.sigma_gain.tolist(), "sigma_dz_m": self.sigma_dz.tolist(),
                "sigma_dpsi_rad": self.sigma_dpsi.tolist(), "sigma_interference_m": float(self.sigma_interference),
                "residual_rms": self.residual_rms.tolist(), "n_samples": int(self.n_samples),
                "shapes": int(self.shapes), "bearing": self.bearing, "bearing_hash": self.bearing_hash}

    @classmethod
    def from_dict(cls, d: dict, where: str = "[calibration]") -> "GaugeCalibration":
        keys = {"names": "names", "gain": "gain", "dz_m": "dz", "dpsi_rad": "dpsi", "interference_m": "interference",
                "sigma_gain": "sigma_gain", "sigma_dz_m": "sigma_dz", "sigma_dpsi_rad": "sigma_dpsi",
                "sigma_interference_m": "sigma_interference", "residual_rms": "residual_rms",
                "n_samples": "n_samples", "shapes": "shapes", "bearing": "bearing", "bearing_hash": "bearing_hash"}
        unknown = sorted(set(d) - set(keys))
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {unknown}; expected {sorted(keys)}")
        for k in ("names", "gain", "dz_m", "dpsi_rad"):
            if k not in d:
                raise ValueError(f"{where}: missing key {k!r}")
        kw = {keys[k]: v for k, v in d.items()}
        try:
            return cls(**kw)
        except (ValueError, TypeError) as e:
            raise ValueError(f"{where} {e}") from None


def _element_loads(balls: BallSet, ring: RingModel, F, cage):
    sol, fs = solve_flexible(balls, ring, F, cage, check=False)
    ok = np.asarray(sol.converged, bool)
    st = fs.state
    return st.azimuth, st.Q_r, st.Q_z, ok


def _parabola_min(x, y):
    """Vertex of the parabola through the minimum of y (x uniform) and its neighbours (clipped)."""
    j = int(np.argmin(y))
    if j == 0 or j == len(y) - 1:
        return float(x[j])
    y0, y1, y2 = y[j - 1], y[j], y[j + 1]
    den = y0 - 2 * y1 + y2
    if den <= 0:
        return float(x[j])
    return float(x[j] + 0.5 * (x[1] - x[0]) * (y0 - y2) / den)


def _gauge_fits(row, psi, Qr, Qz, sm, z, valid, T, run_cols, prior: CalibrationPrior, radius, sig):
    """MAP fits of every gauge (module docstring): a grid over dψ (shared by the gauges, so the influence
    is evaluated once per grid point), a parabola through each gauge's minimum, and the linear solve there.

    Returns per gauge (objective, x = (a, c, offsets..., drifts...), normal matrix, dψ, var(dψ) unscaled).
    """
    n_g = z.shape[1]
    n_run = run_cols.shape[1]
    W = valid.astype(float)
    Z = np.where(valid, z, 0.0)
    # prior: a ~ N(1, σ_a²), c = a·dz ~ N(0, σ_dz²) (a ≈ 1); offsets and drifts free
    Pd = np.zeros(2 + 2 * n_run)
    Pd[0], Pd[1] = (sig / prior.gain) ** 2, (sig / prior.dz) ** 2
    # offsets and drifts: practically free (1σ 1000 µε and 1000 µε/s), only so that a gauge without valid
    # samples in a run still has a solvable (prior-only) fit
    Pd[2:2 + n_run], Pd[2 + n_run:] = (sig / 1e-3) ** 2, (sig / 1e-3) ** 2
    m = np.zeros_like(Pd)
    m[0] = 1.0
    tail = np.concatenate([run_cols, run_cols * T[:, None]], axis=1)

    def solve(E0, E1, g, dpsi):
        A = np.column_stack([E0, E1, tail]) * W[:, g, None]
        y = Z[:, g]
        N = A.T @ A + np.diag(Pd)
        x = np.linalg.solve(N, A.T @ y + Pd * m)
        r = y - A @ x
        J = float(r @ r + np.sum(Pd * (x - m) ** 2) + (sig * dpsi * radius / prior.circumferential) ** 2)
        return J, x, N

    half = prior.circumferential_range / radius
    grid = np.linspace(-half, half, 25)
    Js = np.empty((grid.size, n_g))
    for k, d in enumerate(grid):
        E0 = sm.strain_rz(row, psi - d, Qr, Qz)
        E1 = sm.strain_rz_dz(row, psi - d, Qr, Qz)
        for g in range(n_g):
            Js[k, g] = solve(E0[:, g], E1[:, g], g, d)[0]
    h = grid[1] - grid[0]
    out = []
    for g in range(n_g):
        d = _parabola_min(grid, Js[:, g])
        E0 = sm.strain_rz(row, psi - d, Qr, Qz)[:, g]
        E1 = sm.strain_rz_dz(row, psi - d, Qr, Qz)[:, g]
        J, x, N = solve(E0, E1, g, d)
        k = int(np.clip(np.argmin(Js[:, g]), 1, grid.size - 2))
        curv = (Js[k - 1, g] - 2 * Js[k, g] + Js[k + 1, g]) / h ** 2
        var_dpsi = 2 * sig ** 2 / curv if curv > 0 else (prior.circumferential / radius) ** 2
        out.append((J, x, N, d, var_dpsi))
    return out


def fit_calibration(data: CalibrationData, strain: StrainModel, ring: RingModel, bearing: Bearing, *,
                    prior: CalibrationPrior = CalibrationPrior(), gauge_radius: float = 52.0e-3,
                    noise_rms: float = 1e-6, balls_of: Callable[[Bearing], BallSet] = ball_set,
                    progress: Callable[[int, int], None] | None = None) -> GaugeCalibration:
    """Fit gains, gauge positions and the preload deviation to a run with known loads (module docstring).

    ``strain`` must be direction-resolved with ``G_rz_dz`` (the estimator's FE strain model); ``ring`` the
    estimator's ring model (M shapes); ``noise_rms`` the gauge noise [m/m] that scales the priors;
    ``gauge_radius`` [m] converts the circumferential prior and search range to angles (the built-in
    ring's outer radius, 52 mm).
    Invalid samples (per gauge) get zero weight; samples whose flexible solve fails are dropped.
    """
    if strain.G_rz is None or strain.G_rz_dz is None:
        raise ValueError("calibration needs a direction-resolved strain model with its axial derivative")
    n_g = strain.n_gauges
    z_all = np.asarray(data.strain, float)
    if z_all.shape[1] != n_g:
        raise ValueError(f"calibration data has {z_all.shape[1]} gauges, the strain model {n_g}")
    valid = np.asarray(data.valid, bool) & np.isfinite(z_all)
    runs = np.unique(data.run)
    names = tuple(strain.layout.names) or tuple(f"g{k}" for k in range(n_g))
    for g in range(n_g):
        for r in runs:
            n_ok = int(valid[data.run == r, g].sum())
            if n_ok < 20:
                log.warning("calibration: gauge %s has %d valid samples in run %d: its offset and drift there "
                            "rest on the priors", names[g], n_ok, int(r))
    run_cols = (np.asarray(data.run)[:, None] == runs[None, :]).astype(float)
    T = np.asarray(data.t, float)
    sig = float(noise_rms)
    n_steps, done = 1, [0]

    def fit_all(di):
        done[0] += 1
        if progress:
            progress(done[0], n_steps)
        b = bearing.replace(axial_interference=bearing.axial_interference + di)
        balls = balls_of(b)
        psi, Qr, Qz, ok = _element_loads(balls, ring, data.loads, data.cage)
        use = valid & ok[:, None]
        out = _gauge_fits(balls.row, psi, Qr, Qz, strain, z_all, use, T, run_cols, prior, gauge_radius, sig)
        return sum(o[0] for o in out), [(o, use[:, g]) for g, o in enumerate(out)], ok

    if prior.interference_range > 0:
        # coarse grid, parabola, then a grid a quarter as wide around the vertex and a second parabola
        n_pts = max(3, prior.interference_points | 1)
        n_steps = 2 * n_pts + 1
        grid = np.linspace(-prior.interference_range, prior.interference_range, n_pts)
        Js = np.array([fit_all(d)[0] for d in grid])
        d1 = _parabola_min(grid, Js)
        h = (grid[1] - grid[0]) / 4
        grid = d1 + h * (np.arange(n_pts) - n_pts // 2)
        Js = np.array([fit_all(d)[0] for d in grid])
        di = _parabola_min(grid, Js)
        k = int(np.clip(np.argmin(Js), 1, n_pts - 2))
        curv = (Js[k - 1] - 2 * Js[k] + Js[k + 1]) / h ** 2
        # scaled by the fit's residual variance over the noise variance (never below 1)
        s2 = max(1.0, Js.min() / (max(1.0, float(valid.sum())) * sig ** 2))
        sig_di = math.sqrt(2 * sig ** 2 * s2 / curv) if curv > 0 else prior.interference_range
    else:
        di, sig_di = 0.0, 0.0
    _, out, ok = fit_all(di)
    gain, dz, dpsi, sg, sdz, sdp, rms = (np.zeros(n_g) for _ in range(7))
    for g, ((J, x, N, dbest, var_dpsi), w) in enumerate(out):
        n_w = max(1.0, w.sum())
        s2 = max(1.0, J / (n_w * sig ** 2))  # inflate by the fit's residual, never shrink below the noise
        C = np.linalg.inv(N) * sig ** 2 * s2
        a, c = x[0], x[1]
        gain[g], dz[g], dpsi[g] = a, c / a, dbest
        sg[g] = math.sqrt(C[0, 0])
        # dz = c / a: first-order propagation
        jac = np.array([-c / a ** 2, 1 / a])
        sdz[g] = math.sqrt(jac @ C[:2, :2] @ jac)
        sdp[g] = math.sqrt(var_dpsi * s2)
        rms[g] = math.sqrt(J / n_w)
    if prior.interference_range > 0 and abs(di) >= 0.999 * prior.interference_range:
        log.warning("calibration: the preload deviation %.3g m lies at the edge of its search range ±%.3g m",
                    di, prior.interference_range)
    edge = np.abs(dpsi) * gauge_radius >= 0.999 * prior.circumferential_range
    if edge.any():
        log.warning("calibration: circumferential shifts of %s at the edge of the search range ±%.3g m",
                    ", ".join(np.array(names)[edge]), prior.circumferential_range)
    return GaugeCalibration(names, gain, dz, dpsi, float(di), sg, sdz, sdp, float(sig_di), rms, int(ok.sum()),
                            shapes=int(getattr(ring, "M", 0) or 0), bearing=bearing.name,
                            bearing_hash=bearing_hash(bearing))
