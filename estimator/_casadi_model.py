r"""The flexible bearing model and the strain observation model in CasADi (symbolic, for the MHE).

Same equations as the compiled model of :mod:`._fast_h` (and :class:`flexbearing.model._measurement.
StrainMeasurement`), written as CasADi expressions. For ball :math:`n` at azimuth :math:`\psi_n` (eqs. 1–4,
the inner ring's 5-DOF displacement :math:`\delta_D = (\delta_x, \delta_y, \delta_z, \gamma_x, \gamma_y)`):

.. math::

    d_{r,n} = R_{i,n} - R_{o,n} + J_{r,n}\delta_D - \varphi(\psi_n)^T c, \qquad
    d_{z,n} = Z_{i,n} - Z_{o,n} + J_{z,n}\delta_D,\qquad s_n = \sqrt{d_{r,n}^2 + d_{z,n}^2},

    Q_n = K_n \max(s_n - A_n, 0)^{3/2}\ \text{(eq. 9)},\qquad (f_{r,n}, f_{z,n}) = Q_n (d_{r,n}, d_{z,n}) / s_n,

with the ring's modal coordinates :math:`c` (the static deformation shapes' amplitudes; radial deformation
:math:`u_r(\psi) = \varphi(\psi)^T c`) implicit in the compatibility of eqs. 13–19,

.. math::

    G(\delta_D, c) = c - \sum_n \Theta(\psi_n)\,(w_r f_{r,n} + w_z f_{z,n}) = 0,

the bearing loads of eq. 12, :math:`F = \sum_n J_{r,n}^T f_{r,n} + J_{z,n}^T f_{z,n}`, and the gauge strains
(direction-resolved strain influence of the FE study) :math:`\varepsilon_g = \sum_n G_{r,g}(\psi_n) f_{r,n} +
G_{z,g}(\psi_n) f_{z,n}`.

Everything that depends only on the ball positions (cos ψ_n, sin ψ_n, φ(ψ_n), Θ(ψ_n), G_r(ψ_n), G_z(ψ_n))
is a *parameter* vector ``geom`` per sample (:meth:`CasadiBearingModel.geometry`, from the compiled
model's tables), so the symbolic graph is small and the same for every cage angle.

Exact formulations (no iteration count inside the graph):

* :attr:`CasadiBearingModel.residual` ``(u, F_t, geom) -> (R, F, eps)``: the residual of the coupled
  inverse :math:`R(u) = (F(u) - F_t,\ k_G\,G(u))` over :math:`u = (\delta_D, c)` (the ring rows scaled by
  :math:`k_G` [N/m] so both blocks are forces), with the loads and strains at ``u``.
* :attr:`CasadiBearingModel.inverse` ``(F_t, geom, u0) -> (u, eps)``: :math:`u` with :math:`R(u) = 0`
  (``casadi.rootfinder``, Newton, from ``u0``): the displacement and ring deformation that carry the loads
  :math:`F_t`, and the gauge strains there. Its derivatives follow from the implicit-function theorem
  (:math:`\partial u/\partial F_t = (\partial R/\partial u)^{-1}`), which CasADi applies itself: this is the
  measurement function of the MHE with the loads as states.

The contact law is not smoothed by default (``smooth=0``): the Gauss–Newton Hessian of the MHE needs only
first derivatives, and :math:`dQ/ds = \tfrac32 K \max(s-A,0)^{1/2}` is continuous (zero at contact loss).
An exact Lagrangian Hessian would need :math:`\max(s-A,0)^{-1/2}` (infinite at contact onset); for that case
``smooth = ε > 0`` [m] replaces :math:`\max(x, 0)` by :math:`\tfrac12(x + \sqrt{x^2+ε^2})`, which moves a ball
load by at most :math:`K (ε/2)^{3/2}` at contact onset (:meth:`CasadiBearingModel.smoothing_bound`).
"""

from __future__ import annotations


import casadi as ca
import numpy as np

from ._fast_h import FastStrainMeasurement, _geometry, _geometry_arrays

__all__ = ["CasadiBearingModel"]

#: Scale of the ring-compatibility rows of the inverse residual [N/m] (a ring stiffness order of magnitude):
#: makes the Newton tolerance one force tolerance for both blocks.
K_RING = 1e9


class CasadiBearingModel:
    """The compiled model's equations as CasADi functions (see the module docstring).

    ``fast``: the :class:`FastStrainMeasurement` whose constants and tables are used (single shared
    radial channel, direction-resolved strain). ``smooth`` [m]: contact-law smoothing ε (0: exact).
    ``tol`` [N]: Newton tolerance of :attr:`inverse` on the force residual.
    """

    def __init__(self, fast: FastStrainMeasurement, smooth: float = 0.0, tol: float = 1e-6, max_iter: int = 20):
        if not fast.rz:
            raise ValueError("CasadiBearingModel needs a direction-resolved strain model (G_rz)")
        if not smooth >= 0:
            raise ValueError(f"smooth must be >= 0 [m], got {smooth}")
        self.fast = fast
        self.smooth = float(smooth)
        consts = fast._consts
        self.N = N = consts.shape[1]
        self.n_sh = n_sh = fast.n_coords
        self.n_g = n_g = fast.n_gauges
        self.n_u = 5 + n_sh
        #: Length of one sample's geometry parameter vector: cos ψ, sin ψ (N each), φ, Θ (N·n_sh each),
        #: G_r, G_z (N·n_g each); column-major blocks.
        self.n_geom = N * (2 + 2 * n_sh + 2 * n_g)
        psi0, Ri, zi, Ro, zo, A, Kn, wr, wz = (np.asarray(consts[i], float) for i in range(9))
        self._A, self._Kn = A, Kn

        Sym = ca.SX
        u = Sym.sym("u", self.n_u)
        Ft = Sym.sym("F_t", 5)
        geom = Sym.sym("geom", self.n_geom)
        cs, sn, Phi, T, Gr, Gz = self._split(geom)
        d = u[:5]
        c = u[5:]
        dx, dy, dz, gx, gy = d[0], d[1], d[2], d[3], d[4]
        # eqs. 1–4 with J_n δ_D (term order as _fast_h._displacement_terms)
        dr0 = ca.DM(Ri - Ro) + cs * dx + sn * dy - ca.DM(zi) * sn * gx + ca.DM(zi) * cs * gy
        dzz = ca.DM(zi - zo) + dz + ca.DM(Ri) * sn * gx - ca.DM(Ri) * cs * gy
        d_r = dr0 - ca.mtimes(Phi, c) if n_sh else dr0
        s = ca.sqrt(d_r ** 2 + dzz ** 2)
        x = s - ca.DM(A)
        if self.smooth > 0:
            pos = 0.5 * (x + ca.sqrt(x ** 2 + self.smooth ** 2))
        else:
            pos = ca.fmax(x, 0)
        Q = ca.DM(Kn) * pos ** 1.5  # eq. 9 (pow: its derivative 1.5 pos^0.5 is finite at pos = 0)
        fr = Q * d_r / s
        fz = Q * dzz / s
        F = ca.vertcat(ca.dot(cs, fr), ca.dot(sn, fr), ca.sum1(fz),
                       ca.dot(-ca.DM(zi) * sn, fr) + ca.dot(ca.DM(Ri) * sn, fz),
                       ca.dot(ca.DM(zi) * cs, fr) + ca.dot(-ca.DM(Ri) * cs, fz))  # eq. 12
        eps = ca.mtimes(Gr.T, fr) + ca.mtimes(Gz.T, fz)
        if n_sh:
            G = c - ca.mtimes(T.T, ca.DM(wr) * fr + ca.DM(wz) * fz)  # eqs. 13–19
        else:
            G = Sym(0, 1)
        R = ca.vertcat(F - Ft, K_RING * G)
        #: ``(u, F_t, geom) -> (R, F, eps, Q)``: inverse residual, loads [N, N m], strains [m/m], ball loads [N].
        self.residual = ca.Function("bearing_residual", [u, Ft, geom], [R, F, eps, Q],
                                    ["u", "F_t", "geom"], ["R", "F", "eps", "Q"])
        #: ``(delta, c, geom) -> (G, F, eps)``: the forward model at given modal coordinates.
        dd = Sym.sym("delta", 5)
        cc = Sym.sym("c", n_sh)
        R2, F2, e2, _ = self.residual(ca.vertcat(dd, cc), Sym.zeros(5), geom)
        self.forward = ca.Function("bearing_forward", [dd, cc, geom], [R2[5:] / K_RING, F2, e2],
                                   ["delta", "c", "geom"], ["G", "F", "eps"])
        # rootfinder on R(u; F_t, geom) = 0
        p = Sym.sym("p", 5 + self.n_geom)
        Rg = ca.Function("R", [u, p], [self.residual(u, p[:5], p[5:])[0]])
        self._rf = ca.rootfinder("bearing_inverse_rf", "fast_newton", Rg,
                                 {"abstol": float(tol), "abstolStep": 1e-16, "max_iter": int(max_iter),
                                  "error_on_fail": False})
        Fm = ca.MX.sym("F_t", 5)
        gm = ca.MX.sym("geom", self.n_geom)
        u0 = ca.MX.sym("u0", self.n_u)
        um = self._rf(u0, ca.vertcat(Fm, gm))
        em = self.residual(um, Fm, gm)[2]
        #: ``(F_t, geom, u0) -> (u, eps)``: the exact inverse (rootfinder) and the strains there.
        self.inverse = ca.Function("bearing_inverse", [Fm, gm, u0], [um, em], ["F_t", "geom", "u0"], ["u", "eps"])

    def _split(self, geom):
        N, n_sh, n_g = self.N, self.n_sh, self.n_g
        o = 0
        cs = geom[o:o + N]
        o += N
        sn = geom[o:o + N]
        o += N
        Phi = ca.reshape(geom[o:o + N * n_sh], N, n_sh)
        o += N * n_sh
        T = ca.reshape(geom[o:o + N * n_sh], N, n_sh)
        o += N * n_sh
        Gr = ca.reshape(geom[o:o + N * n_g], N, n_g)
        o += N * n_g
        Gz = ca.reshape(geom[o:o + N * n_g], N, n_g)
        return cs, sn, Phi, T, Gr, Gz

    def geometry(self, cage) -> np.ndarray:
        """Geometry parameter vectors (n, n_geom) for per-row cage angles ``cage`` (n, n_rows) [rad] (or
        (n_rows,)), from the compiled model's tables (Θ and the strain influence as it evaluates them)."""
        f = self.fast
        cage = np.atleast_2d(np.asarray(cage, float))
        if cage.shape[1] != f.n_rows:
            raise ValueError(f"cage: expected (n, {f.n_rows}), got {cage.shape}")
        consts, row, coef, M, m0, K, scoef, use_tab, tab, _ = f.model_arrays
        N, n_sh, n_g = self.N, self.n_sh, self.n_g
        n_col = scoef.shape[3]
        Phi, T, Cs, Sn, Gi, four, phi_tmp = _geometry_arrays(N, n_sh, n_col, K)
        out = np.empty((cage.shape[0], self.n_geom))
        # radial and axial influence columns (with the axial-derivative blocks: [G_r, ∂G_r, G_z, ∂G_z])
        zr = slice(0, n_g)
        zz = slice(2 * n_g, 3 * n_g) if n_col == 4 * n_g else slice(n_g, 2 * n_g)
        for k in range(cage.shape[0]):
            _geometry(np.ascontiguousarray(cage[k]), consts, row, M, m0, K, coef, use_tab, tab, scoef,
                      Phi, T, Cs, Sn, Gi, four, phi_tmp)
            out[k] = np.concatenate([Cs, Sn, Phi.ravel(order="F"), T.ravel(order="F"),
                                     Gi[:, zr].ravel(order="F"), Gi[:, zz].ravel(order="F")])
        return out

    def smoothing_bound(self) -> float:
        """Largest change of one ball load by the contact smoothing [N]: K_max (ε/2)^{3/2} (0 when exact)."""
        return float(np.max(self._Kn) * (0.5 * self.smooth) ** 1.5) if self.smooth > 0 else 0.0

    def u0(self, delta, c=None) -> np.ndarray:
        """A rootfinder start ``u0`` (n_u,) from a displacement ``delta`` (5,) and modal coordinates ``c``."""
        c = np.zeros(self.n_sh) if c is None else np.asarray(c, float)
        return np.concatenate([np.asarray(delta, float), c])

    def strain(self, delta, cage, n_iter: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Forward flexible model with CasADi: (eps (n_g,), F (5,)) at ``delta`` (5,), ``cage`` (n_rows,),
        the modal coordinates solved by Newton on G (for the tests; the MHE uses :attr:`inverse`)."""
        geom = self.geometry(np.asarray(cage, float)[None, :])[0]
        c = np.zeros(self.n_sh)
        if self.n_sh:
            jac = self.forward.factory("forward_jac", ["delta", "c", "geom"], ["G", "jac:G:c"])
            for _ in range(50 if n_iter is None else n_iter):
                G, Jc = jac(delta, c, geom)
                step = np.linalg.solve(np.asarray(Jc), np.asarray(G).ravel())
                c = c - step
                if n_iter is None and np.max(np.abs(step)) <= 1e-13 * max(np.max(np.abs(c)), 1e-12):
                    break
        _, F, eps = self.forward(delta, c, geom)
        return np.asarray(eps).ravel(), np.asarray(F).ravel()
