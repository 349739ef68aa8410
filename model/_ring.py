"""Outer-race flexibility: static deformation shapes and Fourier compliance (paper §3, eqs. 13–19).

The raceway deformation caused by a ball load q at azimuth Ψ is written (eqs. 13–14)

    u(ψ) = φ(ψ) Θ(Ψ) q(Ψ)

with the normalised static deformation shapes (eq. 15)

    φ(ψ) = [sin ψ, …, sin Mψ, cos ψ, …, cos Mψ]                      (1 × 2M, dimensionless)

optionally preceded by the uniform shape 1 (m = 0, an extension: not in the paper's set), and the
compliance functions (eqs. 16–17), one Fourier series per shape,

    θ_m(Ψ) = ½ a_{m,0} + Σ_{k=1..K} a_{m,k} cos kΨ + b_{m,k} sin kΨ     [m/N]

identified from an FE study of the outer ring (eq. 18, read as the Fourier projection — physics notes):

    θ_m(Ψ) = (1/π) ∫_{−π}^{π} u_FE(ψ, Ψ) φ_m(ψ) dψ / q      (1/(2π) for the uniform shape).

Response channels. The paper (§2.4, §4.1.1) uses one channel: the radial deformation of a reference
profile between the raceways, shared by both rows' outer groove centres, driven by the radial element
loads Q_r (eq. 19); the FE's unit load along the nominal contact angle α0 has radial part cos α0, so
dividing by it gives the compliance per unit radial load. The direction-resolved variant
(:func:`fit_raceway_model`) has one channel per row and direction — the radial and the axial
displacement of that row's raceway — fitted from the FE raceway response, and is driven by the element
loads projected on each row's nominal contact normal, q = Q_r n0_r + Q_z n0_z (the FE load direction).

For all balls (eq. 19), with modal coordinates c (n_channels × n_shapes) [m]:

    c_ch = Σ_n Θ_{row(n), ch}(ψ_n) q_n,     u_{e}(ball n) = Σ_{ch → (row(n), e)} φ(ψ_n) · c_ch

M = 0 without the uniform shape has no shapes and is the rigid model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


class FitError(ValueError):
    """FE results cannot be fitted (grid, shape or order problem); the message names the field."""


def shapes(psi, M: int, m0: bool = False) -> np.ndarray:
    """Deformation shapes of eq. (15): (..., n_shapes) = [1]? ++ [sin mψ]_{m=1..M} ++ [cos mψ]_{m=1..M}."""
    psi = np.asarray(psi, dtype=float)
    m = np.arange(1, M + 1)
    arg = psi[..., None] * m
    parts = [np.sin(arg), np.cos(arg)]
    if m0:
        parts.insert(0, np.ones(psi.shape + (1,)))
    return np.concatenate(parts, axis=-1)


def _projection_weights(M: int, m0: bool) -> np.ndarray:
    """Factor of the Fourier projection per shape: 1/π, and 1/(2π) for the uniform shape."""
    w = np.full(2 * M + int(m0), 1.0 / np.pi)
    if m0:
        w[0] = 0.5 / np.pi
    return w


def _fourier_basis(Psi, K: int) -> np.ndarray:
    """Basis of eq. (17): (..., 2K+1) = [½, cos kΨ (k=1..K), sin kΨ (k=1..K)]."""
    Psi = np.asarray(Psi, dtype=float)
    k = np.arange(1, K + 1)
    arg = Psi[..., None] * k
    half = np.full(Psi.shape + (1,), 0.5)
    return np.concatenate([half, np.cos(arg), np.sin(arg)], axis=-1)


#: The paper's single channel: radial deformation of the reference profile, for every row.
SHARED_RADIAL = ((-1, 0),)


@dataclass(frozen=True, eq=False)
class RingModel:
    """Fitted outer-ring compliance (eqs. 14–17) for a bearing's rows.

    ``coef[r, ch, j, :]`` holds, for loads on row r, response channel ch and shape j, the series
    ``[a_0, a_1..a_K, b_1..b_K]`` of eq. (17) [m/N].
    """

    #: Number of shape orders M (2M trigonometric shapes).
    M: int
    #: Fourier order K of the compliance functions.
    K: int
    #: Coefficients, shape (n_rows, n_channels, n_shapes, 2K+1) [m/N].
    coef: np.ndarray
    #: Row names, in the bearing's row order.
    rows: tuple[str, ...]
    #: Response channels: (row index or −1 for all rows, component 0 radial / 1 axial).
    channels: tuple[tuple[int, int], ...] = SHARED_RADIAL
    #: Include the uniform (m = 0) shape.
    m0: bool = False
    #: Drive weights per row (n_rows, 2): q = w_r Q_r + w_z Q_z [-]; default radial (eq. 19).
    drive: np.ndarray | None = None
    #: Provenance and settings (bearing, FE settings and hash, fit report); JSON-serialisable.
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        c = np.asarray(self.coef, dtype=float)
        if c.ndim == 3:  # (n_rows, n_shapes, 2K+1): single channel
            c = c[:, None]
        want = (len(self.rows), len(self.channels), 2 * self.M + int(self.m0), 2 * self.K + 1)
        if c.shape != want:
            raise FitError(f"coef: expected shape {want} for {len(self.rows)} rows, "
                           f"{len(self.channels)} channels, M = {self.M}, K = {self.K}; got {c.shape}")
        object.__setattr__(self, "coef", c)
        drive = np.tile([1.0, 0.0], (len(self.rows), 1)) if self.drive is None else np.asarray(self.drive, float)
        if drive.shape != (len(self.rows), 2):
            raise FitError(f"drive: expected shape ({len(self.rows)}, 2), got {drive.shape}")
        object.__setattr__(self, "drive", drive)
        object.__setattr__(self, "channels", tuple(tuple(int(v) for v in ch) for ch in self.channels))

    @property
    def n_shapes(self) -> int:
        """Shapes per channel: 2M (+1 with the uniform shape)."""
        return 2 * self.M + int(self.m0)

    @property
    def n_coords(self) -> int:
        """Modal coordinates: channels × shapes."""
        return len(self.channels) * self.n_shapes

    @property
    def rigid(self) -> bool:
        return self.n_shapes == 0

    def theta(self, row, Psi) -> np.ndarray:
        """Compliance functions Θ_row(Ψ) of eqs. (16)–(17), (..., n_channels, n_shapes) [m/N]."""
        B = _fourier_basis(Psi, self.K)  # (..., 2K+1)
        C = self.coef[np.asarray(row)]  # (..., n_ch, n_sh, 2K+1)
        return np.einsum("...cjk,...k->...cj", C, B)

    def selector(self, row) -> np.ndarray:
        """(N, 2, n_channels) 0/1: which channels move component e of a ball on ``row``."""
        row = np.asarray(row)
        S = np.zeros(row.shape + (2, len(self.channels)))
        for c, (r, e) in enumerate(self.channels):
            S[..., e, c] = (row == r) | (r == -1)
        return S

    def truncated(self, M: int, K: int | None = None) -> "RingModel":
        """The same fit with fewer shapes (and optionally a lower order): M' ≤ M, K' ≤ K.

        Exact, because the Fourier projections of eqs. (17)–(18) do not depend on the number of terms.
        """
        K = self.K if K is None else K
        if not (0 <= M <= self.M and 0 <= K <= self.K):
            raise FitError(f"cannot truncate M={self.M}, K={self.K} to M={M}, K={K}")
        off = int(self.m0)
        sel = np.r_[0:off, off:off + M, off + self.M:off + self.M + M]
        kk = np.r_[0, 1:K + 1, self.K + 1:self.K + 1 + K]
        return RingModel(M, K, self.coef[:, :, sel][..., kk], self.rows, self.channels, self.m0,
                         self.drive, dict(self.meta, M=M, K=K))

    def without_uniform(self) -> "RingModel":
        """The model without the m = 0 shape (the paper's set)."""
        if not self.m0:
            return self
        return RingModel(self.M, self.K, self.coef[:, :, 1:], self.rows, self.channels, False,
                         self.drive, dict(self.meta, m0=False))


def _check_uniform(x: np.ndarray, name: str) -> float:
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size < 4:
        raise FitError(f"{name}: expected a 1-D azimuth grid with at least 4 points, got shape {x.shape}")
    dx = np.diff(x)
    step = 2 * np.pi / x.size
    if not np.allclose(dx, step, rtol=1e-6, atol=1e-9):
        raise FitError(
            f"{name}: the Fourier projection of eq. (18) needs a uniform grid covering the full circle "
            f"({x.size} points would be {np.degrees(step):.4g} deg apart); got steps from "
            f"{np.degrees(dx.min()):.4g} to {np.degrees(dx.max()):.4g} deg")
    return step


def _project(Psi, psi, u, M, K, m0, scale):
    """u (n_rows, n_ch, N_L, N_P) → coefficients (n_rows, n_ch, n_shapes, 2K+1) (eqs. 17–18)."""
    dpsi = _check_uniform(psi, "profile_azimuth")
    dPsi = _check_uniform(Psi, "load_azimuth")
    if not (0 <= M and 2 * M < psi.size):
        raise FitError(f"M = {M}: needs 0 <= 2M < {psi.size} profile points")
    if not (0 <= K and 2 * K < Psi.size):
        raise FitError(f"K = {K}: needs 0 <= 2K < {Psi.size} load azimuths")
    phi = shapes(psi, M, m0) * _projection_weights(M, m0)  # (N_P, n_sh)
    theta = np.einsum("rcji,im->rcjm", u, phi) * dpsi / scale[:, None, None, None]  # eq. (18)
    B = _fourier_basis(Psi, K)
    coef = np.einsum("rcjm,jk->rcmk", theta, B) * dPsi / np.pi  # eq. (17)
    coef[..., 0] *= 2.0  # the basis entry is ½; a_0 = (1/π) Σ θ ΔΨ
    return coef


def fit_ring_model(load_azimuth, profile_azimuth, u_ref, M: int, K: int, rows: tuple[str, ...],
                   radial_fraction=1.0, meta: dict | None = None, m0: bool = False) -> RingModel:
    """The paper's ring model: one shared radial channel from the reference profile (eqs. 17–18).

    Parameters
    ----------
    load_azimuth : (N_L,) uniform azimuths Ψ_j of the FE unit loads [rad].
    profile_azimuth : (N_P,) uniform azimuths ψ_i of the reference profile [rad].
    u_ref : (n_rows, N_L, N_P) radial reference-profile displacement per unit load on row r [m/N].
    M, K : number of shape orders and Fourier order; 2M < N_P and 2K < N_L (Nyquist).
    rows : row names (length n_rows).
    radial_fraction : (n_rows,) or scalar, cos α0 of the FE load direction, so that the compliance is
        per unit radial load (eq. 19 multiplies by Q_r).
    m0 : include the uniform shape (extension).
    """
    u = np.asarray(u_ref, dtype=float)
    Psi = np.asarray(load_azimuth, dtype=float)
    psi = np.asarray(profile_azimuth, dtype=float)
    if u.ndim != 3 or u.shape[1:] != (Psi.size, psi.size) or u.shape[0] != len(rows):
        raise FitError(
            f"u_ref: expected shape (n_rows={len(rows)}, N_L={Psi.size}, N_P={psi.size}), got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise FitError("u_ref: contains NaN or infinite values")
    frac = np.broadcast_to(np.asarray(radial_fraction, dtype=float), (len(rows),))
    coef = _project(Psi, psi, u[:, None], M, K, m0, frac)
    return RingModel(M, K, coef, tuple(rows), SHARED_RADIAL, m0, None,
                     dict(meta or {}, M=M, K=K, variant="profile", m0=m0))


def fit_raceway_model(race_azimuth, u_race, normals, M: int, K: int, rows: tuple[str, ...],
                      meta: dict | None = None, m0: bool = True) -> RingModel:
    """Direction-resolved ring model: radial and axial channel per row from the raceway response.

    ``u_race[r, j, s, k, e]`` (n_rows, N_R, n_rows, N_R, 2) is the displacement component e of row s's
    raceway at azimuth k per unit load along row r's nominal contact normal ``normals[r]`` at azimuth j
    [m/N]; the model is driven by q = n0 · (Q_r, Q_z).
    """
    G = np.asarray(u_race, float)
    az = np.asarray(race_azimuth, float)
    n = len(rows)
    if G.shape != (n, az.size, n, az.size, 2):
        raise FitError(f"u_race: expected shape ({n}, {az.size}, {n}, {az.size}, 2), got {G.shape}")
    if not np.all(np.isfinite(G)):
        raise FitError("u_race: contains NaN or infinite values")
    # channels (s, e) in order s = 0.., e = radial, axial
    u = np.moveaxis(G, (2, 4), (1, 2)).reshape(n, 2 * n, az.size, az.size)  # (r, ch, j, k)
    coef = _project(az, az, u, M, K, m0, np.ones(n))
    channels = tuple((s, e) for s in range(n) for e in (0, 1))
    return RingModel(M, K, coef, tuple(rows), channels, m0, np.asarray(normals, float),
                     dict(meta or {}, M=M, K=K, variant="raceway", m0=m0))


def fit_report(load_azimuth, profile_azimuth, u_ref, rows, radial_fraction=1.0, Ms=(1, 2, 3, 4, 6, 10),
               Ks=(2, 4, 8, 16, 24), m0: bool = False) -> dict:
    """Relative RMS reconstruction error of u_ref by the ring model (paper's shapes, plus the uniform
    shape with ``m0``) against M and K.

    Returns ``{"M": [...], "K": [...], "error": [[e(M, K) ...] ...]}`` with
    e = ||u_fit − u_ref|| / ||u_ref|| over all rows, loads and profile points.
    """
    u = np.asarray(u_ref, dtype=float)
    Psi = np.asarray(load_azimuth, float)
    psi = np.asarray(profile_azimuth, float)
    frac = np.broadcast_to(np.asarray(radial_fraction, dtype=float), (len(rows),))
    Ms = [m for m in Ms if 2 * m < psi.size]
    Ks = [k for k in Ks if 2 * k < Psi.size]
    big = fit_ring_model(Psi, psi, u, max(Ms), max(Ks), rows, radial_fraction, m0=m0)
    err = []
    for M in Ms:
        line = []
        for K in Ks:
            rm = big.truncated(M, K)
            th = rm.theta(np.arange(len(rows))[:, None], Psi[None, :])[:, :, 0]  # (n_rows, N_L, 2M)
            fit = np.einsum("rjm,im->rji", th, shapes(psi, M, m0)) * frac[:, None, None]
            line.append(float(np.linalg.norm(fit - u) / np.linalg.norm(u)))
        err.append(line)
    return {"M": Ms, "K": Ks, "m0": m0, "error": err}
