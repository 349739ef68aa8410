r"""3D finite-element compliance study of a flanged HBU3-like outer ring.

This module replaces the COMSOL study of Kerst et al. (2018), §4.1.1, with a
scikit-fem model: the outer ring of a wheel-bearing unit (HBU3), with a bolted
flange whose bolt holes are connected to ground ("the knuckle") by springs, is
loaded by unit ball loads on each outer raceway, one load azimuth at a time,
and the responses the flexible bearing model needs are recorded:

* ``u_ref`` -- radial displacement of the reference profile between the rows
  (§4.1.1, Fig. 4/5; load step 5 deg and profile step 3 deg of Table 2), the
  input of the Fourier compliance fit, Eqs. (14)-(18);
* ``u_race`` -- radial and axial displacement of every raceway contact patch
  for a unit load on every raceway patch (the full raceway compliance, no
  Fourier truncation);
* ``strain`` -- hoop strain influence functions of the gauges on the outer
  cylindrical surface, at a load step of 1 deg or finer.

Model
-----
Geometry (cylindrical coordinates :math:`(r, \psi, z)`, :math:`z` along the
bearing axis, :math:`z > 0` outboard)::

          r
          ^        lug (N_bolt, at bolt_azimuths)         bolt spring (k_r, k_t, k_a)
    70 mm |            +-----+  <- lug_radius                 |
          |            |  o  |  <- bolt_radius (washer patch) v
    50 mm |          +-+-----+-+  <- flange_disc_radius   knuckle face = flange face
          |          |  flange  |                         at z = flange_z - t_f/2 = -5 mm
    43 mm +----------+----------+----------+  <- outer_radius (gauges here)
          |   ring body (wall between bore and OD)         |
  39.42mm +--------------------------------+  <- bore_radius = R_ref = R_o0 + r_o
          z_min   -8.81    |0|    +8.81   z_max        (grooves not resolved)
               inboard row   ref.   outboard row
                             profile

The bore is modelled as a cylinder at the groove-bottom radius
:math:`R_{ref} = R_{o0} + r_o` (Table 1); the grooves and the shoulders are
not resolved.  This makes the wall everywhere as thin as at the groove bottom,
i.e. slightly too compliant between the rows.  A ball load, which acts along
the contact line through the raceway contact point
:math:`(R_{o0} + r_o\cos\alpha,\ Z_{o0} - r_o\sin\alpha)`, is moved along its
own line of action onto the bore cylinder (statically equivalent) and spread
over the Hertz contact ellipse projected onto the bore.

Discretisation: a structured mesh of hexahedra in :math:`(r, \psi, z)` mapped
to Cartesian coordinates with quadratic (27-node) geometry, so the cylinders
are represented to :math:`O(\Delta\psi^4)`.  Default element: 20-node
serendipity ``ElementHexS2`` (see :class:`FESettings` for the measured choice).
Linear isotropic elasticity (``skfem.models.elasticity``), bolt springs as
consistent distributed springs over a washer patch on the knuckle face of
each lug, one sparse LU factorisation (SuperLU, symmetric-mode ordering) and
many right-hand sides.

Strain influence functions use Maxwell-Betti reciprocity: with
:math:`K` symmetric, the gauge reading for load vector :math:`f` is
:math:`\ell_g^T K^{-1} f = (K^{-1}\ell_g)^T f`, so one adjoint solve per gauge
gives the influence function at every load azimuth.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Callable, NamedTuple, Optional

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.special import roots_jacobi

from skfem import (Basis, BilinearForm, ElementHex1, ElementHex2,
                   ElementHexS2, FacetBasis, MeshHex1,
                   MeshHex2, asm)
from skfem.assembly import Dofs
from skfem.helpers import dot
from skfem.models.elasticity import lame_parameters

from ._instrumented import (Raceway, RingGeometry, default_gauges, hbu3_raceways, hertz_patch,  # noqa: F401
                            plain_ring)

__all__ = [
    "FESettings",
    "FEStudy",
    "RingModel",
    "build_ring_model",
    "run_fe_study",
    "modal_compliance",
    "interpolate_race",
    "ring_theory_compliance",
]

Progress = Callable[[int, int, str], None]

_DEG = np.pi / 180.0


# --------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class FESettings:
    """Discretisation and sampling of the FE study.

    Element choice (measured on this 2-core machine, flanged ring, 36 x 2 x 10
    cells): 20-node serendipity ``hexs2`` has 27.9 k DOFs and 29 M LU
    non-zeros against 50.1 k DOFs / 45 M for the 27-node ``hex2``, while
    u_ref, the modal compliances m = 2..6 and the peak gauge strain agree
    within 0.3 %, 0.5 % and 1.3 %.  Both are quadratic and free of the
    bending locking of trilinear ``hex1`` (kept for comparison only, not
    validated here).  The default mesh (72 cells around, 2.5 deg cells near the
    gauge azimuths, 2 cells through the wall, core axial step 2.6 mm) has 81 k
    DOFs; refining the axial step to 2.0 mm and the gauge cells to 1.25 deg
    changes u_ref by 0.04 %, modes 2..6 by < 0.05 % and the peak gauge strain
    by 1.2 % (tests/test_fe.py::test_mesh_convergence).
    """

    #: Target number of cells around the circumference (max step 2 pi / n).
    n_azimuth: int = 60
    #: Number of cells through the ring wall (bore to outer radius).
    n_radial: int = 3
    #: Axial resolution: max axial step L / n_axial in the core (from the
    #: lowest to the highest load / gauge / profile line, plus core_margin),
    #: three times that towards the ring ends.
    n_axial: int = 16
    #: Axial margin of the finely meshed core beyond the outermost line [m].
    core_margin: float = 4.0e-3
    #: Maximum radial cell size in the flange and lugs [m].
    flange_cell: float = 6.0e-3
    #: Element: "hexs2" (20-node serendipity), "hex2" (27-node), "hex1".
    element: str = "hexs2"
    #: Load azimuth step of the u_ref study [rad] (Table 2: 5 deg).
    load_step: float = 5.0 * _DEG
    #: Reference-profile azimuth step [rad] (Table 2: 3 deg).
    profile_step: float = 3.0 * _DEG
    #: Raceway load/response azimuth step for u_race [rad]; load_step must be
    #: an integer multiple of it.
    race_step: float = 2.5 * _DEG
    #: Load azimuth step of the strain influence functions [rad] (<= 1 deg).
    strain_step: float = 1.0 * _DEG
    #: Radius of the reference profile [m]; None: the bore (R_ref).
    profile_radius: Optional[float] = None
    #: Axial position of the reference profile [m] (between the rows).
    profile_z: float = 0.0
    #: Gauge grid length along the circumference [m]; the gauge reads the
    #: mean hoop strain over it (0: point strain).
    gauge_length: float = 2.0e-3
    #: Local azimuthal refinement around the gauge azimuths: (half-width
    #: [rad], max cell step [rad]); step 0 disables it.
    gauge_refine: tuple = (10.0 * _DEG, 2.5 * _DEG)
    #: Patch quadrature: points in the radial (Gauss-Jacobi) and angular
    #: (trapezoid) directions of the contact ellipse.
    patch_points: tuple = (6, 24)
    #: Also resolve the raceway compliance and the strain influence by load
    #: direction (unit radial and unit axial patch loads, ``u_race_rz`` and
    #: ``strain_rz``): needed by the reference (truth) model, whose balls load
    #: the ring along their actual contact angles. Doubles the raceway solves.
    direction_resolved: bool = False
    #: Semi-axes (circumferential, across the groove) [m] of the window over
    #: which the raceway *response* (``u_race``, ``u_race_rz``) is averaged
    #: (pressure-like weighting), or None for the Hertz patch itself. The
    #: displacement right under a Hertz patch contains the local indentation
    #: of the solid, which Hertz theory (K_n, eq. 1) already counts and which
    #: a mesh this coarse does not resolve: the bulk raceway motion the
    #: contact law needs is the average over a window a few patch sizes wide
    #: (docs/fe-study.md). Loads stay on the Hertz patch.
    response_window: Optional[tuple] = (4.0e-3, 3.0e-3)

    def __post_init__(self):
        if self.element not in ("hex1", "hex2", "hexs2"):
            raise ValueError("element must be 'hex1', 'hex2' or 'hexs2'")
        ratio = self.load_step / self.race_step
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("load_step must be an integer multiple of race_step")
        for name in ("load_step", "profile_step", "race_step", "strain_step"):
            n = 2 * np.pi / getattr(self, name)
            if abs(n - round(n)) > 1e-6:
                raise ValueError(f"{name} must divide 360 deg")


# --------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------


class FEStudy(NamedTuple):
    """Result of :func:`run_fe_study` (all per unit load, SI).

    ``n_rows`` is the number of raceways, loads act along each row's nominal
    contact normal with magnitude 1 N.
    """

    #: (N_L,) load azimuths of the u_ref study [rad] (Table 2: 5 deg).
    load_azimuth: np.ndarray
    #: (N_P,) reference-profile azimuths [rad] (Table 2: 3 deg).
    profile_azimuth: np.ndarray
    #: Radius of the reference profile [m] (bore surface = R_ref by default).
    profile_radius: float
    #: Axial position of the reference profile [m].
    profile_z: float
    #: (n_rows, N_L, N_P) radial (outward +) displacement of the reference
    #: profile per unit load on row r at load_azimuth[j] [m/N].
    u_ref: np.ndarray
    #: (N_R,) raceway load and response azimuths [rad].
    race_azimuth: np.ndarray
    #: (n_rows, N_R, n_rows, N_R, 2) Hertz-patch-weighted (radial, axial)
    #: displacement of row s at race_azimuth[k] per unit load on row r at
    #: race_azimuth[j]: u_race[r, j, s, k] [m/N].
    u_race: np.ndarray
    #: (n_rows, 2) load direction (n_r, n_z) of each row [-].
    race_normal: np.ndarray
    #: (n_rows, 2) patch centre (r, z) on the bore [m].
    race_point: np.ndarray
    #: (N_S,) load azimuths of the strain influence functions [rad].
    strain_azimuth: np.ndarray
    #: (n_rows, N_S, n_gauges) hoop strain at each gauge per unit load [1/N].
    strain: np.ndarray
    #: (n_gauges, 2) gauge (azimuth [rad], z [m]) on the outer surface.
    gauges: np.ndarray
    #: (n_rows, N_R, 2, n_rows, N_R, 2) or None: displacement component e of
    #: row s at race_azimuth[k] per unit load in direction d (0 radial, 1
    #: axial) on row r at race_azimuth[j]: u_race_rz[r, j, d, s, k, e] [m/N]
    #: (only with ``FESettings.direction_resolved``).
    u_race_rz: Optional[np.ndarray]
    #: (n_rows, N_S, 2, n_gauges): hoop strain per unit radial (d = 0) and axial (d = 1) load [1/N]
    #: (always computed: the adjoint solve makes it cheap).
    strain_rz: Optional[np.ndarray]
    #: Number of degrees of freedom.
    n_dofs: int
    #: Number of hexahedral cells.
    n_cells: int
    #: Wall-clock time per stage [s]: mesh, assemble, factorize, solve, post, total.
    timings: dict


# --------------------------------------------------------------------------
# Mesh
# --------------------------------------------------------------------------


def _subdivide(breaks, max_step):
    """Sorted grid containing ``breaks`` with steps <= max_step.

    ``max_step`` is a number or a callable of the interval midpoint.
    """
    breaks = np.unique(np.round(np.asarray(breaks, float), 12))
    out = [breaks[:1]]
    for x0, x1 in zip(breaks[:-1], breaks[1:]):
        h = max_step(0.5 * (x0 + x1)) if callable(max_step) else max_step
        n = max(1, int(np.ceil((x1 - x0) / h - 1e-9)))
        out.append(np.linspace(x0, x1, n + 1)[1:])
    return np.concatenate(out)


def _angle_dist(a, b):
    """Unsigned angular distance [rad]."""
    return np.abs((a - b + np.pi) % (2 * np.pi) - np.pi)


class _Grid(NamedTuple):
    r: np.ndarray      # (n_r+1,) radial nodes [m]
    psi: np.ndarray    # (n_psi+1,) azimuth nodes, psi[0] = 0, psi[-1] = 2 pi
    z: np.ndarray      # (n_z+1,) axial nodes [m]
    cell: np.ndarray   # (n_r, n_psi, n_z) cell index or -1
    n_body_r: int      # radial cells of the ring body


def _build_grid(geom: RingGeometry, s: FESettings, extra_z=(), extra_psi=(),
                fine_psi=()):
    L = geom.length
    r_body = np.linspace(geom.bore_radius, geom.outer_radius, s.n_radial + 1)
    zb = [geom.z_min, geom.z_max, *extra_z]
    pb = [0.0, 2 * np.pi, *[p % (2 * np.pi) for p in extra_psi]]
    if geom.flange:
        t2 = 0.5 * geom.flange_thickness
        zb += [geom.flange_z - t2, geom.flange_z + t2]
        rw = geom.washer_radius
        rb = [geom.outer_radius, geom.flange_disc_radius, geom.bolt_radius - rw,
              geom.bolt_radius + rw, geom.lug_radius]
        r_fl = _subdivide(rb, s.flange_cell)
        r = np.concatenate([r_body, r_fl[r_fl > geom.outer_radius + 1e-12]])
        dw = rw / geom.bolt_radius
        for a in geom.bolt_azimuths:
            pb += [a - geom.lug_half_angle, a + geom.lug_half_angle, a - dw, a + dw]
    else:
        r = r_body
    pb = [p % (2 * np.pi) if abs(p - 2 * np.pi) > 1e-12 else p for p in pb]
    hw, hf = s.gauge_refine
    fine_psi = np.asarray(fine_psi, float)
    if fine_psi.size and hf > 0:
        for c in fine_psi:
            pb += [(c - hw) % (2 * np.pi), (c + hw) % (2 * np.pi)]

        def h_psi(p):
            if np.min(_angle_dist(p, fine_psi)) < hw:
                return min(hf, 2 * np.pi / s.n_azimuth)
            return 2 * np.pi / s.n_azimuth
    else:
        h_psi = 2 * np.pi / s.n_azimuth
    psi = _subdivide(pb, h_psi)
    zb = [b for b in zb if geom.z_min - 1e-12 <= b <= geom.z_max + 1e-12]
    if geom.flange:  # at least two cells through the flange thickness
        zb += list(np.linspace(geom.flange_z - 0.5 * geom.flange_thickness,
                               geom.flange_z + 0.5 * geom.flange_thickness, 3))
    # core (loads, gauges, profile, flange) at L / n_axial, ends 3x coarser
    core = np.array(extra_z if len(extra_z) else [0.0], float)
    z_lo, z_hi = core.min() - s.core_margin, core.max() + s.core_margin
    if z_lo > geom.z_min:
        zb.append(z_lo)
    if z_hi < geom.z_max:
        zb.append(z_hi)
    h_core = L / s.n_axial

    def h_z(zm):
        return h_core if z_lo <= zm <= z_hi else 3.0 * h_core

    z = _subdivide(zb, h_z)
    nr, npsi, nz = len(r) - 1, len(psi) - 1, len(z) - 1
    rc = 0.5 * (r[1:] + r[:-1])[:, None, None]
    pc = 0.5 * (psi[1:] + psi[:-1])[None, :, None]
    zc = 0.5 * (z[1:] + z[:-1])[None, None, :]
    active = np.broadcast_to(rc < geom.outer_radius, (nr, npsi, nz)).copy()
    if geom.flange:
        t2 = 0.5 * geom.flange_thickness
        in_fl = np.abs(zc - geom.flange_z) < t2
        active |= (rc < geom.flange_disc_radius) & in_fl
        in_lug = np.zeros_like(pc, dtype=bool)
        for a in geom.bolt_azimuths:
            in_lug |= _angle_dist(pc, a) < geom.lug_half_angle
        active |= (rc < geom.lug_radius) & in_fl & in_lug
    cell = -np.ones((nr, npsi, nz), dtype=np.int64)
    cell[active] = np.arange(active.sum())
    return _Grid(r, psi, z, cell, s.n_radial)


def _cyl2cart(r, psi, z):
    return np.array([r * np.cos(psi), r * np.sin(psi), z])


def _build_mesh(grid: _Grid, order: int):
    """Hexahedral mesh; reference axes (0, 1, 2) <-> (r, psi, z)."""
    nr, npsi, nz = grid.cell.shape
    ir, ip, iz = np.nonzero(grid.cell >= 0)
    order_idx = grid.cell[ir, ip, iz]
    srt = np.argsort(order_idx)
    ir, ip, iz = ir[srt], ip[srt], iz[srt]
    # corner k of the element sits at reference point ElementHex1.doflocs[k];
    # reference axes (0, 1, 2) = local (r, psi, z), Jacobian determinant r > 0
    ref = np.rint(ElementHex1.doflocs.T).astype(int)  # (3, 8)
    # vertex lattice (r, psi mod n, z)
    vr = ir[None, :] + ref[0][:, None]
    vp = (ip[None, :] + ref[1][:, None]) % npsi
    vz = iz[None, :] + ref[2][:, None]
    lin = (vr * npsi + vp) * (nz + 1) + vz
    used, t = np.unique(lin, return_inverse=True)
    t = t.reshape(8, -1).astype(np.int32)
    ur = used // (npsi * (nz + 1))
    up = (used // (nz + 1)) % npsi
    uz = used % (nz + 1)
    p = _cyl2cart(grid.r[ur], grid.psi[up], grid.z[uz])
    m1 = MeshHex1(p, t)
    box = np.array([grid.r[ir], grid.r[ir + 1], grid.psi[ip], grid.psi[ip + 1],
                    grid.z[iz], grid.z[iz + 1]])
    if order == 1:
        return m1, box
    dofs = Dofs(m1, ElementHex2())
    X = ElementHex2.doflocs.T  # (3, 27)
    R = box[0][None, :] + X[0][:, None] * (box[1] - box[0])[None, :]
    P = box[2][None, :] + X[1][:, None] * (box[3] - box[2])[None, :]
    Z = box[4][None, :] + X[2][:, None] * (box[5] - box[4])[None, :]
    doflocs = np.zeros((3, dofs.N))
    xyz = _cyl2cart(R, P, Z)  # (3, 27, nel)
    for j in range(27):
        doflocs[:, dofs.element_dofs[j]] = xyz[:, j]
    return MeshHex2(doflocs, t), box


# --------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------


def elasticity_matrix(sb, lam, mu, chunk=400):
    """Vectorised 3D isotropic stiffness on scalar basis ``sb``.

    Vector DOF numbering ``3 * s + i`` (s scalar DOF, i Cartesian component).
    K_e[a i, b j] = int lam d_i phi_a d_j phi_b + mu d_j phi_a d_i phi_b
    + mu delta_ij grad phi_a . grad phi_b  (same form as
    ``skfem.models.elasticity.linear_elasticity``, ~20x faster than ``asm``
    for 81 x 81 element matrices).
    """
    nb = sb.Nbfun
    G = np.stack([sb.basis[i][0].grad for i in range(nb)], axis=0)  # (nb,3,ne,nq)
    G = np.ascontiguousarray(G.transpose(2, 3, 0, 1))                # (ne,nq,nb,3)
    dx = sb.dx
    ed = sb.element_dofs                                              # (nb, ne)
    n = 3 * sb.N
    K = sp.csr_matrix((n, n))
    eye3 = np.eye(3)
    for e0 in range(0, G.shape[0], chunk):
        g = G[e0:e0 + chunk]
        ne = g.shape[0]
        A = g.reshape(ne, g.shape[1], 3 * nb)
        T1 = np.matmul((A * dx[e0:e0 + chunk, :, None]).transpose(0, 2, 1), A)
        T1 = T1.reshape(ne, nb, 3, nb, 3)
        T3 = np.einsum("eaibi->eab", T1)
        Ke = (lam * T1 + mu * T1.transpose(0, 1, 4, 3, 2)
              + mu * T3[:, :, None, :, None] * eye3[None, None, :, None, :])
        dof = (3 * ed[:, e0:e0 + chunk].T[:, :, None] + np.arange(3)).reshape(ne, 3 * nb)
        rows = np.broadcast_to(dof[:, :, None], (ne, 3 * nb, 3 * nb)).ravel()
        cols = np.broadcast_to(dof[:, None, :], (ne, 3 * nb, 3 * nb)).ravel()
        K = K + sp.csr_matrix((Ke.reshape(-1), (rows, cols)), shape=(n, n))
    return K


class RingModel:
    """Assembled and factorised FE model of the ring (see module docstring).

    DOF numbering: ``3 * s + i`` for scalar DOF ``s`` of ``scalar_basis`` and
    Cartesian component ``i``.

    Attributes
    ----------
    geometry, settings : RingGeometry, FESettings
    mesh : skfem.MeshHex2 or skfem.MeshHex1
    scalar_basis : skfem.Basis
        Scalar basis of the chosen element.
    K : scipy.sparse.csc_matrix
        Stiffness including the springs [N/m].
    K_spring : scipy.sparse.csr_matrix
        Spring (bolt or foundation) part of ``K`` [N/m].
    timings : dict
        Wall-clock seconds for mesh, assemble, factorize.
    """

    def __init__(self, geometry: RingGeometry, settings: FESettings,
                 extra_z=(), extra_psi=(), fine_psi=()):
        t0 = time.perf_counter()
        self.geometry, self.settings = geometry, settings
        g = geometry
        order = 1 if settings.element == "hex1" else 2
        self.grid = _build_grid(g, settings, extra_z, extra_psi, fine_psi)
        self.mesh, self._box = _build_mesh(self.grid, order)
        e_s = {"hex1": ElementHex1, "hex2": ElementHex2,
               "hexs2": ElementHexS2}[settings.element]()
        self._e_scalar = e_s
        # 2 (hex1) or 3 (quadratic) Gauss points per direction: exact for the
        # stiffness of affine cells; skfem's default (7^3 points) is ~10x slower
        q = 2 if settings.element == "hex1" else 4
        self.scalar_basis = Basis(self.mesh, e_s, intorder=q)
        self.doflocs = self.scalar_basis.doflocs      # (3, n_scalar) [m]
        t1 = time.perf_counter()
        lam, mu = lame_parameters(g.youngs_modulus, g.poisson_ratio)
        K = elasticity_matrix(self.scalar_basis, lam, mu)
        self.K_spring = self._assemble_springs()
        self.K = (K + self.K_spring).tocsc()
        t2 = time.perf_counter()
        self._lu = spla.splu(self.K, permc_spec="MMD_AT_PLUS_A",
                             diag_pivot_thresh=0.0,
                             options=dict(SymmetricMode=True))
        t3 = time.perf_counter()
        self.timings = {"mesh": t1 - t0, "assemble": t2 - t1, "factorize": t3 - t2}

    # -- sizes ------------------------------------------------------------
    @property
    def n_dofs(self) -> int:
        """Number of degrees of freedom."""
        return 3 * self.scalar_basis.N

    @property
    def n_cells(self) -> int:
        """Number of cells."""
        return self.mesh.t.shape[1]

    @property
    def lu_nnz(self) -> int:
        """Non-zeros of the LU factors."""
        return self._lu.L.nnz + self._lu.U.nnz

    def solve(self, F):
        """Displacements [m] for load vectors ``F`` (n_dofs,) or (n_dofs, k) [N]."""
        if F.ndim == 1 or F.shape[1] <= 8:
            F = F.toarray() if sp.issparse(F) else np.asarray(F, float)
            return self._lu.solve(F)
        # SuperLU's multi-RHS solve is fastest in narrow blocks (measured: 8
        # columns ~1.7x faster than one 144-column block)
        F = sp.csc_matrix(F) if sp.issparse(F) else np.asarray(F, float)
        out = np.empty(F.shape)
        for k in range(0, F.shape[1], 8):
            blk = F[:, k:k + 8]
            blk = blk.toarray() if sp.issparse(blk) else np.ascontiguousarray(blk)
            out[:, k:k + 8] = self._lu.solve(blk)
        return out

    # -- springs ------------------------------------------------------------
    def _facets_where(self, pred):
        m = self.mesh
        bf = m.boundary_facets()
        xv = m.p[:, m.facets[:, bf]]            # (3, 4, n) facet vertices
        mid = xv.mean(axis=1)
        r = np.hypot(xv[0], xv[1]).mean(axis=0)  # mean vertex radius (exact on cylinders)
        psi = np.arctan2(mid[1], mid[0]) % (2 * np.pi)
        return bf[pred(r, psi, mid[2])]

    def _facet_mass(self, facets, weight=None):
        """Scalar matrices int w(x) phi_a phi_b dA on ``facets``."""
        fb = FacetBasis(self.mesh, self._e_scalar, facets=facets, intorder=5)

        @BilinearForm
        def mass(u, v, w):
            return u * v * (1.0 if weight is None else weight(w.x))

        return asm(mass, fb), float(np.sum(fb.dx))

    def _assemble_springs(self):
        g = self.geometry
        n = self.n_dofs
        Ks = sp.csr_matrix((n, n))

        def block(M, i, j):
            M = M.tocoo()
            return sp.csr_matrix((M.data, (3 * M.row + i, 3 * M.col + j)), shape=(n, n))

        if g.foundation_stiffness > 0:
            fac = self._facets_where(lambda r, p, z: np.abs(r / g.outer_radius - 1) < 1e-6)
            kr = g.foundation_stiffness
            kt = kr * g.foundation_shear_ratio

            def er(x, i):
                return x[i] / np.sqrt(x[0] ** 2 + x[1] ** 2)

            # k_r e_r e_r^T + k_t (e_t e_t^T + e_z e_z^T); e_t e_t^T = I_2 - e_r e_r^T
            for i in range(2):
                for j in range(2):
                    M, _ = self._facet_mass(
                        fac, lambda x, i=i, j=j: (kr - kt) * er(x, i) * er(x, j)
                        + (kt if i == j else 0.0))
                    Ks = Ks + block(M, i, j)
            M, _ = self._facet_mass(fac)
            Ks = Ks + block(kt * M, 2, 2)
        self.bolt_facets = []
        if g.flange:
            t2 = 0.5 * g.flange_thickness
            faces = [g.flange_z - t2] if g.bolt_faces == "inboard" else \
                [g.flange_z - t2, g.flange_z + t2]
            dw = g.washer_radius / g.bolt_radius
            for a in g.bolt_azimuths:
                fac = self._facets_where(
                    lambda r, p, z: (np.min([np.abs(z - f) for f in faces], axis=0) < 1e-9)
                    & (np.abs(r - g.bolt_radius) < g.washer_radius)
                    & (_angle_dist(p, a) < dw))
                if fac.size == 0:
                    raise RuntimeError("no facets under the bolt washer patch")
                M, area = self._facet_mass(fac)
                e_r = np.array([np.cos(a), np.sin(a), 0.0])
                e_t = np.array([-np.sin(a), np.cos(a), 0.0])
                e_z = np.array([0.0, 0.0, 1.0])
                kk = (g.bolt_k_radial * np.outer(e_r, e_r) + g.bolt_k_tangential
                      * np.outer(e_t, e_t) + g.bolt_k_axial * np.outer(e_z, e_z)) / area
                for i in range(3):
                    for j in range(3):
                        if kk[i, j] != 0.0:
                            Ks = Ks + block(kk[i, j] * M, i, j)
                self.bolt_facets.append(fac)
        return Ks.tocsr()

    def spring_reaction(self, U):
        """Force and moment about the origin that the springs exert on the ring.

        Parameters
        ----------
        U : ndarray (n_dofs,)
            Displacement [m].

        Returns
        -------
        force, moment : ndarray (3,)
            [N], [N m] (Cartesian).
        """
        return self.resultant(-(self.K_spring @ np.asarray(U).ravel()))

    def resultant(self, F):
        """Force and moment about the origin of a nodal force vector [N], [N m]."""
        F = np.asarray(F.toarray() if sp.issparse(F) else F).reshape(-1, 3)
        return F.sum(axis=0), np.cross(self.doflocs.T, F).sum(axis=0)

    # -- point evaluation -----------------------------------------------------
    def _locate(self, r, psi, z):
        """Cell index and reference coordinates of points (r, psi, z)."""
        gr = self.grid
        psi = np.asarray(psi, float) % (2 * np.pi)
        r, z = np.broadcast_arrays(np.asarray(r, float), np.asarray(z, float))
        r, psi, z = np.broadcast_arrays(r, psi, z)
        i = np.clip(np.searchsorted(gr.r, r, side="right") - 1, 0, len(gr.r) - 2)
        j = np.clip(np.searchsorted(gr.psi, psi, side="right") - 1, 0, len(gr.psi) - 2)
        k = np.clip(np.searchsorted(gr.z, z, side="right") - 1, 0, len(gr.z) - 2)
        c = gr.cell[i, j, k]
        # points on the top face of a body cell at r = outer radius etc.
        bad = c < 0
        if np.any(bad):
            i2 = np.where(bad, np.maximum(i - 1, 0), i)
            c = np.where(bad, gr.cell[i2, j, k], c)
            i = i2
        if np.any(c < 0):
            raise ValueError("point outside the ring material")
        X = np.array([(r - gr.r[i]) / (gr.r[i + 1] - gr.r[i]),
                      (psi - gr.psi[j]) / (gr.psi[j + 1] - gr.psi[j]),
                      (z - gr.z[k]) / (gr.z[k + 1] - gr.z[k])])
        return c.ravel(), X.reshape(3, -1)

    def interpolation_matrix(self, r, psi, z, weights=None, groups=None, n_groups=None):
        """Sparse scalar interpolation (or weighted sums of it).

        Returns ``A`` (n_groups, n_scalar_dofs) with
        ``A[g] = sum_{q in group g} w_q phi(x_q)``; without groups one row per
        point and unit weights.
        """
        c, X = self._locate(r, psi, z)
        npt = c.size
        w = np.ones(npt) if weights is None else np.asarray(weights, float).ravel()
        grp = np.arange(npt) if groups is None else np.asarray(groups).ravel()
        ng = npt if n_groups is None else n_groups
        ed = self.scalar_basis.element_dofs  # (nbfun, nel)
        rows, cols, vals = [], [], []
        for i in range(ed.shape[0]):
            phi = self._e_scalar.lbasis(X, i)[0]
            rows.append(grp)
            cols.append(ed[i, c])
            vals.append(w * phi)
        A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                  np.concatenate(cols))),
                          shape=(ng, self.scalar_basis.N))
        A.sum_duplicates()
        return A

    def vectorize(self, A, direction):
        """Vector functional(s) from scalar rows ``A`` and per-row directions.

        Parameters
        ----------
        A : sparse (k, n_scalar)
        direction : ndarray (k, 3)
            Cartesian direction of each row.

        Returns
        -------
        scipy.sparse.csr_matrix (k, n_dofs)
        """
        A = sp.coo_matrix(A)
        d = np.asarray(direction, float)
        rows = np.repeat(A.row, 3)
        cols = (3 * A.col[:, None] + np.arange(3)).ravel()
        vals = (A.data[:, None] * d[A.row]).ravel()
        return sp.csr_matrix((vals, (rows, cols)), shape=(A.shape[0], self.n_dofs))

    # -- loads and functionals ----------------------------------------------------
    def patch_matrix(self, raceway: Raceway, psi):
        """Hertz-pressure weighted scalar patch rows, one per azimuth.

        The ellipsoidal (Hertz) pressure p ~ sqrt(1 - (s/a)^2 - (t/b)^2) over
        the contact ellipse is moved along the line of action to the bore and
        projected onto it: angular semi-axis a / r_c (r_c = contact radius),
        axial semi-axis b / cos(alpha).  Integration: Gauss-Jacobi in
        1 - rho^2 (weight sqrt) x trapezoid in the polar angle, weights
        normalised to sum 1, so every row integrates to exactly 1 (partition
        of unity of the shape functions).

        Returns
        -------
        sparse (len(psi), n_scalar)
        """
        psi = np.atleast_1d(np.asarray(psi, float))
        nrho, nphi = self.settings.patch_points
        x, wj = roots_jacobi(nrho, 0.0, 0.5)     # weight (1+x)^0.5 on [-1, 1]
        tt = 0.5 * (1.0 + x)                     # t = 1 - rho^2 in [0, 1]
        rho = np.sqrt(1.0 - tt)
        phi = 2 * np.pi * (np.arange(nphi) + 0.5) / nphi
        W = (wj[:, None] * np.ones(nphi)[None, :]).ravel()
        W = W / W.sum()
        s = (rho[:, None] * np.cos(phi)[None, :]).ravel()
        t = (rho[:, None] * np.sin(phi)[None, :]).ravel()
        rb, zb = raceway.bore_point(self.geometry.bore_radius)
        rc = raceway.contact_point[0]
        d_psi = raceway.a / rc
        d_z = raceway.b / abs(np.cos(raceway.contact_angle))
        P = psi[:, None] + d_psi * s[None, :]
        Z = zb + d_z * t[None, :] + 0 * P
        grp = np.repeat(np.arange(psi.size), s.size)
        return self.interpolation_matrix(np.full(P.size, rb), P.ravel(), Z.ravel(),
                                         weights=np.tile(W, psi.size), groups=grp,
                                         n_groups=psi.size)

    def load_vectors(self, raceway: Raceway, psi, direction=None):
        """Consistent nodal load vectors of unit patch loads.

        Parameters
        ----------
        raceway : Raceway
        psi : array_like (k,)
            Load azimuths [rad].
        direction : None, "r" or "z"
            None: 1 N along the row's contact normal; "r" / "z": 1 N radial /
            axial (used as the patch-averaging functionals).

        Returns
        -------
        scipy.sparse.csr_matrix (k, n_dofs)  [N]
        """
        psi = np.atleast_1d(np.asarray(psi, float))
        A = self.patch_matrix(raceway, psi)
        nr, nz = raceway.normal
        if direction == "r":
            nr, nz = 1.0, 0.0
        elif direction == "z":
            nr, nz = 0.0, 1.0
        d = np.stack([nr * np.cos(psi), nr * np.sin(psi), nz + 0 * psi], axis=1)
        return self.vectorize(A, d)

    def radial_probe(self, radius, psi, z):
        """Functionals giving the radial displacement at (radius, psi, z)."""
        psi = np.atleast_1d(np.asarray(psi, float))
        A = self.interpolation_matrix(np.full(psi.size, radius), psi, np.full(psi.size, z))
        d = np.stack([np.cos(psi), np.sin(psi), 0 * psi], axis=1)
        return self.vectorize(A, d)

    def hoop_strain_functional(self, psi, z, length):
        """Functional of the mean hoop strain on the outer surface.

        Over a gauge of arc length ``length`` centred at (R_out, psi, z):
        eps = [u_t(psi2) - u_t(psi1) + int u_r dpsi] / (psi2 - psi1) / 1,
        i.e. the exact linear change of arc length over the arc length
        (tends to (u_r + du_t/dpsi)/R as length -> 0).

        Returns
        -------
        scipy.sparse.csr_matrix (1, n_dofs)  [1/m]
        """
        R = self.geometry.outer_radius
        h = 0.5 * max(length, 1e-7) / R          # half arc angle [rad]
        xg, wg = np.polynomial.legendre.leggauss(8)
        pg = psi + h * xg
        A = self.interpolation_matrix(np.full(8, R), pg, np.full(8, z))
        # mean radial displacement over the arc: sum 0.5 w_g u_r(psi_g)
        d_r = np.stack([np.cos(pg), np.sin(pg), 0 * pg], axis=1) * (0.5 * wg / R)[:, None]
        pe = np.array([psi - h, psi + h])
        Ae = self.interpolation_matrix(np.full(2, R), pe, np.full(2, z))
        d_t = (np.stack([-np.sin(pe), np.cos(pe), 0 * pe], axis=1)
               * (np.array([-1.0, 1.0]) / (2 * h * R))[:, None])
        f = self.vectorize(sp.vstack([A, Ae]), np.vstack([d_r, d_t]))
        return sp.csr_matrix(f.sum(axis=0))


def build_ring_model(geometry: RingGeometry, settings: FESettings,
                     raceways=(), gauges=None) -> RingModel:
    """Mesh, assemble and factorise (mesh lines at loads, profile and gauges).

    Parameters
    ----------
    geometry : RingGeometry
    settings : FESettings
    raceways : sequence of Raceway
        Their bore patch centres become axial mesh lines.
    gauges : ndarray (n, 2), optional
        Their axial positions become mesh lines.

    Returns
    -------
    RingModel
    """
    zs = [settings.profile_z] + [rw.bore_point(geometry.bore_radius)[1] for rw in raceways]
    fine = ()
    if gauges is not None:
        gauges = np.atleast_2d(np.asarray(gauges, float))
        zs += list(gauges[:, 1])
        fine = np.unique(np.round(gauges[:, 0] % (2 * np.pi), 10))
    zs = [z for z in zs if geometry.z_min < z < geometry.z_max]
    return RingModel(geometry, settings, extra_z=zs, fine_psi=fine)


def _grid(step):
    n = int(round(2 * np.pi / step))
    return np.arange(n) * (2 * np.pi / n)


def run_fe_study(geometry: RingGeometry, raceways, gauges, settings: FESettings,
                 progress: Optional[Progress] = None, model: Optional[RingModel] = None
                 ) -> FEStudy:
    """Run the outer-ring compliance study (the paper's FE study, §4.1.1).

    Parameters
    ----------
    geometry : RingGeometry
    raceways : sequence of Raceway
        Rows to load and observe (e.g. :func:`hbu3_raceways`).
    gauges : ndarray (n_gauges, 2)
        (azimuth [rad], z [m]) on the outer cylinder (:func:`default_gauges`).
    settings : FESettings
    progress : callable, optional
        ``progress(done, total, stage)``.
    model : RingModel, optional
        Reuse an assembled model (must match geometry/settings).

    Returns
    -------
    FEStudy
    """
    raceways = tuple(raceways)
    gauges = np.atleast_2d(np.asarray(gauges, float))
    total = 5

    def tick(k, stage):
        if progress is not None:
            progress(k, total, stage)

    tick(0, "assemble")
    if model is None:
        model = build_ring_model(geometry, settings, raceways, gauges)
    tick(1, "factorize")
    s = settings
    nrow = len(raceways)
    psi_R = _grid(s.race_step)
    psi_L = _grid(s.load_step)
    psi_P = _grid(s.profile_step)
    psi_S = _grid(s.strain_step)
    NR = psi_R.size
    stride = int(round(s.load_step / s.race_step))
    # functionals
    loads = [model.load_vectors(rw, psi_R) for rw in raceways]
    win = [rw if s.response_window is None else
           replace(rw, a=s.response_window[0], b=s.response_window[1]) for rw in raceways]
    resp_r = [model.load_vectors(w, psi_R, "r") for w in win]
    resp_z = [model.load_vectors(w, psi_R, "z") for w in win]
    R_prof = geometry.bore_radius if s.profile_radius is None else s.profile_radius
    probe = model.radial_probe(R_prof, psi_P, s.profile_z)
    G = sp.vstack([model.hoop_strain_functional(p, z, s.gauge_length)
                   for p, z in gauges]).tocsr()
    t0 = time.perf_counter()
    tick(2, "solve")
    u_race_rz = strain_rz = None
    if s.direction_resolved:
        # unit radial and axial patch loads; the normal load is n_r F_r + n_z F_z
        load_r = [model.load_vectors(rw, psi_R, "r") for rw in raceways]
        load_z = [model.load_vectors(rw, psi_R, "z") for rw in raceways]
        F = sp.vstack(load_r + load_z).T.tocsc()
        Urz = model.solve(F).reshape(-1, 2, nrow, NR)         # (n_dofs, d, r, j)
        normals = np.array([rw.normal for rw in raceways])    # (nrow, 2)
        U = (Urz[:, 0] * normals[None, :, 0, None]
             + Urz[:, 1] * normals[None, :, 1, None]).reshape(-1, nrow * NR)
    else:
        F = sp.vstack(loads).T.tocsc()
        U = model.solve(F)                    # (n_dofs, nrow * NR)
    W = model.solve(G.T.tocsc())              # adjoint, (n_dofs, n_gauges)
    t1 = time.perf_counter()
    tick(3, "post")
    u_race = np.empty((nrow, NR, nrow, NR, 2))
    for s_ in range(nrow):
        ur = (resp_r[s_] @ U).T.reshape(nrow, NR, NR)
        uz = (resp_z[s_] @ U).T.reshape(nrow, NR, NR)
        u_race[:, :, s_, :, 0] = ur
        u_race[:, :, s_, :, 1] = uz
    if s.direction_resolved:
        u_race_rz = np.empty((nrow, NR, 2, nrow, NR, 2))
        Uf = Urz.reshape(Urz.shape[0], -1)                   # columns (d, r, j)
        for s_ in range(nrow):
            for e_, resp in enumerate((resp_r[s_], resp_z[s_])):
                v = (resp @ Uf).reshape(NR, 2, nrow, NR)      # (k, d, r, j)
                u_race_rz[:, :, :, s_, :, e_] = np.transpose(v, (2, 3, 1, 0))
    # direction-resolved gauge strain: cheap through the adjoint W, so always computed
    strain_rz = np.empty((nrow, psi_S.size, 2, gauges.shape[0]))
    for r_, rw in enumerate(raceways):
        for d_, dname in enumerate(("r", "z")):
            strain_rz[r_, :, d_] = model.load_vectors(rw, psi_S, dname) @ W
    u_prof = (probe @ U).T.reshape(nrow, NR, psi_P.size)
    u_ref = u_prof[:, ::stride, :]
    strain = np.empty((nrow, psi_S.size, gauges.shape[0]))
    for r_, rw in enumerate(raceways):
        FS = model.load_vectors(rw, psi_S)
        strain[r_] = FS @ W
    t2 = time.perf_counter()
    tick(5, "done")
    timings = dict(model.timings)
    timings.update(solve=t1 - t0, post=t2 - t1)
    timings["total"] = sum(timings.values())   # model build counted even if reused
    return FEStudy(
        load_azimuth=psi_L, profile_azimuth=psi_P, profile_radius=float(R_prof),
        profile_z=float(s.profile_z), u_ref=u_ref, race_azimuth=psi_R, u_race=u_race,
        race_normal=np.array([rw.normal for rw in raceways]),
        race_point=np.array([rw.bore_point(geometry.bore_radius) for rw in raceways]),
        strain_azimuth=psi_S, strain=strain, gauges=gauges, n_dofs=model.n_dofs,
        n_cells=model.n_cells, timings=timings, u_race_rz=u_race_rz, strain_rz=strain_rz)


def modal_compliance(study: FEStudy, m_max: int) -> np.ndarray:
    r"""Fourier content of the reference profile per load azimuth.

    theta_m(Psi) = (1/pi) int u_ref(psi; Psi) phi_m(psi) dpsi per unit load
    (the well-posed form of Eq. (18); trapezoid on the uniform profile grid,
    i.e. the discrete Fourier projection), m = 0 uses 1/(2 pi).

    Parameters
    ----------
    study : FEStudy
    m_max : int

    Returns
    -------
    ndarray (n_rows, N_L, 2, m_max + 1)
        [..., 0, m] cosine and [..., 1, m] sine coefficient [m/N].
    """
    psi = study.profile_azimuth
    m = np.arange(m_max + 1)
    dpsi = 2 * np.pi / psi.size
    c = np.cos(np.outer(psi, m)) * dpsi / np.pi
    sn = np.sin(np.outer(psi, m)) * dpsi / np.pi
    c[:, 0] *= 0.5
    return np.stack([study.u_ref @ c, study.u_ref @ sn], axis=-2)


def interpolate_race(study: FEStudy, load_row: int, load_psi, resp_row: int, resp_psi):
    """Raceway compliance at arbitrary load / response azimuths.

    Periodic cubic interpolation of ``u_race`` in the coordinates
    (load azimuth, offset = response - load azimuth), in which the sharp
    local peak at zero offset lies on the grid.

    Parameters
    ----------
    study : FEStudy
    load_row, resp_row : int
    load_psi, resp_psi : array_like (broadcastable)
        Azimuths [rad].

    Returns
    -------
    ndarray (..., 2)
        (radial, axial) displacement [m/N].
    """
    from scipy.interpolate import RegularGridInterpolator

    psi = study.race_azimuth
    n = psi.size
    h = psi[1] - psi[0]
    j = np.arange(n)
    D = study.u_race[load_row, j[:, None], resp_row, (j[:, None] + j[None, :]) % n]
    pad = 3
    ii = np.arange(-pad, n + pad)
    Dp = D[ii[:, None] % n, ii[None, :] % n]
    ax = ii * h
    scale = np.abs(Dp).max() or 1.0   # the cubic solver mis-handles ~1e-9 data
    f = RegularGridInterpolator((ax, ax), Dp / scale, method="cubic")
    lp, rp = np.broadcast_arrays(np.asarray(load_psi, float), np.asarray(resp_psi, float))
    lp = lp % (2 * np.pi)
    off = (rp - lp) % (2 * np.pi)
    return scale * f(np.stack([lp.ravel(), off.ravel()], axis=1)).reshape(lp.shape + (2,))


def ring_theory_compliance(geometry: RingGeometry, n_max: int,
                           shear: bool = False) -> np.ndarray:
    r"""Closed-form modal compliance of a thin ring on a radial foundation.

    c_n = 1 / (EI (n^2 - 1)^2 / R^4 + k_r), n >= 1, and
    c_0 = 1 / (EA / R^2 + k_r) (notes, "Ring theory"), with R the centroidal
    radius, EI = E L h^3 / 12 (plane stress; the check ring is short,
    L^2 / (R h) << 1), k_r = k_f L R_out / R per unit centroidal length.
    With ``shear`` the Timoshenko transverse-shear compliance
    n^2 (n^2-1)^-2 R^2 / (kappa G A) (kappa = 5/6) is added to the bending one.

    Returns
    -------
    ndarray (n_max + 1,)
        u_n / q_n [m^2/N]: radial displacement amplitude per line-load
        amplitude (q = q_n cos n psi [N/m]).
    """
    g = geometry
    h = g.outer_radius - g.bore_radius
    L = g.length
    R = 0.5 * (g.outer_radius + g.bore_radius)
    E = g.youngs_modulus
    G = E / (2 * (1 + g.poisson_ratio))
    A = h * L
    EI = E * L * h**3 / 12
    kr = g.foundation_stiffness * L * g.outer_radius / R
    n = np.arange(n_max + 1, dtype=float)
    out = np.empty(n_max + 1)
    out[0] = 1.0 / (E * A / R**2 + kr)
    nn = n[1:]
    bend = (nn**2 - 1) ** 2 / R**4 * EI
    if shear:
        with np.errstate(divide="ignore"):
            cb = np.where(bend > 0, 1.0 / np.where(bend > 0, bend, 1), np.inf)
            cs = nn**2 * R**2 / (5.0 / 6.0 * G * A) / np.maximum((nn**2 - 1) ** 2, 1e-300)
            kb = np.where(bend > 0, 1.0 / (cb + cs), 0.0)
        out[1:] = 1.0 / (kb + kr)
    else:
        out[1:] = 1.0 / (bend + kr)
    return out
