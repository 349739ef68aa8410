"""Outer-race flexibility: static deformation shapes and Fourier compliance (paper §3, eqs. 13–19).

The radial raceway deformation caused by a radial load Q_r at azimuth Ψ is written (eqs. 13–14)

    u_r(ψ) = φ(ψ) Θ(Ψ) Q_r(Ψ)

with the normalised static deformation shapes (eq. 15)

    φ(ψ) = [sin ψ, …, sin Mψ, cos ψ, …, cos Mψ]                      (1 × 2M, dimensionless)

and the compliance functions (eqs. 16–17), one Fourier series per shape,

    θ_m(Ψ) = ½ a_{m,0} + Σ_{k=1..K} a_{m,k} cos kΨ + b_{m,k} sin kΨ     [m/N]

identified from an FE study of the outer ring (eq. 18, read as the Fourier projection — physics notes):

    θ_m(Ψ) = (1/π) ∫_{−π}^{π} u_ref(ψ, Q(Ψ)) φ_m(ψ) dψ / Q_r(Ψ).

The FE applies the unit load along a row's nominal contact angle α0, so its radial part is cos α0;
dividing by it gives the compliance per unit *radial* load that eq. (19) multiplies with Q_r. Each row of
the bearing has its own compliance functions (the loads of the two rows excite the shared shapes
differently, Table 2 applies loads on each raceway); the deformation shapes are shared, as the paper
assumes one set of bulk shapes for both raceways (§4.1.1). For all balls (eq. 19)

    u_r(ψ_n) = φ(ψ_n) c,    c = Σ_n Θ_{row(n)}(Ψ_n) Q_{r,n}                 (c: 2M modal coordinates [m])

M = 0 has no shapes and is the rigid model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


class FitError(ValueError):
    """FE results cannot be fitted (grid, shape or order problem); the message names the field."""


def shapes(psi, M: int) -> np.ndarray:
    """Deformation shapes φ(ψ) of eq. (15): (..., 2M) = [sin mψ]_{m=1..M} ++ [cos mψ]_{m=1..M}."""
    psi = np.asarray(psi, dtype=float)
    m = np.arange(1, M + 1)
    arg = psi[..., None] * m
    return np.concatenate([np.sin(arg), np.cos(arg)], axis=-1)


def _fourier_basis(Psi, K: int) -> np.ndarray:
    """Basis of eq. (17): (..., 2K+1) = [½, cos kΨ (k=1..K), sin kΨ (k=1..K)]."""
    Psi = np.asarray(Psi, dtype=float)
    k = np.arange(1, K + 1)
    arg = Psi[..., None] * k
    half = np.full(Psi.shape + (1,), 0.5)
    return np.concatenate([half, np.cos(arg), np.sin(arg)], axis=-1)


@dataclass(frozen=True, eq=False)
class RingModel:
    """Fitted outer-ring compliance (eqs. 14–17) for a bearing's rows.

    Coefficients are per unit radial load [m/N]; ``coef[r, j, :]`` holds, for row r and shape j
    (j < M: sin (j+1)ψ, j ≥ M: cos (j−M+1)ψ), the series ``[a_0, a_1..a_K, b_1..b_K]`` of eq. (17).
    """

    #: Number of shape orders M (2M shapes); 0 is the rigid model.
    M: int
    #: Fourier order K of the compliance functions.
    K: int
    #: Coefficients, shape (n_rows, 2M, 2K+1) [m/N].
    coef: np.ndarray
    #: Row names, in the bearing's row order.
    rows: tuple[str, ...]
    #: Provenance and settings (bearing, FE settings and hash, fit report); JSON-serialisable.
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        c = np.asarray(self.coef, dtype=float)
        if c.shape != (len(self.rows), 2 * self.M, 2 * self.K + 1):
            raise FitError(
                f"coef: expected shape {(len(self.rows), 2 * self.M, 2 * self.K + 1)} for "
                f"{len(self.rows)} rows, M = {self.M}, K = {self.K}; got {c.shape}")
        object.__setattr__(self, "coef", c)

    @property
    def n_shapes(self) -> int:
        """2M."""
        return 2 * self.M

    def theta(self, row, Psi) -> np.ndarray:
        """Compliance functions Θ_row(Ψ) of eqs. (16)–(17), (..., 2M) [m/N]; ``row`` broadcasts with Ψ."""
        B = _fourier_basis(Psi, self.K)  # (..., 2K+1)
        C = self.coef[np.asarray(row)]  # (..., 2M, 2K+1)
        return np.einsum("...jk,...k->...j", C, B)

    def truncated(self, M: int, K: int | None = None) -> "RingModel":
        """The same fit with fewer shapes (and optionally a lower order): M' ≤ M, K' ≤ K."""
        K = self.K if K is None else K
        if not (0 <= M <= self.M and 0 <= K <= self.K):
            raise FitError(f"cannot truncate M={self.M}, K={self.K} to M={M}, K={K}")
        sel = np.r_[0:M, self.M:self.M + M]
        kk = np.r_[0, 1:K + 1, self.K + 1:self.K + 1 + K]
        return RingModel(M, K, self.coef[:, sel][:, :, kk], self.rows, dict(self.meta, M=M, K=K))

    def deformation(self, psi, row, Psi, Q_r) -> np.ndarray:
        """Radial deformation u_r at azimuths ``psi`` (P,) from radial loads ``Q_r`` (N,) at ``Psi`` (N,)
        on rows ``row`` (N,) (eq. 19) [m]."""
        c = np.einsum("nj,n->j", self.theta(row, Psi), np.asarray(Q_r, float))
        return shapes(psi, self.M) @ c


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


def fit_ring_model(
    load_azimuth,
    profile_azimuth,
    u_ref,
    M: int,
    K: int,
    rows: tuple[str, ...],
    radial_fraction=1.0,
    meta: dict | None = None,
) -> RingModel:
    """Identify the compliance (eq. 18 as Fourier projection, then eq. 17 coefficients).

    Parameters
    ----------
    load_azimuth : (N_L,) uniform azimuths Ψ_j of the FE unit loads [rad].
    profile_azimuth : (N_P,) uniform azimuths ψ_i of the reference profile [rad].
    u_ref : (n_rows, N_L, N_P) radial reference-profile displacement per unit load on row r [m/N].
    M, K : number of shape orders and Fourier order; 2M < N_P and 2K < N_L (Nyquist).
    rows : row names (length n_rows).
    radial_fraction : (n_rows,) or scalar, the radial part of the FE unit load (cos α0 of the load
        direction) so that the result is per unit radial load.
    """
    u = np.asarray(u_ref, dtype=float)
    Psi = np.asarray(load_azimuth, dtype=float)
    psi = np.asarray(profile_azimuth, dtype=float)
    if u.ndim != 3 or u.shape[1:] != (Psi.size, psi.size) or u.shape[0] != len(rows):
        raise FitError(
            f"u_ref: expected shape (n_rows={len(rows)}, N_L={Psi.size}, N_P={psi.size}), got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise FitError("u_ref: contains NaN or infinite values")
    dpsi = _check_uniform(psi, "profile_azimuth")
    dPsi = _check_uniform(Psi, "load_azimuth")
    if not (0 <= M and 2 * M < psi.size):
        raise FitError(f"M = {M}: needs 0 <= 2M < {psi.size} profile points")
    if not (0 <= K and 2 * K < Psi.size):
        raise FitError(f"K = {K}: needs 0 <= 2K < {Psi.size} load azimuths")
    frac = np.broadcast_to(np.asarray(radial_fraction, dtype=float), (len(rows),))
    # eq. (18): θ_m(Ψ_j) = (1/π) Σ_i u(ψ_i, Ψ_j) φ_m(ψ_i) Δψ / Q_r
    phi = shapes(psi, M)  # (N_P, 2M)
    theta = np.einsum("rji,im->rjm", u, phi) * dpsi / np.pi / frac[:, None, None]  # (n_rows, N_L, 2M)
    # eq. (17): a_{m,k} = (1/π) Σ_j θ_m(Ψ_j) cos kΨ_j ΔΨ,  b_{m,k} likewise with sin
    B = _fourier_basis(Psi, K)  # (N_L, 2K+1)
    coef = np.einsum("rjm,jk->rmk", theta, B) * dPsi / np.pi
    coef[..., 0] *= 2.0  # basis entry is ½; a_0 = (1/π) Σ θ ΔΨ
    return RingModel(M, K, coef, tuple(rows), dict(meta or {}, M=M, K=K))


def fit_report(load_azimuth, profile_azimuth, u_ref, rows, radial_fraction=1.0, Ms=(1, 2, 3, 4, 6, 10),
               Ks=(2, 4, 8, 12, 16)) -> dict:
    """Relative RMS reconstruction error of u_ref by the fitted model against M and K.

    Returns ``{"M": [...], "K": [...], "error": [[e(M, K) ...] ...]}`` with
    e = ||u_fit − u_ref|| / ||u_ref|| over all rows, loads and profile points.
    """
    u = np.asarray(u_ref, dtype=float)
    Psi = np.asarray(load_azimuth, float)
    psi = np.asarray(profile_azimuth, float)
    frac = np.broadcast_to(np.asarray(radial_fraction, dtype=float), (len(rows),))
    Ms = [m for m in Ms if 2 * m < psi.size]
    Ks = [k for k in Ks if 2 * k < Psi.size]
    err = []
    for M in Ms:
        big = fit_ring_model(Psi, psi, u, M, max(Ks), rows, radial_fraction)
        line = []
        for K in Ks:
            rm = big.truncated(M, K)
            th = rm.theta(np.arange(len(rows))[:, None], Psi[None, :])  # (n_rows, N_L, 2M)
            fit = np.einsum("rjm,im->rji", th, shapes(psi, M)) * frac[:, None, None]
            line.append(float(np.linalg.norm(fit - u) / np.linalg.norm(u)))
        err.append(line)
    return {"M": Ms, "K": Ks, "error": err}
