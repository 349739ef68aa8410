"""Flexible bearing model: rigid inner ring, flexible outer race (paper eqs. 9, 13, 19 and Fig. 3).

For a displacement δ_D the element loads depend on the raceway deformation and the deformation on the
element loads (eq. 19 with eq. 9, R_o = R_o0 + u_r). With the 2M modal coordinates c [m]:

    u_n = φ(ψ_n) c,     c = Σ_n Θ_{row(n)}(ψ_n) Q_{r,n}(δ_D, u_n)

Two solvers, both batched over leading axes:

* ``"fixed-point"``: the paper's scheme (Fig. 3): start undeformed, compute the element loads, the
  deformation from them, and repeat until the load error ε = Σ_n |Q_n − Q_n^prev| ≤ ε_trs (always at least
  two cycles, as the paper notes). Converges when the ring is stiff against the contacts; may be slow or
  diverge for a flexible ring.
* ``"newton"``: Newton on G(c) = c − Σ Θ_n Q_{r,n}(c) = 0 with the analytic Jacobian
  ∂G/∂c = I + Σ_n Θ_n k_n φ_nᵀ, k_n = ∂Q_r/∂(R_i − R_o) = 1.5 K_n δ_n^{1/2} n_r² + Q_n n_z² / s_n.

The inverse (loads to displacement) solves displacement and modal coordinates together: unknowns
(δ_D, c), residuals (F(δ_D, c) − F_ext, G), with the block Jacobian

    [[∂F/∂δ, ∂F/∂c], [∂G/∂δ, ∂G/∂c]],  ∂F/∂c = −Σ_n (k_n J_r + k_zn J_z)ᵀ φ_n,  ∂G/∂δ = −Σ_n Θ_n (k_n J_r + k_zn J_z)

with k_zn = n_r n_z (1.5 K_n δ_n^{1/2} − Q_n/s_n). The bearing stiffness of the flexible model,
dF/dδ = ∂F/∂δ − ∂F/∂c (∂G/∂c)⁻¹ ∂G/∂δ, follows from the same blocks.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np

from ._bearing import BallSet
from ._inverse import EquilibriumError, Solution, check_free_loads, default_free, load_units, newton, reference_radius
from ._rigid import BallState, ball_state, broadcast_kinematics, contact_law, generalised_forces, kinematics
from ._ring import RingModel, shapes

Method = Literal["newton", "fixed-point"]


class FlexState(NamedTuple):
    """Flexible-model solution for given displacements (leading axes as δ_D)."""

    #: Contact state with the deformed outer race.
    state: BallState
    #: Modal coordinates c (..., 2M) [m].
    modal: np.ndarray
    #: Outer-raceway deformation at each ball (..., N, 2): radial u_r(ψ_n) (eq. 9) and axial [m].
    u_outer: np.ndarray
    #: Iterations used (...) [-].
    iterations: np.ndarray
    #: Converged to the tolerance (...) [bool].
    converged: np.ndarray


def _ball_matrices(balls: BallSet, ring: RingModel, psi):
    """Per-ball P_n = ∂u_n/∂c (..., N, 2, n_c), T_n = Θ (..., N, n_c) and drive weights w (N, 2)."""
    Phi = shapes(psi, ring.M, ring.m0)  # (..., N, n_sh)
    S = ring.selector(balls.row)  # (N, 2, n_ch)
    P = (S[..., :, :, None] * Phi[..., None, None, :]).reshape(Phi.shape[:-1] + (2, ring.n_coords))
    T = ring.theta(balls.row, psi).reshape(psi.shape + (ring.n_coords,))
    return P, T, ring.drive[balls.row]


def _contact(balls, delta, Jr, Jz, P, c):
    u = np.einsum("...nei,...i->...ne", P, c)
    con = contact_law(balls, delta, Jr, Jz, u[..., 0], u[..., 1])
    k_rr, k_rz, k_zz = con.load_derivatives()
    D = np.stack([np.stack([k_rr, k_rz], -1), np.stack([k_rz, k_zz], -1)], -2)  # (..., N, 2, 2)
    return u, con, D


def flexible_state(
    balls: BallSet,
    ring: RingModel,
    delta,
    cage_angle=0.0,
    *,
    method: Method = "newton",
    tol: float = 1e-9,
    max_iter: int = 100,
    modal0=None,
) -> FlexState:
    """Element and bearing loads of the flexible model for displacement ``delta`` (..., 5).

    ``tol`` is ε_trs of the paper's fixed point [N, sum of |ΔQ| over the balls] for ``"fixed-point"``,
    and the bound on Σ|ΔQ| implied by the last Newton step for ``"newton"`` (both in newtons). ``modal0``
    warm-starts the modal coordinates (..., n_c) [m]. ``max_iter`` bounds the iterations (a fixed
    count when ``tol`` is 0).
    """
    delta, psi, Jr, Jz, batch = broadcast_kinematics(balls, delta, cage_angle)
    nc = ring.n_coords
    if nc == 0:
        st = ball_state(balls, delta, cage_angle)
        z = np.zeros(batch)
        return FlexState(st, np.zeros(batch + (0,)), np.zeros(st.Q.shape + (2,)), z.astype(int), z == 0)
    P, T, w = _ball_matrices(balls, ring, psi)
    c = np.zeros(batch + (nc,)) if modal0 is None else np.array(np.broadcast_to(modal0, batch + (nc,)), float)
    it = np.zeros(batch, dtype=int)
    conv = np.zeros(batch, dtype=bool)
    Q_prev = None
    eye = np.eye(nc)
    for _ in range(max_iter):
        u, con, D = _contact(balls, delta, Jr, Jz, P, c)
        q = w[..., 0] * con.Q * con.n_r + w[..., 1] * con.Q * con.n_z
        if method == "fixed-point":
            if Q_prev is not None:
                conv |= np.abs(con.Q - Q_prev).sum(axis=-1) <= tol
                if np.all(conv):
                    break
            it = it + (~conv)
            c = np.where(conv[..., None], c, np.einsum("...ni,...n->...i", T, q))
            Q_prev = con.Q
        elif method == "newton":
            G = c - np.einsum("...ni,...n->...i", T, q)
            AP = np.einsum("...na,...nab,...nbi->...ni", w, D, P)
            dc = -np.linalg.solve(eye + np.einsum("...ni,...nj->...ij", T, AP), G[..., None])[..., 0]
            du = np.einsum("...nei,...i->...ne", P, dc)
            dQ = np.abs(con.dQ * (con.n_r * du[..., 0] + con.n_z * du[..., 1])).sum(axis=-1)
            c = np.where(conv[..., None], c, c + dc)
            it = it + (~conv)
            conv |= dQ <= tol
            if np.all(conv):
                break
        else:
            raise ValueError(f"unknown method {method!r}; use 'newton' or 'fixed-point'")
    u = np.einsum("...nei,...i->...ne", P, c)
    st = ball_state(balls, delta, cage_angle, u_outer=u[..., 0], u_axial=u[..., 1])
    return FlexState(st, c, u, it, conv)


def _blocks(balls, ring, delta, c, cage_angle):
    """Loads, G and the block Jacobian of (F, G) with respect to (δ, c) (module docstring)."""
    psi, Jr, Jz = kinematics(balls, cage_angle)
    P, T, w = _ball_matrices(balls, ring, psi)
    u, con, D = _contact(balls, delta, Jr, Jz, P, c)
    loads, Kdd = generalised_forces(con, Jr, Jz, stiffness=True)
    st = BallState(psi, con.delta_n, con.Q, np.arctan2(con.n_z, con.n_r), con.Q * con.n_r,
                   con.Q * con.n_z, loads)
    q = w[..., 0] * st.Q_r + w[..., 1] * st.Q_z
    G = c - np.einsum("...ni,...n->...i", T, q)
    Jrz = np.stack([np.broadcast_to(Jr, D.shape[:-2] + (5,)), np.broadcast_to(Jz, D.shape[:-2] + (5,))], -2)
    Fc = -np.einsum("...nak,...nab,...nbi->...ki", Jrz, D, P)
    AJ = np.einsum("...na,...nab,...nbk->...nk", w, D, Jrz)
    Gd = -np.einsum("...ni,...nk->...ik", T, AJ)
    AP = np.einsum("...na,...nab,...nbi->...ni", w, D, P)
    Gc = np.eye(ring.n_coords) + np.einsum("...ni,...nj->...ij", T, AP)
    return st, u, G, Kdd, Fc, Gd, Gc


def flexible_stiffness(balls: BallSet, ring: RingModel, delta, cage_angle=0.0, **kw):
    """Loads and bearing stiffness dF/dδ_D (..., 5, 5) of the flexible model (implicit function theorem)."""
    fs = flexible_state(balls, ring, delta, cage_angle, **kw)
    if ring.n_coords == 0:
        st, K = ball_state(balls, delta, cage_angle, stiffness=True)
        return fs, K
    st, u, G, Kdd, Fc, Gd, Gc = _blocks(balls, ring, delta, fs.modal, cage_angle)
    K = Kdd - Fc @ np.linalg.solve(Gc, Gd)
    return fs, K


def solve_flexible(
    balls: BallSet,
    ring: RingModel,
    loads,
    cage_angle=0.0,
    *,
    free=None,
    x0=None,
    rtol: float = 1e-11,
    atol: float = 1e-9,
    max_iter: int = 100,
    check: bool = True,
) -> tuple[Solution, FlexState]:
    """Loads to displacement for the flexible model: coupled Newton in (δ_D, c) (module docstring).

    Returns the :class:`Solution` (displacement, loads, residual, iterations, converged) and the
    flexible state at the solution. Tolerances as :func:`flexbearing.model.solve_rigid`; the modal
    equations are solved to the same relative accuracy.
    """
    F = np.asarray(loads, dtype=float)
    free5 = default_free(balls, F) if free is None else np.asarray(free, bool)
    check_free_loads(F, free5)
    nsh = ring.n_coords
    radius = reference_radius(balls)
    xu5, fu5 = load_units(radius)
    # modal coordinate unit 1 µm; its residual unit 1 µm too (G is a displacement)
    xu = np.concatenate([xu5, np.full(nsh, 1e-6)])
    ru = np.concatenate([fu5, np.full(nsh, 1e-6)])
    free_all = np.concatenate([free5, np.ones(nsh, bool)])
    batch = np.broadcast_shapes(F.shape[:-1], np.shape(cage_angle)[:-1] if np.ndim(cage_angle) > 0 and
                                np.shape(cage_angle)[-1] == len(balls.offsets) - 1 else np.shape(cage_angle))
    F = np.broadcast_to(F, batch + (5,))
    x = np.zeros(batch + (5 + nsh,))
    if x0 is not None:
        x[..., :5] = x0

    def fun(xx):
        d, c = xx[..., :5], xx[..., 5:]
        st, u, G, Kdd, Fc, Gd, Gc = _blocks(balls, ring, d, c, cage_angle)
        r = np.concatenate([st.loads - F, G], axis=-1)
        J = np.concatenate([np.concatenate([Kdd, Fc], axis=-1), np.concatenate([Gd, Gc], axis=-1)], axis=-2)
        return r, J

    tol = rtol * np.linalg.norm(F / fu5, axis=-1) + atol
    x, r, _, it, conv = newton(fun, x, x_unit=xu, r_unit=ru, tol=tol, free=free_all, max_iter=max_iter)
    d, c = x[..., :5], x[..., 5:]
    fs = flexible_state(balls, ring, d, cage_angle, modal0=c, tol=1e-6)
    res = fs.state.loads - F
    sol = Solution(d, fs.state.loads, res, it, conv & (np.linalg.norm(res / fu5, axis=-1) <= 10 * tol))
    if check and not np.all(sol.converged):
        from ._inverse import raise_unconverged

        raise_unconverged(sol, F)
    return sol, fs


__all__ = ["FlexState", "flexible_state", "flexible_stiffness", "solve_flexible", "EquilibriumError"]
