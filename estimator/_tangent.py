r"""Exact value and Jacobian of the strain-of-loads map h(F) at given loads (compiled, numba), for the MHE.

The MHE's states are the five bearing loads F; its measurement function is :math:`\varepsilon(u^*(F))`, the
gauge strains at the displacement and ring deformation :math:`u^* = (\delta_D, c)` that carry F (the coupled
flexible inverse, eqs. 9–19 with eq. 12; see :mod:`._casadi_model`). For a batch of samples this module
returns, at each sample's loads :math:`F_0`,

* :math:`u^*(F_0)` by Newton (:func:`._fast_h._inverse_solve`, warm-started),
* :math:`\varepsilon_0 = \varepsilon(u^*(F_0))` and the tangent
  :math:`E = \partial\varepsilon/\partial F = (\partial\varepsilon/\partial u)\,(\partial R/\partial u)^{-1}
  [I_5; 0]` (implicit-function theorem on :math:`R(u, F) = (F(u) - F,\ G(u)) = 0`),
* :math:`S = \partial u^*/\partial F = (\partial R/\partial u)^{-1} [I_5; 0]`.

Per ball, with the contact stiffness :math:`K_2 = Q' nn^T + (Q/s)(I - nn^T)` of :math:`(f_r, f_z) = Q n` in
:math:`(d_r, d_z)` and :math:`D_n = [[J_r, -\varphi_n^T], [J_z, 0]]`:
:math:`\partial\varepsilon_g/\partial u = \sum_n (G_{r,g}, G_{z,g})(\psi_n)\,K_2 D_n`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ._fast_h import _geometry, _geometry_arrays, _inverse_solve, _lu_factor, _lu_solve

__all__ = ["tangent_batch"]


@nb.njit(cache=True, fastmath=False)
def _strain_jacobian(d, c, Phi, Cs, Sn, consts, Gi, n_g, out):
    """∂ε/∂u (n_g, 5 + n_sh) at u = (δ_D, c) into ``out``; ``Gi`` radial then axial influence blocks of
    width Gi.shape[1] // 2 (the first n_g columns of each are the strains)."""
    Ri, zi, Ro, zo, A, Kn = consts[1], consts[2], consts[3], consts[4], consts[5], consts[6]
    N = A.shape[0]
    n_sh = c.shape[0]
    half = Gi.shape[1] // 2
    for g in range(n_g):
        for i in range(out.shape[1]):
            out[g, i] = 0.0
    Drow_r = np.zeros(5 + n_sh)
    Drow_z = np.zeros(5 + n_sh)
    for n in range(N):
        cs = Cs[n]
        sn = Sn[n]
        z = zi[n]
        R = Ri[n]
        dr = Ri[n] - Ro[n] + (cs * d[0] + sn * d[1] + 0.0 * d[2] + (-z * sn) * d[3] + (z * cs) * d[4])
        dz = zi[n] - zo[n] + (0.0 * d[0] + 0.0 * d[1] + 1.0 * d[2] + (R * sn) * d[3] + (-R * cs) * d[4])
        ur = 0.0
        for i in range(n_sh):
            ur += Phi[n, i] * c[i]
        dr -= ur
        sd = math.hypot(dr, dz)
        dn = sd - A[n]
        if dn <= 0.0:
            continue
        root = math.sqrt(dn)
        q = Kn[n] * dn * root
        dQ = 1.5 * Kn[n] * root
        nr = dr / sd
        nz = dz / sd
        qs = q / sd
        krr = dQ * nr * nr + qs * nz * nz
        kzz = dQ * nz * nz + qs * nr * nr
        krz = (dQ - qs) * nr * nz
        # D rows: J_r = (c, s, 0, -z s, z c), -φ; J_z = (0, 0, 1, R s, -R c), 0
        jr = (cs, sn, 0.0, -z * sn, z * cs)
        jz = (0.0, 0.0, 1.0, R * sn, -R * cs)
        for i in range(5):
            Drow_r[i] = krr * jr[i] + krz * jz[i]
            Drow_z[i] = krz * jr[i] + kzz * jz[i]
        for i in range(n_sh):
            Drow_r[5 + i] = -krr * Phi[n, i]
            Drow_z[5 + i] = -krz * Phi[n, i]
        for g in range(n_g):
            a = Gi[n, g]
            b = Gi[n, half + g]
            for i in range(5 + n_sh):
                out[g, i] += a * Drow_r[i] + b * Drow_z[i]


@nb.njit(cache=True, fastmath=False)
def _tangent_kernel(F, cage, U, tol, max_iter, consts, row, coef, M, m0, K, scoef, use_tab, tab, n_g):
    n = F.shape[0]
    N = consts.shape[1]
    n_sh = 2 * M + (1 if m0 else 0)
    nu = 5 + n_sh
    n_col = scoef.shape[3]
    n_e = n_col // 2
    Phi, T, Cs, Sn, Gi, four, phi_tmp = _geometry_arrays(N, n_sh, n_col, K)
    dr0 = np.zeros(N)
    dz0 = np.zeros(N)
    Jm = np.zeros((nu, nu))
    perm = np.zeros(nu, dtype=np.int64)
    rhs = np.zeros(nu)
    step = np.zeros(nu)
    first = np.zeros(nu)
    eps_full = np.zeros(n_e)
    Fo = np.zeros(5)
    dedu = np.zeros((n_g, nu))
    eps0 = np.zeros((n, n_g))
    dz = np.zeros((n, n_g))
    E = np.zeros((n, n_g, 5))
    S = np.zeros((n, nu, 5))
    ok = np.zeros(n, dtype=np.bool_)
    col = np.zeros(nu)
    for k in range(n):
        _geometry(cage[k], consts, row, M, m0, K, coef, use_tab, tab, scoef, Phi, T, Cs, Sn, Gi, four, phi_tmp)
        d = U[k, :5].copy()
        c = U[k, 5:].copy()
        it, conv = _inverse_solve(d, c, F[k], max_iter, tol, False, True, Phi, T, Cs, Sn, consts, Jm, perm, rhs,
                                  step, dr0, dz0, Gi, eps_full, Fo, first)
        ok[k] = conv
        if not conv:  # _inverse_solve factors the Jacobian only when it converged: factor the last one
            _lu_factor(Jm, perm, nu)
        U[k, :5] = d
        U[k, 5:] = c
        for g in range(n_g):
            eps0[k, g] = eps_full[g]
            if n_e == 2 * n_g:
                dz[k, g] = eps_full[n_g + g]
        _strain_jacobian(d, c, Phi, Cs, Sn, consts, Gi, n_g, dedu)
        for j in range(5):  # S[:, j] = Jm^{-1} e_j (Jm LU-factored at the converged point)
            for i in range(nu):
                col[i] = 0.0
            col[j] = 1.0
            _lu_solve(Jm, perm, col, nu)
            for i in range(nu):
                S[k, i, j] = col[i]
            for g in range(n_g):
                acc = 0.0
                for i in range(nu):
                    acc += dedu[g, i] * col[i]
                E[k, g, j] = acc
    return eps0, E, S, ok, dz


def tangent_batch(fast, F, cage, U, tol: float = 1e-3, max_iter: int = 30):
    """Exact strains and tangents at loads ``F`` (n, 5) [N, N m] for per-row cage angles ``cage`` (n, n_rows)
    [rad]; ``U`` (n, 5 + n_c) warm starts (δ_D, c), overwritten with the solutions.

    Returns (eps0 (n, n_g) [m/m], E (n, n_g, 5) [m/m per N or N m], S (n, 5 + n_c, 5) (∂u/∂F), converged (n,),
    ∂ε/∂z (n, n_g) [1/m] (the strains' derivative with the gauge's axial position; zeros when the strain
    model has none)).
    ``tol`` [N]: Newton tolerance on the contact motion (as the UKF's ``tol``).
    """
    F = np.ascontiguousarray(np.asarray(F, float).reshape(-1, 5))
    cage = np.ascontiguousarray(np.asarray(cage, float).reshape(F.shape[0], -1))
    consts, row, coef, M, m0, K, scoef, use_tab, tab, rz = fast.model_arrays
    if not rz:
        raise ValueError("tangent_batch needs the direction-resolved strain model")
    return _tangent_kernel(F, cage, U, float(tol), int(max_iter), consts, row, coef, M, m0, K, scoef, use_tab, tab,
                           int(fast.n_gauges))
