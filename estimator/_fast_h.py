"""Compiled measurement function h(δ_D, cage angle) for the UKF's sigma points (numba).

Same equations as :class:`flexbearing.model._measurement.StrainMeasurement.h` (flexible model, Newton
branch of :func:`flexbearing.model._flexible.flexible_state`, then the tabulated strain influence):

    ψ_n = ψ0_n + θ_cage,  u_r,n = φ(ψ_n)·c,  d = (R_i − R_o − u_r, Z_i − Z_o) + J_n δ_D
    Q_n = K_n max(|d| − A, 0)^{3/2},  q_n = w_r Q_n n_r + w_z Q_n n_z
    Newton on G(c) = c − Σ_n Θ_row(n)(ψ_n) q_n with ∂G/∂c = I + Σ_n a_n Θ_n φ_nᵀ,
    a_n = w_r k_rr,n + w_z k_rz,n,  stop when Σ_n |dQ_n n_r,n φ_n·Δc| ≤ tol (or after ``n_iter`` steps)
    ε_g = Σ_n G_g(row_n, ψ_n) Q_n  (per-interval cubic of ``StrainModel._coef``)

Only the paper's single shared radial channel (``channels == ((-1, 0),)``), with or without the uniform
shape, is supported; the rigid model (no shapes) is the special case n_c = 0.

Θ(ψ) is evaluated by its Fourier series (exact, the default) with sin/cos by angle-addition recurrences,
or, with ``theta="table"``, interpolated from a periodic-cubic (Catmull–Rom) table on a fine azimuth grid
(an approximation; :meth:`FastStrainMeasurement.theta_table_error` reports it). Per-sigma-point
quantities that depend only on the cage angle (ψ, φ, Θ, the strain influence) are reused when consecutive
sigma points share the cage angle (the UKF's sigma points mostly do). Optionally (``shared_jacobian``) the
Newton matrix of sigma point 0 is factored once and reused as a chord iteration by the other sigma points.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flexbearing.model import SHARED_RADIAL, StrainMeasurement

#: LLVM fast-math flags of the kernels: fused multiply-add, reciprocal multiplication, signed zeros ignored.
#: Not "nnan"/"ninf": NaN and infinity keep their meaning (a NaN strain or a non-finite step must stay
#: detectable). Not "reassoc" (issue 15): a callee exists twice, its own compiled library and the copy linked
#: into (and optimised again inside) each caller; a process that compiled the callee runs its own copy, one that
#: loaded the caller from numba's cache runs the caller's copy, and with reassociation the two round
#: differently. Without it every copy gives the same bits (tests/estimator/test_determinism.py).
_FAST = {"contract", "arcp", "nsz"}


@nb.njit(cache=True, fastmath=_FAST, error_model="numpy")
def _angle_terms(c1, s1, M, m0, K, az_phi, az_four):
    """φ(ψ) = [1]? ++ sin mψ ++ cos mψ into ``az_phi``; [cos kψ, sin kψ]_{k=1..K} into ``az_four``."""
    off = 1 if m0 else 0
    if m0:
        az_phi[0] = 1.0
    L = M if M > K else K
    ck = c1
    sk = s1
    for k in range(1, L + 1):
        if k <= M:
            az_phi[off + k - 1] = sk
            az_phi[off + M + k - 1] = ck
        if k <= K:
            az_four[k - 1] = ck
            az_four[K + k - 1] = sk
        cn = ck * c1 - sk * s1
        sk = sk * c1 + ck * s1
        ck = cn


@nb.njit(cache=True, fastmath=_FAST, error_model="numpy")
def _geometry(cage_r, consts, row, M, m0, K, coef, use_tab, tab, scoef, Phi, T, Cs, Sn, Gi, four, phi_tmp):
    """Cage-angle-only quantities for every ball: cos/sin ψ, φ(ψ), Θ(ψ) and the strain influence.

    ``cage_r`` (n_rows,): the cage angle of each row [rad]; ball n sits at ψ_n = ψ0_n + cage_r[row_n]
    (ψ0_n = ``consts[0]``; cos ψ, sin ψ by angle addition from cos ψ0_n, sin ψ0_n = ``consts[9]``,
    ``consts[10]``).
    """
    az0 = consts[0]
    c0 = consts[9]
    s0 = consts[10]
    N = az0.shape[0]
    n_sh = Phi.shape[1]
    n_s = scoef.shape[1]
    n_g = scoef.shape[3]
    R = cage_r.shape[0]
    cr = np.empty(R)
    sr = np.empty(R)
    for r in range(R):
        cr[r] = math.cos(cage_r[r])
        sr[r] = math.sin(cage_r[r])
    for n in range(N):
        r = row[n]
        psi = az0[n] + cage_r[r]
        c1 = c0[n] * cr[r] - s0[n] * sr[r]
        s1 = s0[n] * cr[r] + c0[n] * sr[r]
        Cs[n] = c1
        Sn[n] = s1
        _angle_terms(c1, s1, M, m0, 0 if use_tab else K, phi_tmp, four)  # no Fourier terms with the table
        for i in range(n_sh):
            Phi[n, i] = phi_tmp[i]
        if n_sh > 0:
            if use_tab:
                j, t = _cell(psi, tab.shape[1])
                for i in range(n_sh):
                    T[n, i] = tab[r, j, 0, i] + t * (tab[r, j, 1, i] + t * (tab[r, j, 2, i] + t * tab[r, j, 3, i]))
            else:
                for i in range(n_sh):
                    acc = 0.5 * coef[r, i, 0]
                    for k in range(K):
                        acc += coef[r, i, 1 + k] * four[k] + coef[r, i, 1 + K + k] * four[K + k]
                    T[n, i] = acc
        # strain influence (StrainModel.influence)
        j, t = _cell(psi, n_s)
        for g in range(n_g):
            Gi[n, g] = scoef[r, j, 0, g] + t * (scoef[r, j, 1, g] + t * (scoef[r, j, 2, g] + t * scoef[r, j, 3, g]))


@nb.njit(cache=True, fastmath=False)
def _geometry_arrays(N, n_sh, n_col, K):
    """Scratch of :func:`_geometry` for N balls: Φ, Θ (N, n_sh), cos ψ, sin ψ (N,), strain influence
    (N, n_col), Fourier terms (2K+1,), shape terms (n_sh+1,)."""
    return (np.zeros((N, n_sh)), np.zeros((N, n_sh)), np.zeros(N), np.zeros(N), np.zeros((N, n_col)),
            np.zeros(2 * K + 1), np.zeros(n_sh + 1))


@nb.njit(cache=True, fastmath=_FAST, error_model="numpy")
def _cell(psi, n):
    """Interval j and local coordinate t of azimuth ``psi`` on a uniform periodic grid of n cells."""
    u = (psi / (2.0 * math.pi / n)) % n
    j = int(math.floor(u))
    if j > n - 1:
        j = n - 1
    return j, u - j


@nb.njit(cache=True, fastmath=_FAST, error_model="numpy")
def _lu_factor(A, perm, n):
    """In-place LU with partial pivoting (rows swapped; ``perm`` records the pivot row per step)."""
    for k in range(n):
        p = k
        big = abs(A[k, k])
        for i in range(k + 1, n):
            v = abs(A[i, k])
            if v > big:
                big = v
                p = i
        perm[k] = p
        if p != k:
            for j in range(n):
                tmp = A[k, j]
                A[k, j] = A[p, j]
                A[p, j] = tmp
        piv = A[k, k]
        for i in range(k + 1, n):
            f = A[i, k] / piv
            A[i, k] = f
            if f != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= f * A[k, j]


@nb.njit(cache=True, fastmath=_FAST, error_model="numpy")
def _lu_solve(A, perm, b, n):
    for k in range(n):
        p = perm[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
        f = b[k]
        for i in range(k + 1, n):
            b[i] -= A[i, k] * f
    for k in range(n - 1, -1, -1):
        acc = b[k]
        for j in range(k + 1, n):
            acc -= A[k, j] * b[j]
        b[k] = acc / A[k, k]


@nb.njit(cache=True, fastmath=_FAST, error_model="numpy")
def _displacement_terms(d, Cs, Sn, consts, dr0, dz0):
    """Groove-centre distance of every ball at the rigid outer race (eqs. 1–4, with J_n δ_D):
    ``dr0`` = R_i − R_o + J_r,n·δ_D, ``dz0`` = Z_i − Z_o + J_z,n·δ_D, for ``d`` (5,) = δ_D."""
    Ri, zi, Ro, zo = consts[1], consts[2], consts[3], consts[4]
    dx = d[0]
    dy = d[1]
    dz = d[2]
    gx = d[3]
    gy = d[4]
    for n in range(Ri.shape[0]):
        cs = Cs[n]
        sn = Sn[n]
        z = zi[n]
        R = Ri[n]
        # same term order as einsum over (c, s, 0, -z s, z c) · δ
        dr0[n] = Ri[n] - Ro[n] + (cs * dx + sn * dy + 0.0 * dz + (-z * sn) * gx + (z * cs) * gy)
        dz0[n] = zi[n] - zo[n] + (0.0 * dx + 0.0 * dy + 1.0 * dz + (R * sn) * gx + (-R * cs) * gy)


@nb.njit(cache=True, fastmath=False)
def _flex_iterate(c, max_iter, tol, chord, Phi, T, dr0, dz0, consts, J, perm, rhs, nr, dq):
    """Solve G(c) = c − Σ_n Θ_n q_n(c) = 0 for the modal coordinates ``c`` in place (eqs. 13–19).

    ``chord=False``: Newton, ∂G/∂c = I + Σ_n a_n Θ_n φ_nᵀ rebuilt and LU-factored into (J, perm) every
    step. ``chord=True``: steps with the factored matrix already in (J, perm). Stops when
    Σ_n |∂Q_n/∂s · n_r,n · φ_n·Δc| ≤ ``tol`` [N] or after ``max_iter`` steps. Returns (steps, converged).
    """
    A, Kn, wr, wz = consts[5], consts[6], consts[7], consts[8]
    N = A.shape[0]
    n_sh = c.shape[0]
    it = 0
    dsum = math.inf
    if n_sh == 0:
        return 0, True
    for _ in range(max_iter):
        for i in range(n_sh):
            rhs[i] = c[i]
            if not chord:
                for j in range(n_sh):
                    J[i, j] = 0.0
                J[i, i] = 1.0
        for n in range(N):
            ur = 0.0
            for i in range(n_sh):
                ur += Phi[n, i] * c[i]
            d_r = dr0[n] - ur
            d_z = dz0[n]
            sd = math.hypot(d_r, d_z)
            dn = sd - A[n]
            pos = dn if dn > 0.0 else 0.0
            root = math.sqrt(pos)
            q_n = Kn[n] * pos * root
            n_r = d_r / sd
            n_z = d_z / sd
            dQ = 1.5 * Kn[n] * root
            qq = wr[n] * q_n * n_r + wz[n] * q_n * n_z
            nr[n] = n_r
            dq[n] = dQ
            if chord:
                for i in range(n_sh):
                    rhs[i] -= T[n, i] * qq
            else:
                q_s = q_n / sd
                k_rr = dQ * n_r * n_r + q_s * n_z * n_z
                k_rz = n_r * n_z * (dQ - q_s)
                an = wr[n] * k_rr + wz[n] * k_rz
                phin = Phi[n]
                for i in range(n_sh):
                    ti = T[n, i]
                    rhs[i] -= ti * qq
                    ta = ti * an
                    Ji = J[i]
                    for j in range(n_sh):
                        Ji[j] += ta * phin[j]
        # dc = -J^{-1} G
        if not chord:
            _lu_factor(J, perm, n_sh)
        _lu_solve(J, perm, rhs, n_sh)
        dsum = 0.0
        for n in range(N):
            du = 0.0
            for i in range(n_sh):
                du -= Phi[n, i] * rhs[i]
            dsum += abs(dq[n] * (nr[n] * du + 0.0))
        for i in range(n_sh):
            c[i] -= rhs[i]
        it += 1
        if dsum <= tol:
            break
    return it, dsum <= tol


@nb.njit(cache=True, fastmath=_FAST, error_model="numpy")
def _take_step(d, c, rhs, step, first, extra, is_first):
    """u ← u − rhs (u = (δ_D, c)), ``step`` = rhs; on the first step also ``first`` = −rhs and, if given,
    u ← u + ``extra`` (the step recorded then is the whole move, −(rhs − extra))."""
    n_sh = c.shape[0]
    nu = 5 + n_sh
    for i in range(5):
        d[i] -= rhs[i]
    for i in range(n_sh):
        c[i] -= rhs[5 + i]
    for i in range(nu):
        step[i] = rhs[i]
    if is_first:
        for i in range(nu):
            first[i] = -rhs[i]
        if extra is not None:
            for i in range(5):
                d[i] += extra[i]
            for i in range(n_sh):
                c[i] += extra[5 + i]
            for i in range(nu):
                step[i] -= extra[i]


@nb.njit(cache=True)
def _solve_workspace(N, nu):
    """Scratch of :func:`_inverse_solve` for N balls and nu unknowns: the stacked Jacobian factors
    L (nu, 2N), R (2N, nu) and the per-ball contact forces (3 × (N,))."""
    return (np.zeros((nu, 2 * N)), np.zeros((2 * N, nu)), np.zeros(N), np.zeros(N), np.zeros(N))


@nb.njit(cache=True, fastmath=_FAST, error_model="numpy")
def _inverse_solve(d, c, Ft, max_iter, tol, chord, factor_last, Phi, T, Cs, Sn, consts, Jm, perm, rhs, step,
                   dr0, dz0, Gi, eps, Fout, first, res0=None, extra=None, ws=None):
    """Solve the coupled flexible inverse for (δ_D, c) in place: loads F(δ_D, c) = ``Ft`` (eq. 12) and
    G(δ_D, c) = c − Σ_n Θ_n q_n = 0 (eqs. 13–19), the ball positions given (Cs, Sn, Φ, Θ); the gauge
    strains ``eps`` and loads ``Fout`` of the final point come out of the same pass (see _point_outputs).

    Unknowns u = (δ_D (5), c (n_sh)); Newton (``chord=False``: the Jacobian
    [[∂F/∂δ, ∂F/∂c], [∂G/∂δ, ∂G/∂c]] rebuilt every pass and LU-factored into (Jm, perm)) or chord steps
    with the factored matrix in (Jm, perm). Per ball, with the contact stiffness K2 = Q' n nᵀ + (Q/s)(I − n nᵀ)
    of (f_r, f_z) = Q n in (d_r, d_z): ∂F/∂δ = Σ Jᵀ K2 J, ∂F/∂c = −Σ Jᵀ K2 e_r φᵀ, ∂G/∂δ = −Σ Θ wᵀ K2 J,
    ∂G/∂c = I + Σ Θ (wᵀ K2 e_r) φᵀ. Converged when the last step moves the contacts by Σ_n |Q'_n Δs_n| ≤
    ``tol`` [N] (measured in the pass at the new point, which also gives the outputs); at most ``max_iter``
    steps. ``factor_last`` (Newton): also factor the Jacobian built at the converged point (for chords).
    ``first`` (nu,) receives the change of u made by the first step. ``res0`` (nu,), if given, is the
    residual (F − Ft, G) at the starting point, already known (a load-only sigma point starting at the mean's
    solution: the mean's final residual minus its load offset): the first pass is skipped. The strains and
    loads are accumulated only in the last pass (from the contact forces stored per ball). ``extra`` (nu,),
    if given, is added to u after the first step (a predicted higher-order part of the solution's move).
    ``ws``: scratch from :func:`_solve_workspace` (allocated here if None). Returns (steps, converged).
    """
    Ri, zi, A, Kn, wr, wz = consts[1], consts[2], consts[5], consts[6], consts[7], consts[8]
    N = A.shape[0]
    n_sh = c.shape[0]
    nu = 5 + n_sh
    n_g = eps.shape[0]
    rz = Gi.shape[1] == 2 * n_g
    it = 0
    conv = False
    have_step = False
    if ws is None:
        ws = _solve_workspace(N, nu)
    # the stacked Jacobian factors (Newton only); contact force per ball, radial and axial [N], and its
    # magnitude Q_n, of this pass
    Lm, Rm, fr_n, fz_n, q_all = ws
    for pss in range(max_iter + 1):
        if pss == 0 and res0 is not None:
            for i in range(nu):
                rhs[i] = res0[i]
            _lu_solve(Jm, perm, rhs, nu)
            _take_step(d, c, rhs, step, first, extra, True)
            have_step = True
            it += 1
            continue
        _displacement_terms(d, Cs, Sn, consts, dr0, dz0)
        for i in range(5):
            rhs[i] = -Ft[i]
        for i in range(n_sh):
            rhs[5 + i] = c[i]
        dsum = 0.0
        for n in range(N):
            ur = 0.0
            for i in range(n_sh):
                ur += Phi[n, i] * c[i]
            d_r = dr0[n] - ur
            d_z = dz0[n]
            sd = math.sqrt(d_r * d_r + d_z * d_z)
            dn = sd - A[n]
            if dn <= 0.0:
                fr_n[n] = 0.0
                fz_n[n] = 0.0
                q_all[n] = 0.0
                if not chord:  # an unloaded ball adds nothing to the Jacobian
                    for i in range(nu):
                        Lm[i, 2 * n] = 0.0
                        Lm[i, 2 * n + 1] = 0.0
                        Rm[2 * n, i] = 0.0
                        Rm[2 * n + 1, i] = 0.0
                continue
            root = math.sqrt(dn)
            q_n = Kn[n] * dn * root
            n_r = d_r / sd
            n_z = d_z / sd
            fr = q_n * n_r
            fz = q_n * n_z
            dQ = 1.5 * Kn[n] * root
            cs = Cs[n]
            sn = Sn[n]
            z = zi[n]
            R = Ri[n]
            j0 = cs
            j1 = sn
            j3 = -z * sn
            j4 = z * cs
            k3 = R * sn
            k4 = -R * cs
            # residual: Σ Jᵀ f − Ft and c − Σ Θ (w·f)
            rhs[0] += j0 * fr
            rhs[1] += j1 * fr
            rhs[2] += fz
            rhs[3] += j3 * fr + k3 * fz
            rhs[4] += j4 * fr + k4 * fz
            qq = wr[n] * fr + wz[n] * fz
            for i in range(n_sh):
                rhs[5 + i] -= T[n, i] * qq
            fr_n[n] = fr
            fz_n[n] = fz
            q_all[n] = q_n
            if have_step:  # contact motion of the last step
                ddr = j0 * step[0] + j1 * step[1] + j3 * step[3] + j4 * step[4]
                for i in range(n_sh):
                    ddr -= Phi[n, i] * step[5 + i]
                ddz = step[2] + k3 * step[3] + k4 * step[4]
                dsum += abs(dQ * (n_r * ddr + n_z * ddz))
            if not chord:
                # J = diag(0, I) + Σ_n L_n R_n with L_n = [Jᵀ; −Θ_n wᵀ] (nu × 2) and R_n = K2 D_n,
                # D_n = [[J_r, −φ_nᵀ], [J_z, 0]] (2 × nu): stacked over the balls, one matrix product
                q_s = q_n / sd
                krr = dQ * n_r * n_r + q_s * n_z * n_z
                kzz = dQ * n_z * n_z + q_s * n_r * n_r
                krz = (dQ - q_s) * n_r * n_z
                a = 2 * n
                b = a + 1
                Lm[0, a] = j0
                Lm[1, a] = j1
                Lm[2, a] = 0.0
                Lm[3, a] = j3
                Lm[4, a] = j4
                Lm[0, b] = 0.0
                Lm[1, b] = 0.0
                Lm[2, b] = 1.0
                Lm[3, b] = k3
                Lm[4, b] = k4
                for i in range(n_sh):
                    Lm[5 + i, a] = -T[n, i] * wr[n]
                    Lm[5 + i, b] = -T[n, i] * wz[n]
                # R rows: K2 @ D
                Rm[a, 0] = krr * j0
                Rm[a, 1] = krr * j1
                Rm[a, 2] = krz
                Rm[a, 3] = krr * j3 + krz * k3
                Rm[a, 4] = krr * j4 + krz * k4
                Rm[b, 0] = krz * j0
                Rm[b, 1] = krz * j1
                Rm[b, 2] = kzz
                Rm[b, 3] = krz * j3 + kzz * k3
                Rm[b, 4] = krz * j4 + kzz * k4
                for i in range(n_sh):
                    Rm[a, 5 + i] = -krr * Phi[n, i]
                    Rm[b, 5 + i] = -krz * Phi[n, i]
        for k in range(5):
            Fout[k] = rhs[k] + Ft[k]
        if not chord:
            Jm[:, :] = np.dot(Lm, Rm)
            for i in range(n_sh):
                Jm[5 + i, 5 + i] += 1.0
        conv = have_step and dsum <= tol
        if conv or pss == max_iter:  # the last pass: the strains of this point
            for g in range(n_g):
                eps[g] = 0.0
            for n in range(N):
                if q_all[n] == 0.0:
                    continue
                if rz:
                    fr = fr_n[n]
                    fz = fz_n[n]
                    for g in range(n_g):
                        eps[g] += Gi[n, g] * fr + Gi[n, n_g + g] * fz
                else:
                    q_n = q_all[n]
                    for g in range(n_g):
                        eps[g] += Gi[n, g] * q_n
            break
        if not chord:
            _lu_factor(Jm, perm, nu)
        _lu_solve(Jm, perm, rhs, nu)
        _take_step(d, c, rhs, step, first, extra, not have_step)
        have_step = True
        it += 1
    if conv and factor_last and not chord:
        _lu_factor(Jm, perm, nu)
    return it, conv


@nb.njit(cache=True, fastmath=False)
def _point_outputs(c, Phi, Cs, Sn, dr0, dz0, consts, Gi, eps, F):
    """Element loads at the deformed race (eqs. 9–11) → gauge strains ``eps`` (n_g,) = Σ_n G_g(ψ_n) Q_n (or,
    when ``Gi`` has 2 n_g columns, radial then axial influence, Σ_n G_r,g Q_r,n + G_z,g Q_z,n) and bearing
    loads ``F`` (5,) = Σ_n Q_n (n_r,n J_r,n + n_z,n J_z,n) (eq. 12), both overwritten."""
    Ri, zi, A, Kn = consts[1], consts[2], consts[5], consts[6]
    N = A.shape[0]
    n_sh = c.shape[0]
    n_g = eps.shape[0]
    for g in range(n_g):
        eps[g] = 0.0
    for k in range(5):
        F[k] = 0.0
    rz = Gi.shape[1] == 2 * n_g
    for n in range(N):
        ur = 0.0
        for i in range(n_sh):
            ur += Phi[n, i] * c[i]
        d_r = dr0[n] - ur if n_sh > 0 else dr0[n]
        d_z = dz0[n]
        sd = math.hypot(d_r, d_z)
        dn = sd - A[n]
        pos = dn if dn > 0.0 else 0.0
        q_n = Kn[n] * pos * math.sqrt(pos)
        if q_n > 0.0:
            fr = q_n * d_r / sd
            fz = q_n * d_z / sd
            if rz:  # direction-resolved: Σ G_r Q_r + G_z Q_z (Q_r = Q cos α, Q_z = Q sin α)
                for g in range(n_g):
                    eps[g] += Gi[n, g] * fr + Gi[n, n_g + g] * fz
            else:
                for g in range(n_g):
                    eps[g] += Gi[n, g] * q_n
            cs = Cs[n]
            sn = Sn[n]
            F[0] += fr * cs
            F[1] += fr * sn
            F[2] += fz
            F[3] += fr * (-zi[n] * sn) + fz * (Ri[n] * sn)
            F[4] += fr * (zi[n] * cs) + fz * (-Ri[n] * cs)


@nb.njit(cache=True, fastmath=False)
def _h_kernel(delta, cage, c0, max_iter, tol, consts, row, coef, M, m0, K, scoef, use_tab, tab, rz, shared_jac):
    """Strains (n_sig, n_g), modal coordinates (n_sig, n_c), Newton steps (n_sig,) and loads (n_sig, 5).

    ``consts`` (9, N): ψ0, R_i, Z_i, R_o, Z_o, A, K_n and the drive weights w_r, w_z per ball;
    ``cage`` (n_sig, n_rows) [rad]; ``c0`` (1 or n_sig, n_c). ``shared_jac``: sigma point 0 runs Newton; the
    others run chord steps with the LU of sigma point 0's last Jacobian, starting from its result (``c0`` is
    then used for point 0 only).
    """
    n_sig = delta.shape[0]
    c0_shared = c0.shape[0] == 1
    N = consts.shape[1]
    n_rows = cage.shape[1]
    n_sh = 2 * M + (1 if m0 else 0)
    n_col = scoef.shape[3]
    n_g = n_col // 2 if rz else n_col
    eps = np.zeros((n_sig, n_g))
    loads = np.zeros((n_sig, 5))
    c_out = np.zeros((n_sig, n_sh))
    iters = np.zeros(n_sig, dtype=np.int64)
    Phi, T, Cs, Sn, Gi, four, phi_tmp = _geometry_arrays(N, n_sh, n_col, K)
    dr0 = np.zeros(N)
    dz0 = np.zeros(N)
    nr = np.zeros(N)
    dq = np.zeros(N)
    c = np.zeros(n_sh)
    rhs = np.zeros(n_sh)
    J = np.zeros((n_sh, n_sh))
    perm = np.zeros(n_sh, dtype=np.int64)
    last = np.full(n_rows, np.nan)
    for s in range(n_sig):
        same = True
        for r in range(n_rows):
            if not (cage[s, r] == last[r]):
                same = False
        if not same:
            _geometry(cage[s], consts, row, M, m0, K, coef, use_tab, tab, scoef, Phi, T, Cs, Sn, Gi, four,
                      phi_tmp)
            for r in range(n_rows):
                last[r] = cage[s, r]
        _displacement_terms(delta[s], Cs, Sn, consts, dr0, dz0)
        chord = shared_jac and s > 0
        for i in range(n_sh):
            if chord:
                c[i] = c_out[0, i]
            else:
                c[i] = c0[0, i] if c0_shared else c0[s, i]
        it, _ = _flex_iterate(c, max_iter, tol, chord, Phi, T, dr0, dz0, consts, J, perm, rhs, nr, dq)
        iters[s] = it
        for i in range(n_sh):
            c_out[s, i] = c[i]
        _point_outputs(c, Phi, Cs, Sn, dr0, dz0, consts, Gi, eps[s], loads[s])
    return eps, c_out, iters, loads


def _catmull_rom_coef(G, axis=1):
    """Per-interval cubic coefficients of periodic Catmull–Rom along ``axis`` (as ``StrainModel``)."""
    Gm1, G0, G1, G2 = (np.roll(G, s, axis=axis) for s in (1, 0, -1, -2))
    return np.ascontiguousarray(np.stack([G0, 0.5 * (G1 - Gm1), Gm1 - 2.5 * G0 + 2 * G1 - 0.5 * G2,
                                          0.5 * (G2 - Gm1) + 1.5 * (G0 - G1)], axis=-1))


class FastStrainMeasurement:
    """Compiled h(δ_D, cage angle) for a batch of sigma points; constants taken from ``measurement``.

    ``theta="series"`` evaluates the ring's Fourier compliance exactly; ``theta="table"`` interpolates
    it from ``n_table`` points per revolution (an approximation, see :meth:`theta_table_error`).
    """

    def __init__(self, measurement: StrainMeasurement, theta: str = "series", n_table: int = 4096):
        ring, balls, sm = measurement.ring, measurement.balls, measurement.strain
        if ring.n_shapes > 0 and tuple(ring.channels) != SHARED_RADIAL:
            raise ValueError(f"FastStrainMeasurement supports only the single shared radial channel "
                             f"{SHARED_RADIAL}; this ring model has channels {ring.channels}")
        if theta not in ("series", "table"):
            raise ValueError(f"theta must be 'series' or 'table', got {theta!r}")
        self.measurement = measurement
        self.M, self.K, self.m0 = int(ring.M), int(ring.K), bool(ring.m0)
        self.n_coords = int(ring.n_coords)
        self.n_gauges = int(sm.n_gauges)
        self.n_rows = len(balls.offsets) - 1
        f = lambda x: np.ascontiguousarray(np.asarray(x, float))  # noqa: E731
        self._az0, self._Ri, self._zi = f(balls.azimuth0), f(balls.R_i), f(balls.z_i)
        self._Ro, self._zo, self._A, self._Kn = f(balls.R_o), f(balls.z_o), f(balls.A), f(balls.K_n)
        self._row = np.ascontiguousarray(np.asarray(balls.row, np.int64))
        w = np.asarray(ring.drive, float)[self._row]
        self._consts = np.ascontiguousarray(np.stack([self._az0, self._Ri, self._zi, self._Ro, self._zo, self._A,
                                                      self._Kn, w[:, 0], w[:, 1], np.cos(self._az0),
                                                      np.sin(self._az0)]))
        n_rows = len(ring.rows)
        n_sh = ring.n_shapes
        self._coef = f(ring.coef[:, 0] if n_sh else np.zeros((n_rows, 0, 2 * ring.K + 1)))
        #: Direction-resolved strain (the strain model has G_rz): Σ G_r Q_r + G_z Q_z.
        self.rz = sm.G_rz is not None
        #: The influence has an axial derivative (gauge-position states): outputs (strain, ∂strain/∂z).
        self.dz = self.rz and sm.G_rz_dz is not None
        if self.rz:  # radial block then axial block; with dz each block is (G, ∂G/∂z)
            Grz = np.asarray(sm.G_rz, float)
            r_blk = [Grz[:, :, 0, :]]
            z_blk = [Grz[:, :, 1, :]]
            if self.dz:
                D = np.asarray(sm.G_rz_dz, float)
                r_blk.append(D[:, :, 0, :])
                z_blk.append(D[:, :, 1, :])
            scoef = np.concatenate([_catmull_rom_coef(a) for a in r_blk + z_blk], axis=2)
        else:
            scoef = np.asarray(sm._coef, float)
        # cubic coefficients (rows, cells, 4, columns): each coefficient contiguous over the columns, so
        # that the compiled interpolation runs over columns in SIMD
        self._scoef = np.ascontiguousarray(np.moveaxis(scoef, -1, 2))
        self.theta = theta
        self._use_tab = theta == "table"
        self._zero_c0 = np.zeros((1, self.n_coords))
        if theta == "table" and n_sh:
            grid = 2 * np.pi * np.arange(n_table) / n_table
            vals = ring.theta(np.arange(n_rows)[:, None], grid[None, :])[:, :, 0]  # (n_rows, NT, n_sh)
            self._tab = np.ascontiguousarray(np.moveaxis(_catmull_rom_coef(vals, axis=1), -1, 2))
        else:
            self._tab = np.zeros((n_rows, 1, 4, max(n_sh, 1)))

    def h(self, delta, cage, c0=None, n_iter: int | None = None, tol: float = 1e-9, max_iter: int = 50,
          shared_jacobian: bool = False):
        """Strains (n_sig, n_g) and final modal coordinates (n_sig, n_c) for ``delta`` (n_sig, 5).

        ``cage`` [rad]: scalar, (n_sig,) (one cage angle for all rows) or (n_sig, n_rows) (one per row);
        ``c0`` (n_c,) or (n_sig, n_c) warm start (zeros if None).
        ``n_iter``: a fixed number of Newton steps (as ``flexible_state(..., tol=0, max_iter=n_iter)``);
        None iterates to ``tol`` [N] (at most ``max_iter``), as :meth:`StrainMeasurement.h`.
        ``shared_jacobian``: Newton only for sigma point 0 (the mean); the others take chord steps with its
        factored Jacobian, starting from its solution (same fixed point, not the NumPy iteration for a
        fixed count).
        """
        eps, c, _, _ = self.h_full(delta, cage, c0, n_iter, tol, max_iter, shared_jacobian)
        return eps, c

    def h_full(self, delta, cage, c0=None, n_iter=None, tol=1e-9, max_iter=50, shared_jacobian=False):
        """:meth:`h` plus the Newton iterations per sigma point (n_sig,) and the bearing loads (n_sig, 5)
        [N, N m] of the element loads (eq. 12)."""
        delta = np.asarray(delta, float)
        if delta.ndim != 2:
            delta = delta.reshape(-1, 5)
        if not delta.flags.c_contiguous:
            delta = np.ascontiguousarray(delta)
        n_sig = delta.shape[0]
        cage = np.asarray(cage, float)
        if cage.ndim == 2 and cage.shape == (n_sig, self.n_rows):
            cage = np.ascontiguousarray(cage)
        else:
            if cage.ndim > 1:
                raise ValueError(f"cage: expected a scalar, ({n_sig},) or ({n_sig}, {self.n_rows}), "
                                 f"got {cage.shape}")
            cage = np.ascontiguousarray(np.broadcast_to(np.broadcast_to(cage, (n_sig,))[:, None],
                                                        (n_sig, self.n_rows)))
        nc = self.n_coords
        if c0 is None:
            c0 = self._zero_c0
        else:
            c0 = np.asarray(c0, float)
            c0 = c0.reshape(1, nc) if c0.ndim == 1 else np.ascontiguousarray(c0)
            if c0.shape[0] not in (1, n_sig) or c0.shape[1] != nc:
                raise ValueError(f"c0: expected ({nc},) or ({n_sig}, {nc}), got {c0.shape}")
        if n_iter is None:
            mi, tl = int(max_iter), float(tol)
        else:
            mi, tl = int(n_iter), 0.0
        eps, c, it, F = _h_kernel(delta, cage, c0, mi, tl, *self.model_arrays, bool(shared_jacobian))
        if self.dz:  # drop the axial-derivative outputs
            eps = np.ascontiguousarray(eps[:, :self.n_gauges])
        return eps, c, it, F

    @property
    def model_arrays(self) -> tuple:
        """(consts, row, coef, M, m0, K, scoef, use_tab, tab, rz): the model as the numba kernels take it."""
        return (self._consts, self._row, self._coef, self.M, self.m0, self.K, self._scoef, self._use_tab,
                self._tab, self.rz)

    def theta_table_error(self, n_check: int = 20011) -> float:
        """Max |Θ_table − Θ_series| over a check grid, relative to max |Θ| (0 for the series)."""
        ring = self.measurement.ring
        if self.theta != "table" or ring.n_shapes == 0:
            return 0.0
        n_rows = len(ring.rows)
        psi = np.linspace(0, 2 * np.pi, n_check, endpoint=False) + 1e-4
        exact = ring.theta(np.arange(n_rows)[:, None], psi[None, :])[:, :, 0]
        nt = self._tab.shape[1]
        u = (psi / (2 * np.pi / nt)) % nt
        j = np.minimum(np.floor(u).astype(int), nt - 1)
        t = (u - j)[None, :, None]
        c = self._tab[:, j]  # (rows, n_check, 4, n_sh)
        approx = c[:, :, 0] + t * (c[:, :, 1] + t * (c[:, :, 2] + t * c[:, :, 3]))
        return float(np.abs(approx - exact).max() / np.abs(exact).max())


__all__ = ["FastStrainMeasurement"]
