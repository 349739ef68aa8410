"""Quasi-static 5-DOF ball-bearing contact model (paper §2, eqs. 1–12), vector form.

For a ball at azimuth ψ with inner groove centre P_i0 = R_i0 e_r(ψ) + Z_i0 e_z, the inner ring's small
rigid displacement δ_D = (δx, δy, δz, γx, γy) (eq. 6; right-handed rotations about x and y) moves the
groove centre by u + θ × P_i0. Projected on the ball's meridional (r, z) plane this gives

    R_i(ψ) = R_i0 + δx cos ψ + δy sin ψ + Z_i0 (γy cos ψ − γx sin ψ)          (eq. 7, exact form)
    Z_i(ψ) = Z_i0 + δz + R_i0 (γx sin ψ − γy cos ψ)                          (eq. 8, exact form)

The paper's eq. (7) drops the tilt term Z_i0(…), which matters for moment loads (physics notes); its
eq. (8) has +R_i0 γy cos ψ, i.e. γy about −y, consistent with its eq. (12) M_y = +Σ Q_z R_m cos ψ. We use
the right-hand rule for both γy and M_y throughout; the paper's My and γy are minus ours.

The outer groove centre is R_o(ψ) = R_o0 + u_r(ψ), Z_o = Z_o0 (eq. 9; u_r = 0 for the rigid model).
With d = (R_i − R_o, Z_i − Z_o):

    s = |d|                        (eq. 4)      δ_n = s − A,  A = r_i + r_o − D     (eqs. 2–3)
    Q = K_n max(δ_n, 0)^{3/2}      (eq. 1)      tan α = (Z_i − Z_o)/(R_i − R_o)     (eq. 5)
    Q_r = Q cos α, Q_z = Q sin α   (eqs. 10–11)

The external loads on the inner ring that hold it in equilibrium are the generalised forces of the
contact energy (eq. 12, exact form, moments about the origin between the rows):

    F = Σ_n Q_n J_nᵀ n_n,   J_n = ∂(R_i, Z_i)/∂δ_D,   n_n = d_n / s_n

which gives Fx = Σ Q_r cos ψ, Fy = Σ Q_r sin ψ, Fz = Σ Q_z (as eq. 12), and
Mx = Σ (Q_z R_i0 − Q_r Z_i0) sin ψ, My = −Σ (Q_z R_i0 − Q_r Z_i0) cos ψ (eq. 12 without the moment
arm of Q_r, and My with the opposite sign to the paper's eq. 12 by the right-hand rule). Its Jacobian, the bearing stiffness ∂F/∂δ_D, is

    K = Σ_n [ 1.5 K_n δ_n^{1/2} g_n g_nᵀ + (Q_n / s_n) h_n h_nᵀ ],  g = Jᵀ n,  h = Jᵀ t,  t ⊥ n,

symmetric because F is the gradient of the contact energy Σ (2/5) K_n δ_n^{5/2}.
Every function is batched: leading axes of δ_D (and of the cage angle) broadcast.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._bearing import BallSet

#: Names and SI units of the five displacement components of δ_D (eq. 6).
DISPLACEMENT_NAMES = ("dx", "dy", "dz", "gx", "gy")
#: Names and SI units of the five bearing loads (eq. 12).
LOAD_NAMES = ("Fx", "Fy", "Fz", "Mx", "My")


class BallState(NamedTuple):
    """Contact state of every ball; ball axis last, flattened over rows (``BallSet.split`` splits)."""

    #: Ball azimuth ψ_n, shape (..., N) [rad].
    azimuth: np.ndarray
    #: Normal approach δ_n = s − A (eq. 2), negative where the ball is unloaded, (..., N) [m].
    delta_n: np.ndarray
    #: Element (ball) normal load Q (eq. 1), (..., N) [N].
    Q: np.ndarray
    #: Operating contact angle α, signed as eq. (5), (..., N) [rad].
    alpha: np.ndarray
    #: Radial load component Q_r = Q cos α (eq. 10), (..., N) [N].
    Q_r: np.ndarray
    #: Axial load component Q_z = Q sin α (eq. 11), (..., N) [N].
    Q_z: np.ndarray
    #: External bearing loads (Fx, Fy, Fz, Mx, My) in equilibrium (eq. 12), (..., 5) [N, N m].
    loads: np.ndarray


def kinematics(balls: BallSet, cage_angle=0.0):
    """Ball azimuths ψ (..., N) [rad] and the Jacobians J_r, J_z = ∂(R_i, Z_i)/∂δ_D, (..., N, 5).

    ``cage_angle`` [rad] broadcasts against ``(..., n_rows)`` (one cage per row) or is a scalar.
    """
    cage = np.asarray(cage_angle, dtype=float)
    n_rows = len(balls.offsets) - 1
    if cage.ndim >= 1 and cage.shape[-1] == n_rows and n_rows > 1:
        cage_b = cage[..., balls.row]
    else:
        cage_b = cage[..., None]
    psi = balls.azimuth0 + cage_b
    c, s = np.cos(psi), np.sin(psi)
    z, R = balls.z_i, balls.R_i
    zero = np.zeros_like(c)
    one = np.ones_like(c)
    Jr = np.stack([c, s, zero, -z * s, z * c], axis=-1)
    Jz = np.stack([zero, zero, one, R * s, -R * c], axis=-1)
    return psi, Jr, Jz


def broadcast_kinematics(balls: BallSet, vec, cage_angle=0.0):
    """:func:`kinematics` with ψ, J_r, J_z and ``vec`` (..., k) broadcast to one batch shape.

    Returns ``(vec, psi, Jr, Jz, batch)``: the shared set-up of every batched solve.
    """
    vec = np.asarray(vec, dtype=float)
    psi, Jr, Jz = kinematics(balls, cage_angle)
    batch = np.broadcast_shapes(vec.shape[:-1], psi.shape[:-1])
    return (np.broadcast_to(vec, batch + vec.shape[-1:]), np.broadcast_to(psi, batch + psi.shape[-1:]),
            np.broadcast_to(Jr, batch + Jr.shape[-2:]), np.broadcast_to(Jz, batch + Jz.shape[-2:]), batch)


class Contact(NamedTuple):
    """Contact law of eqs. (1)–(5) evaluated per ball, (..., N) each."""

    #: Groove-centre distance s (eq. 4) [m].
    s: np.ndarray
    #: Normal approach δ_n = s − A (eq. 2) [m].
    delta_n: np.ndarray
    #: Element load Q (eq. 1) [N].
    Q: np.ndarray
    #: Contact normal components n_r, n_z = d/s [-] (cos α, sin α of eq. 5).
    n_r: np.ndarray
    n_z: np.ndarray
    #: dQ/dδ_n = 1.5 K_n δ_n^{1/2} [N/m].
    dQ: np.ndarray

    def load_derivatives(self):
        """∂(Q_r, Q_z)/∂(d_r, d_z): the symmetric 2 × 2 per ball as (k_rr, k_rz, k_zz) [N/m]."""
        q_s = self.Q / self.s
        k_rr = self.dQ * self.n_r**2 + q_s * self.n_z**2
        k_zz = self.dQ * self.n_z**2 + q_s * self.n_r**2
        k_rz = self.n_r * self.n_z * (self.dQ - q_s)
        return k_rr, k_rz, k_zz


def contact_law(balls: BallSet, delta, Jr, Jz, u_r=None, u_z=None) -> Contact:
    """Eqs. (1)–(5) for displacement ``delta`` with optional outer-raceway displacements [m].

    d = (R_i − R_o, Z_i − Z_o) with R_o = R_o0 + u_r (eq. 9) and Z_o = Z_o0 + u_z.
    """
    delta = np.asarray(delta, dtype=float)
    d_r = balls.R_i - balls.R_o + np.einsum("...nk,...k->...n", Jr, delta)
    d_z = balls.z_i - balls.z_o + np.einsum("...nk,...k->...n", Jz, delta)
    if u_r is not None:
        d_r = d_r - u_r
    if u_z is not None:
        d_z = d_z - u_z
    s = np.hypot(d_r, d_z)
    dn = s - balls.A
    pos = np.maximum(dn, 0.0)
    root = np.sqrt(pos)
    return Contact(s, dn, balls.K_n * pos * root, d_r / s, d_z / s, 1.5 * balls.K_n * root)


def generalised_forces(c: Contact, Jr, Jz, stiffness: bool = False):
    """Bearing loads F = Σ Q Jᵀn (eq. 12, exact form) and, optionally, ∂F/∂δ at fixed raceways."""
    g = c.n_r[..., None] * Jr + c.n_z[..., None] * Jz
    loads = np.einsum("...n,...nk->...k", c.Q, g)
    if not stiffness:
        return loads, None
    h = -c.n_z[..., None] * Jr + c.n_r[..., None] * Jz
    K = (np.einsum("...n,...ni,...nj->...ij", c.dQ, g, g)
         + np.einsum("...n,...ni,...nj->...ij", c.Q / c.s, h, h))
    return loads, K


def ball_state(balls: BallSet, delta, cage_angle=0.0, u_outer=None, stiffness: bool = False, u_axial=None):
    """Element loads and bearing loads for inner-ring displacement ``delta`` (eqs. 1–12).

    Parameters
    ----------
    balls : per-ball constants from :func:`flexbearing.model.ball_set`.
    delta : (..., 5) displacement δ_D = (δx, δy, δz, γx, γy) [m, m, m, rad, rad].
    cage_angle : cage angle [rad], scalar or broadcasting against ``(..., n_rows)``.
    u_outer : optional (..., N) radial displacement u_r of the outer groove centre at each ball [m]
        (eq. 9; outward positive). ``None`` is the rigid model.
    stiffness : also return ∂loads/∂δ_D at fixed raceways, (..., 5, 5) [N/m, N, N m/m, N m].
    u_axial : optional (..., N) axial displacement of the outer groove centre [m] (reference model).

    Returns
    -------
    BallState, or (BallState, K) when ``stiffness`` is true.
    """
    psi, Jr, Jz = kinematics(balls, cage_angle)
    c = contact_law(balls, delta, Jr, Jz, u_outer, u_axial)
    loads, K = generalised_forces(c, Jr, Jz, stiffness)
    state = BallState(psi, c.delta_n, c.Q, np.arctan2(c.n_z, c.n_r), c.Q * c.n_r, c.Q * c.n_z, loads)
    return (state, K) if stiffness else state


class Capacity(NamedTuple):
    """Static capacity check of a contact state ("can carry", ISO 76 and groove edges)."""

    #: Maximum Hertz contact pressure per ball over its inner and outer contact, (..., N) [Pa].
    pressure: np.ndarray
    #: Contact ellipse runs over a groove edge, per ball, (..., N) [bool].
    truncated: np.ndarray
    #: Largest contact pressure, (...) [Pa].
    max_pressure: np.ndarray
    #: Within capacity: pressure at most the static limit and no truncated ellipse, (...) [bool].
    ok: np.ndarray


def capacity(balls: BallSet, state: BallState) -> Capacity:
    """Hertz pressure and groove-edge truncation of every contact of ``state``.

    The contact ellipse's semi-major axis a lies across the groove; it spans the angle a / r on the
    groove of radius r about the operating contact angle α, and is truncated where |α| + a/r exceeds the
    groove-edge angle of that race (``Row.inner_groove_edge``, ``Row.outer_groove_edge``).
    """
    b = balls.bearing
    Q = state.Q
    p = np.zeros_like(Q)
    trunc = np.zeros(Q.shape, dtype=bool)
    for k, (row, ci, co) in enumerate(zip(b.rows, balls.inner_contact, balls.outer_contact)):
        sl = slice(balls.offsets[k], balls.offsets[k + 1])
        q = Q[..., sl]
        alpha = np.abs(state.alpha[..., sl])
        for c, r, edge in ((ci, row.inner_groove_radius, row.inner_groove_edge),
                           (co, row.outer_groove_radius, row.outer_groove_edge)):
            a, _ = c.semi_axes(q)
            p[..., sl] = np.maximum(p[..., sl], c.max_pressure(q))
            trunc[..., sl] |= (q > 0) & (alpha + a / r > edge)
    pmax = p.max(axis=-1)
    return Capacity(p, trunc, pmax, (pmax <= b.static_pressure_limit) & ~trunc.any(axis=-1))
