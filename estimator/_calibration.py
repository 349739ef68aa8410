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

Every value of a :class:`GaugeCalibration` is checked when it is built (the Python constructor, the TOML
reader, the fit itself): a number where a number is expected (never a string, bool or array coerced),
finite, one per gauge, and within the bounds of what the fit assumes (``GAIN_RANGE``, ``DZ_LIMIT`` 2 mm,
``DPSI_LIMIT`` 0.1 rad, ``INTERFERENCE_LIMIT`` 20 µm, σ >= 0): a hand-edited or damaged calibration must
not replay (``interference_m = 1.0`` gave Fx RMSE 2e8 N). :class:`CalibrationPrior` refuses priors whose
search would end outside those bounds.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from flexbearing.model import (BallSet, Bearing, ConfigError, RingModel, StrainModel, ball_set, bearing_hash,
                               check_recorded_bearing, solve_flexible)

from ._table import is_integer, is_number, show_value

log = logging.getLogger("flexbearing.calibrate")

__all__ = ["CalibrationPrior", "GaugeCalibration", "CalibrationData", "CalibrationValueError", "fit_calibration",
           "GAIN_RANGE", "DZ_LIMIT", "DPSI_LIMIT", "INTERFERENCE_LIMIT", "RESIDUAL_LIMIT"]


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

    def __post_init__(self):
        for name in ("gain", "dz", "circumferential", "circumferential_range", "interference_range"):
            v = getattr(self, name)
            if not is_number(v) or not math.isfinite(v) or v < 0 or (v == 0 and name != "interference_range"):
                raise ValueError(f"calibration prior: {name}: expected a finite number > 0, got {show_value(v)}")
        if not is_integer(self.interference_points) or self.interference_points < 3:
            raise ValueError(f"calibration prior: interference_points: expected an integer >= 3, got "
                             f"{show_value(self.interference_points)}")
        # the fit's own reach must stay within what GaugeCalibration accepts: a prior σ within the bounds,
        # and the interference search (its second stage ends at most a quarter of the range beyond it)
        if self.dz > DZ_LIMIT or self.gain > GAIN_RANGE[1] - 1:
            raise ValueError(f"calibration prior: dz {self.dz:g} m, gain {self.gain:g}: a prior σ beyond the "
                             f"calibration's bounds (±{DZ_LIMIT:g} m, gain in {GAIN_RANGE})")
        if 1.25 * self.interference_range > INTERFERENCE_LIMIT:
            raise ValueError(f"calibration prior: interference_range {self.interference_range:g} m: the search "
                             f"would reach beyond the calibration's bound ±{INTERFERENCE_LIMIT:g} m")


# Bounds of the calibrated values (checked by GaugeCalibration, so a hand-edited or damaged calibration file
# is refused when read instead of replaying with nonsense: interference_m = 1.0 gave Fx RMSE 2e8 N). They
# come from what the fit assumes (CalibrationPrior) and what the model it feeds can represent:

#: Gain [-]: the fit's prior is 1 ± 5 %; a gauge reading half or 1.5 times the FE prediction is a wiring
#: or gauge-factor error, not a calibration.
GAIN_RANGE = (0.5, 1.5)
#: |dz| [m]: 4σ of the fit's 0.5 mm axial prior (4 × the ±0.5 mm mounting tolerance), twice the ±1 mm over
#: which the first-order axial shift holds (its FE derivative is a central difference over ±1 mm).
DZ_LIMIT = 4 * CalibrationPrior.dz
#: |dψ| [rad]: the same 2 mm of arc at a 20 mm gauge radius (10σ of the 0.5 mm circumferential prior at the
#: HBU3's 52 mm); the fit itself searches only ±1.5 mm of arc (±0.029 rad on the HBU3). Far below π.
DPSI_LIMIT = 0.1
#: |interference| [m]: twice the fit's ±10 µm preload search range (the search ends within 1.25 times it;
#: the simulator draws ±5 µm, the HBU3's own axial interference is 30 µm).
INTERFERENCE_LIMIT = 2 * CalibrationPrior.interference_range
#: Residual rms [m/m]: 1 % strain is beyond the elastic range of any bearing steel (a unit mix-up).
RESIDUAL_LIMIT = 1e-2


class CalibrationValueError(ConfigError):
    """A calibration value of the wrong type or outside its bound; ``field`` is the attribute
    (:meth:`GaugeCalibration.from_dict` names the TOML key with it). One line."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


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

    #: Per-gauge arrays: (unit, bound of |value| or (lo, hi), why) checked by ``__post_init__``.
    _ARRAYS = {
        "gain": ("", GAIN_RANGE, "the fit's prior is 1 ± 5 %"),
        "dz": ("m", DZ_LIMIT, "4σ of the fit's 0.5 mm axial prior; the first-order shift holds within ±1 mm"),
        "dpsi": ("rad", DPSI_LIMIT, "2 mm of arc at a 20 mm gauge radius; the fit searches ±1.5 mm of arc"),
        "sigma_gain": ("", (0.0, 0.5), "a 1σ: >= 0, at most the gain's own range"),
        "sigma_dz": ("m", (0.0, DZ_LIMIT), "a 1σ: >= 0, at most dz's own bound"),
        "sigma_dpsi": ("rad", (0.0, DPSI_LIMIT), "a 1σ: >= 0, at most dpsi's own bound"),
        "residual_rms": ("m/m", (0.0, RESIDUAL_LIMIT), "an rms: >= 0; 1 % strain is a unit mix-up"),
    }
    _SCALARS = {
        "interference": ("m", INTERFERENCE_LIMIT, "twice the fit's ±10 µm preload search range"),
        "sigma_interference": ("m", (0.0, INTERFERENCE_LIMIT), "a 1σ: >= 0, at most the interference's bound"),
    }

    def __post_init__(self):
        """Every value checked for its type (a string, bool or array where a number is expected is refused,
        never coerced), finiteness, length (one per gauge) and its bound (module constants ``*_LIMIT``:
        what the fit assumes); the error (:class:`CalibrationValueError`, a :class:`ValueError`) is one line
        naming the field, the gauge, the value and the bound."""
        def fail(name, msg, label=None):
            raise CalibrationValueError(name, f"{label or name}: {msg}")

        names = self.names
        if (isinstance(names, str) or not isinstance(names, (list, tuple, np.ndarray)) or len(names) == 0
                or not all(isinstance(x, str) and x for x in names)):
            fail("names", f"expected a list of gauge names (non-empty strings), got {show_value(names)}")
        object.__setattr__(self, "names", tuple(str(x) for x in names))
        n = len(self.names)

        def number(name, label, v, unit, b, why):
            u = f" [{unit}]" if unit else ""
            if not is_number(v):
                fail(name, f"expected a number{u}, got {show_value(v)}", label)
            if not math.isfinite(v):
                fail(name, f"expected a finite number{u}, got {show_value(v)}", label)
            if not isinstance(b, tuple):  # |v| <= b
                ok, text = abs(v) <= b, f"±{b:g}{' ' + unit if unit else ''}"
            elif b == GAIN_RANGE:  # open
                ok, text = b[0] < v < b[1], f"({b[0]:g}, {b[1]:g})"
            else:
                ok, text = b[0] <= v <= b[1], f"[{b[0]:g}, {b[1]:g}]{' ' + unit if unit else ''}"
            if not ok:
                fail(name, f"{show_value(v)}{' ' + unit if unit else ''} is outside {text} ({why})", label)
            return float(v)

        for name, (unit, b, why) in self._SCALARS.items():
            object.__setattr__(self, name, number(name, name, getattr(self, name), unit, b, why))
        for name, (unit, b, why) in self._ARRAYS.items():
            v = getattr(self, name)
            u = f" [{unit}]" if unit else ""
            if isinstance(v, np.ndarray) and v.ndim == 1:
                v = v.tolist()
            if not isinstance(v, (list, tuple)):
                fail(name, f"expected {n} finite values{u} (one per gauge), got {show_value(v)}")
            if len(v) == 0 and name.startswith(("sigma", "residual")):
                v = [0.0] * n  # not recorded
            if len(v) != n:
                fail(name, f"expected {n} finite values{u} (one per gauge), got {len(v)}: {show_value(v)}")
            out = np.array([number(name, f"{name}[{g}] (gauge {self.names[g]})", x, unit, b, why)
                            for g, x in enumerate(v)], float)
            object.__setattr__(self, name, out)
        for name in ("n_samples", "shapes"):
            v = getattr(self, name)
            if not is_integer(v) or v < 0:
                fail(name, f"expected an integer >= 0, got {show_value(v)}")
            object.__setattr__(self, name, int(v))
        for name in ("bearing", "bearing_hash"):
            if not isinstance(getattr(self, name), str):
                fail(name, f"expected a string, got {show_value(getattr(self, name))}")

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
        """From the TOML table (keys with units: ``dz_m``, ...); unknown or missing keys and every value
        check of the constructor are one-line errors starting with ``where`` and naming the key."""
        if not isinstance(d, dict):
            raise ConfigError(f"{where}: expected a table, got {show_value(d)}")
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
        except CalibrationValueError as e:  # name the TOML key (dz_m) where it differs from the field (dz)
            key = next((k for k, f in keys.items() if f == e.field), e.field)
            raise CalibrationValueError(e.field, f"{where} {e}" if key == e.field else f"{where} {key}: {e}") from None
        except (ValueError, TypeError) as e:
            raise ConfigError(f"{where} {' '.join(str(e).split())}") from None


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
    if not (is_number(gauge_radius) and gauge_radius > 0 and prior.circumferential_range / gauge_radius <= DPSI_LIMIT):
        raise ValueError(f"calibration: the circumferential search ±{prior.circumferential_range:g} m at the gauge "
                         f"radius {show_value(gauge_radius)} m exceeds the calibration's bound ±{DPSI_LIMIT:g} rad")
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
    try:
        return GaugeCalibration(names, gain, dz, dpsi, float(di), sg, sdz, sdp, float(sig_di), rms, int(ok.sum()),
                                shapes=int(getattr(ring, "M", 0) or 0), bearing=bearing.name,
                                bearing_hash=bearing_hash(bearing))
    except CalibrationValueError as e:  # a fit outside what it assumes: say so rather than write it
        raise CalibrationValueError(e.field, f"calibration: the fit gives {e}: outside what the fit assumes; "
                                             f"check the gauges' mounting, the known loads and the strain units"
                                    ) from None
