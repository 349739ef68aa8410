"""Strain observation model: gauge strains from element loads (the filter's measurement function).

Each gauge on the outer ring's outer surface reads the superposition, over the balls of both rows at
their actual azimuths, of the FE strain influence function times the element load (physics notes):

    ε_g = gain_g · Σ_n G_g(row_n, ψ_n) Q_n + bias_g

G_g(r, Ψ) [1/N] is the circumferential strain at gauge g per unit ball load on row r at azimuth Ψ along
the row's nominal contact angle, from the same FE study as the ring model. The influence functions
already contain the ring deformation that each element load causes, so the ring's flexibility enters
here only through the element loads Q_n of the flexible model (eqs. 9, 13–19), not a second time.

Reduced form for the filter: the influence functions tabulated on a uniform azimuth grid (1° by
default) and interpolated periodic-cubic (Catmull–Rom); :func:`strain_interpolation_error` reports its accuracy
against the FE values by interpolating from a grid half as fine. The direction-resolved variant
(separate influence of the radial and axial load components, used by the reference truth) has
``G_rz (n_rows, N_S, 2, n_gauges)``: ε_g = Σ_n G_r Q_r,n + G_z Q_z,n.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._bearing import Bearing


@dataclass(frozen=True, eq=False)
class GaugeLayout:
    """Positions and electrical constants of the strain gauges (all arrays (n_gauges,))."""

    #: Azimuth of each gauge on the outer surface [rad].
    azimuth: np.ndarray
    #: Axial position of each gauge, bearing coordinates [m].
    z: np.ndarray
    #: Index of the row the gauge sits over [-] (for reports; the influence functions hold the physics).
    row: np.ndarray
    #: Gauge factor k [-] (ΔR/R = k ε); the model works in strain, the factor converts bridge signals.
    gauge_factor: np.ndarray
    #: Gauge names, e.g. "outboard@0".
    names: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        return int(np.size(self.azimuth))


def default_layout(bearing: Bearing, azimuths_deg=(0.0, 90.0, 180.0, 270.0)) -> GaugeLayout:
    """4 azimuths × 2 rows over the outer groove centres, as in the paper's experiment (§5.2)."""
    az, z, row, names = [], [], [], []
    for k, r in enumerate(bearing.rows):
        for a in azimuths_deg:
            az.append(np.radians(a))
            z.append(r.outer_groove_center_z)
            row.append(k)
            names.append(f"{r.name}@{a:g}")
    n = len(az)
    return GaugeLayout(np.array(az), np.array(z), np.array(row), np.full(n, 2.0), tuple(names))


def _catmull_rom(t):
    t2, t3 = t * t, t * t * t
    return np.stack([-0.5 * t3 + t2 - 0.5 * t, 1.5 * t3 - 2.5 * t2 + 1.0,
                     -1.5 * t3 + 2.0 * t2 + 0.5 * t, 0.5 * t3 - 0.5 * t2], axis=-1)


@dataclass(frozen=True, eq=False)
class StrainModel:
    """Tabulated strain influence functions and their fast evaluation."""

    #: (N_S,) uniform load-azimuth grid starting at 0 [rad].
    azimuth: np.ndarray
    #: (n_rows, N_S, n_gauges) strain per unit load along each row's nominal contact angle [1/N].
    G: np.ndarray
    #: Gauge layout the influence functions belong to.
    layout: GaugeLayout
    #: Optional (n_rows, N_S, 2, n_gauges) strain per unit radial / axial load [1/N].
    G_rz: np.ndarray | None = None
    #: Provenance.
    meta: dict = field(default_factory=dict)
    #: Optional (n_rows, N_S, 2, n_gauges) derivative of ``G_rz`` with respect to the gauge's axial
    #: position [1/(N m)] (gauge-position uncertainty: ε(z + Δz) ≈ Σ (G_rz + Δz ∂G_rz/∂z)·(Q_r, Q_z)).
    G_rz_dz: np.ndarray | None = None

    def __post_init__(self):
        G = np.asarray(self.G, float)
        n = np.size(self.azimuth)
        if G.ndim != 3 or G.shape[1] != n or G.shape[2] != self.layout.n:
            raise ValueError(f"G: expected (n_rows, {n}, {self.layout.n}), got {G.shape}")
        if not np.allclose(np.diff(self.azimuth), 2 * np.pi / n, atol=1e-9):
            raise ValueError("azimuth: strain influence needs a uniform grid over the full circle")
        object.__setattr__(self, "G", G)
        # Catmull–Rom as a local cubic: precompute per-interval polynomial coefficients for speed:
        # G(u) = c0 + c1 t + c2 t² + c3 t³ on [j, j+1).
        Gm1, G0, G1, G2 = (np.roll(G, s, axis=1) for s in (1, 0, -1, -2))
        c = np.stack([G0, 0.5 * (G1 - Gm1), Gm1 - 2.5 * G0 + 2 * G1 - 0.5 * G2,
                      0.5 * (G2 - Gm1) + 1.5 * (G0 - G1)], axis=-1)  # (n_rows, N_S, n_g, 4)
        object.__setattr__(self, "_coef", np.ascontiguousarray(c))

    @property
    def n_gauges(self) -> int:
        return self.layout.n

    def influence(self, row, psi) -> np.ndarray:
        """G_g(row, ψ) for balls on ``row`` (N,) at ``psi`` (..., N): (..., N, n_gauges) [1/N]."""
        n = np.size(self.azimuth)
        u = (np.asarray(psi, float) / (2 * np.pi / n)) % n
        j = np.floor(u).astype(np.intp)
        j = np.minimum(j, n - 1)
        t = (u - j)[..., None]
        c = self._coef[np.asarray(row), j]  # (..., N, n_g, 4)
        return c[..., 0] + t * (c[..., 1] + t * (c[..., 2] + t * c[..., 3]))

    def strain(self, row, psi, Q, gain=None, bias=None) -> np.ndarray:
        """Gauge strains (..., n_gauges) [m/m] from element loads ``Q`` (..., N) [N] at ``psi``."""
        eps = np.einsum("...ng,...n->...g", self.influence(row, psi), np.asarray(Q, float))
        if gain is not None:
            eps = eps * gain
        if bias is not None:
            eps = eps + bias
        return eps

    def strain_rz(self, row, psi, Q_r, Q_z, dz=None) -> np.ndarray:
        """Direction-resolved strains (..., n_gauges) from the radial and axial load components; ``dz``
        (n_gauges,) [m] shifts the gauges axially to first order (needs ``G_rz_dz``)."""
        if self.G_rz is None:
            raise ValueError("this strain model has no direction-resolved influence (G_rz)")
        out = self._rz(self.G_rz, row, psi, Q_r, Q_z)
        if dz is not None:
            if self.G_rz_dz is None:
                raise ValueError("this strain model has no axial derivative of its influence (G_rz_dz)")
            out = out + np.asarray(dz, float) * self._rz(self.G_rz_dz, row, psi, Q_r, Q_z)
        return out

    def strain_rz_dz(self, row, psi, Q_r, Q_z) -> np.ndarray:
        """∂ε/∂z_g (..., n_gauges) [1/m]: the strain change per metre of axial gauge shift."""
        if self.G_rz_dz is None:
            raise ValueError("this strain model has no axial derivative of its influence (G_rz_dz)")
        return self._rz(self.G_rz_dz, row, psi, Q_r, Q_z)

    def _rz(self, Grz, row, psi, Q_r, Q_z) -> np.ndarray:
        n = np.size(self.azimuth)
        u = (np.asarray(psi, float) / (2 * np.pi / n)) % n
        j = np.floor(u).astype(np.intp)
        w = _catmull_rom(u - j)  # (..., N, 4)
        row = np.asarray(row)
        out = 0.0
        for a in range(4):
            g = Grz[row, (j + a - 1) % n]  # (..., N, 2, n_g)
            out = out + np.einsum("...n,...ng->...g", w[..., a] * Q_r, g[..., 0, :]) \
                + np.einsum("...n,...ng->...g", w[..., a] * Q_z, g[..., 1, :])
        return out

    def calibrated(self, gain=None, dz=None, dpsi=None) -> "StrainModel":
        """The influence functions of gauges that differ from the nominal ones (a gauge calibration).

        ``gain`` (n_g,) [-] scales gauge g's strain (bridge and gauge-factor error, 1 = nominal); ``dz``
        (n_g,) [m] moves it axially, to first order through ``G_rz_dz`` (required when ``dz`` is given);
        ``dpsi`` (n_g,) [rad] moves it along the circumference: the gauge at ψ_g + dψ sees a load at Ψ as
        the nominal gauge sees one at Ψ − dψ (periodic cubic interpolation of the table). The order is
        shift, then axial correction, then gain. ``G`` (along the nominal contact angle) follows through the
        per-row least-squares projection G ≈ c_r·G_r + s_r·G_z (exact for tables made that way); without
        ``G_rz`` only ``gain`` and ``dpsi`` apply. ``G_rz_dz`` of the result is the shifted, scaled
        derivative, so the position states stay meaningful around the calibrated place.
        """
        n_g = self.layout.n

        def vec(v, name, default):
            if v is None:
                return np.full(n_g, default)
            v = np.asarray(v, float)
            if v.shape != (n_g,) or not np.all(np.isfinite(v)):
                raise ValueError(f"calibrated: {name} must be {n_g} finite values, got shape {v.shape}")
            return v

        gain_v, dz_v, dpsi_v = vec(gain, "gain", 1.0), vec(dz, "dz", 0.0), vec(dpsi, "dpsi", 0.0)
        if dz is not None and np.any(dz_v != 0) and (self.G_rz is None or self.G_rz_dz is None):
            raise ValueError("calibrated: an axial gauge shift needs G_rz and G_rz_dz")
        n = np.size(self.azimuth)
        rows = np.arange(self.G.shape[0])

        def shift(T):  # T (n_rows, N_S, ..., n_g): column g evaluated at Ψ − dψ_g
            if T is None or not np.any(dpsi_v):
                return None if T is None else T.copy()
            out = np.empty_like(T)
            u = ((self.azimuth[None, :] - dpsi_v[:, None]) / (2 * np.pi / n)) % n  # (n_g, N_S)
            j = np.floor(u).astype(np.intp)
            w = _catmull_rom(u - j)  # (n_g, N_S, 4)
            for g in range(n_g):
                Tg = T[..., g]  # (n_rows, N_S, ...)
                acc = 0.0
                for a in range(4):
                    acc = acc + w[g, :, a].reshape((1, n) + (1,) * (Tg.ndim - 2)) * Tg[:, (j[g] + a - 1) % n]
                out[..., g] = acc
            return out

        G, Grz, Gdz = shift(self.G), shift(self.G_rz), shift(self.G_rz_dz)
        if Grz is not None:
            # projection coefficients of the nominal-angle table on the direction-resolved one, per row
            proj = []
            for r in rows:
                A = self.G_rz[r].transpose(0, 2, 1).reshape(-1, 2)
                proj.append(np.linalg.lstsq(A, self.G[r].reshape(-1), rcond=None)[0])
            if Gdz is not None:
                Grz = Grz + dz_v * Gdz
            G = np.stack([np.einsum("sdg,d->sg", Grz[r], proj[r]) for r in rows])
            Grz = Grz * gain_v
            Gdz = None if Gdz is None else Gdz * gain_v
        G = G * gain_v
        meta = dict(self.meta, calibrated={"gain": gain_v.tolist(), "dz_m": dz_v.tolist(),
                                           "dpsi_rad": dpsi_v.tolist()})
        return StrainModel(self.azimuth, G, self.layout, Grz, meta, Gdz)

    def coarsened(self) -> "StrainModel":
        """Every second grid point (for :func:`strain_interpolation_error`)."""
        G_rz = None if self.G_rz is None else self.G_rz[:, ::2]
        dz = None if self.G_rz_dz is None else self.G_rz_dz[:, ::2]
        return StrainModel(self.azimuth[::2], self.G[:, ::2], self.layout, G_rz, dict(self.meta), dz)


def strain_interpolation_error(model: StrainModel) -> float:
    """Max error of the cubic interpolation from a grid half as fine, at the skipped FE points,
    relative to the peak |G| (the reduced model's accuracy against the FE)."""
    coarse = model.coarsened()
    psi = model.azimuth[1::2]
    worst = 0.0
    for r in range(model.G.shape[0]):
        got = coarse.influence(np.full(psi.size, r), psi)
        worst = max(worst, float(np.abs(got - model.G[r, 1::2]).max()))
    return worst / float(np.abs(model.G).max())
