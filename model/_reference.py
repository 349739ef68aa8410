"""Higher-fidelity reference model: full FE raceway compliance, no Fourier truncation.

It stands in for the paper's BEAST reference (§4.1.2) and is the truth the simulator uses. Differences
from the semi-analytical model of §2–3 (which is what the estimators use):

* the raceway compliance is the FE Green's function itself, G_{sr}(ψ, Ψ): the radial *and* axial
  displacement of row s's raceway at azimuth ψ per unit radial and per unit axial load on row r at
  azimuth Ψ (no deformation shapes, no Fourier series, no shared bulk shape for both rows);
* each ball loads the ring along its *actual* contact normal (Q_r, Q_z), not the nominal angle;
* the FE behind it can be finer than the one the ring model is fitted from.

The Green's function is tabulated on a uniform azimuth grid and interpolated to the ball positions in
the coordinates (Ψ, Δ = ψ − Ψ), periodic cubic (Catmull–Rom) in both: along Δ the function is sharply
peaked at the load, along Ψ it varies slowly with the flange. :func:`interpolation_error` measures the
error of that interpolation by dropping every second grid point.

For a displacement δ_D the raceway displacements U_n = (U_r, U_z) at the balls solve

    U_n = Σ_m G(n, m) q_m(δ_D, U),   q_m = Q_m (n_r, n_z)_m          (eq. 13 without eq. 14)

with the contact law of eqs. (1)–(5), R_o = R_o0 + U_r and Z_o = Z_o0 + U_z; solved by Newton with the
analytic Jacobian. The inverse solves (δ_D, U) together like the flexible model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from ._bearing import BallSet
from ._inverse import Solution, check_free_loads, default_free, load_units, newton, raise_unconverged, reference_radius
from ._rigid import BallState, broadcast_kinematics, contact_law, generalised_forces


@dataclass(frozen=True, eq=False)
class RaceCompliance:
    """Tabulated raceway Green's function of an FE study (full compliance)."""

    #: (N_R,) uniform load and response azimuths [rad], starting at 0.
    azimuth: np.ndarray
    #: (n_rows, N_R, 2, n_rows, N_R, 2) displacement (radial, axial) of row s at azimuth[k] per unit
    #: load in direction d (0 radial outward, 1 axial +z) on row r at azimuth[j]: G[r, j, d, s, k, e]
    #: [m/N].
    G: np.ndarray
    #: Provenance (FE settings, hash).
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        G = np.asarray(self.G, float)
        n = np.asarray(self.azimuth).size
        if G.ndim != 6 or G.shape[1] != n or G.shape[4] != n or G.shape[2] != 2 or G.shape[5] != 2:
            raise ValueError(f"G: expected (n_rows, {n}, 2, n_rows, {n}, 2), got {G.shape}")
        step = 2 * np.pi / n
        if not np.allclose(np.diff(self.azimuth), step, atol=1e-9):
            raise ValueError("azimuth: the race compliance needs a uniform grid over the full circle")
        # Resample to (Ψ_j, Δ_k): T[r, d, s, e, j, k] = G[r, j, d, s, (j + k) mod n, e]
        j = np.arange(n)[:, None]
        k = np.arange(n)[None, :]
        T = G[:, j, :, :, (j + k) % n, :]  # advanced axes first: (j, k, r, d, s, e)
        T = np.moveaxis(T, (0, 1), (4, 5))  # (r, d, s, e, j, k)
        object.__setattr__(self, "G", G)
        object.__setattr__(self, "_T", np.ascontiguousarray(T))
        object.__setattr__(self, "_x0", float(self.azimuth[0]))

    @property
    def n_rows(self) -> int:
        return self.G.shape[0]

    def coarsened(self) -> "RaceCompliance":
        """Every second grid point (for the interpolation-error estimate)."""
        return RaceCompliance(self.azimuth[::2], self.G[:, ::2, :, :, ::2, :], dict(self.meta))

    def matrix(self, row, psi) -> np.ndarray:
        """Ball-to-ball compliance C[..., n, e, m, d] [m/N] for balls on rows ``row`` (N,) at ``psi`` (..., N).

        C[n, e, m, d] is the displacement component e of ball n's raceway per unit load component d
        at ball m.
        """
        psi = np.asarray(psi, float)
        row = np.asarray(row)
        N = row.size
        n_grid = self.azimuth.size
        h = 2 * np.pi / n_grid
        Psi = psi[..., None, :]  # load ball m on the last axis
        Dlt = psi[..., :, None] - Psi  # (…, n, m)
        u = ((Psi - self._x0) / h) % n_grid
        v = (Dlt / h) % n_grid
        iu = np.floor(u).astype(int)
        iv = np.floor(v).astype(int)
        fu, fv = u - iu, v - iv
        wu = _catmull_rom(fu)  # (..., n or 1, m, 4)
        wv = _catmull_rom(fv)
        out = np.zeros(psi.shape[:-1] + (N, 2, N, 2))
        rr_load = np.broadcast_to(row[None, :], (N, N))
        rr_resp = np.broadcast_to(row[:, None], (N, N))
        for a in range(4):
            ja = (iu + a - 1) % n_grid
            ja = np.broadcast_to(ja, Dlt.shape)
            for b in range(4):
                kb = (iv + b - 1) % n_grid
                w = np.broadcast_to(wu[..., a], Dlt.shape) * wv[..., b]
                # T[r, d, s, e, j, k] gathered for every (n, m)
                vals = self._T[rr_load, :, rr_resp, :, ja, kb]  # (..., n, m, 2(d), 2(e))
                out += np.einsum("...nm,...nmde->...nemd", w, vals)
        return out


def _catmull_rom(t):
    """Weights of the periodic cubic (Catmull–Rom) interpolation at points −1, 0, 1, 2, (..., 4)."""
    t2, t3 = t * t, t * t * t
    return np.stack([
        -0.5 * t3 + t2 - 0.5 * t,
        1.5 * t3 - 2.5 * t2 + 1.0,
        -1.5 * t3 + 2.0 * t2 + 0.5 * t,
        0.5 * t3 - 0.5 * t2,
    ], axis=-1)


class RefState(NamedTuple):
    """Reference-model solution for given displacements."""

    #: Contact state with the deformed raceways.
    state: BallState
    #: Raceway displacement at each ball (..., N, 2): radial, axial [m].
    u_race: np.ndarray
    #: Newton iterations (...).
    iterations: np.ndarray
    #: Converged (...).
    converged: np.ndarray


def _contact(balls: BallSet, delta, Jr, Jz, U):
    """Contact law with raceway displacements U (..., N, 2) and ∂(Q_r, Q_z)/∂(d_r, d_z) as (..., N, 2, 2)."""
    c = contact_law(balls, delta, Jr, Jz, U[..., 0], U[..., 1])
    k_rr, k_rz, k_zz = c.load_derivatives()
    D = np.stack([np.stack([k_rr, k_rz], -1), np.stack([k_rz, k_zz], -1)], -2)
    return c, D


def _state(balls, psi, Jr, Jz, delta, U):
    c, D = _contact(balls, delta, Jr, Jz, U)
    loads, _ = generalised_forces(c, Jr, Jz)
    return BallState(psi, c.delta_n, c.Q, np.arctan2(c.n_z, c.n_r), c.Q * c.n_r, c.Q * c.n_z, loads), D


def _times_blockdiag(C, D):
    """C @ blockdiag(D_n) for C (..., 2N, 2N) and D (..., N, 2, 2)."""
    N = D.shape[-3]
    C4 = C.reshape(C.shape[:-1] + (N, 2))
    return np.einsum("...iMa,...Mab->...iMb", C4, D).reshape(C.shape)


def reference_state(balls: BallSet, race: RaceCompliance, delta, cage_angle=0.0, *, tol: float = 1e-9,
                    max_iter: int = 50, u0=None) -> RefState:
    """Element loads of the reference model for displacement ``delta`` (..., 5) (module docstring).

    Newton on U − C q(U) = 0; converged when the implied load change Σ|ΔQ| ≤ ``tol`` [N].
    """
    delta, psi, Jr, Jz, batch = broadcast_kinematics(balls, delta, cage_angle)
    C = race.matrix(balls.row, psi).reshape(batch + (2 * balls.n, 2 * balls.n))
    N2 = 2 * balls.n
    U = np.zeros(batch + (balls.n, 2)) if u0 is None else np.array(np.broadcast_to(u0, batch + (balls.n, 2)))
    it = np.zeros(batch, int)
    conv = np.zeros(batch, bool)
    for _ in range(max_iter):
        c, D = _contact(balls, delta, Jr, Jz, U)
        q = np.stack([c.Q * c.n_r, c.Q * c.n_z], axis=-1).reshape(batch + (N2,))
        W = U.reshape(batch + (N2,)) - np.einsum("...ij,...j->...i", C, q)
        # ∂q/∂U = −D (block diagonal over the balls)
        Jw = np.eye(N2) + _times_blockdiag(C, D)
        dU = -np.linalg.solve(Jw, W[..., None])[..., 0]
        dq = np.einsum("...nab,...nb->...na", D, dU.reshape(batch + (balls.n, 2)))
        dQ = np.hypot(dq[..., 0], dq[..., 1]).sum(axis=-1)
        U = np.where(conv[..., None, None], U, U + dU.reshape(batch + (balls.n, 2)))
        it = it + (~conv)
        conv |= dQ <= tol
        if np.all(conv):
            break
    st, _ = _state(balls, psi, Jr, Jz, delta, U)
    return RefState(st, U, it, conv)


def solve_reference(balls: BallSet, race: RaceCompliance, loads, cage_angle=0.0, *, free=None,
                    rtol: float = 1e-11, atol: float = 1e-9, max_iter: int = 100, check: bool = True):
    """Loads to displacement for the reference model: Newton in (δ_D, U) together.

    Returns ``(Solution, RefState)``.
    """
    F = np.asarray(loads, float)
    free5 = default_free(balls, F) if free is None else np.asarray(free, bool)
    check_free_loads(F, free5)
    N2 = 2 * balls.n
    xu5, fu5 = load_units(reference_radius(balls))
    xu = np.concatenate([xu5, np.full(N2, 1e-6)])
    ru = np.concatenate([fu5, np.full(N2, 1e-6)])
    F, psi_b, Jr, Jz, batch = broadcast_kinematics(balls, F, cage_angle)
    C = race.matrix(balls.row, psi_b).reshape(batch + (N2, N2))
    def fun(x):
        d, U = x[..., :5], x[..., 5:].reshape(x.shape[:-1] + (balls.n, 2))
        c, D = _contact(balls, d, Jr, Jz, U)
        loads, Kdd = generalised_forces(c, Jr, Jz, stiffness=True)
        q = np.stack([c.Q * c.n_r, c.Q * c.n_z], axis=-1).reshape(x.shape[:-1] + (N2,))
        W = x[..., 5:] - np.einsum("...ij,...j->...i", C, q)
        # ∂q_n/∂δ = D_n [Jr_n; Jz_n]
        Jrz = np.stack([Jr, Jz], axis=-2)  # (..., N, 2, 5)
        dq_dd = np.einsum("...nab,...nbk->...nak", D, Jrz).reshape(x.shape[:-1] + (N2, 5))
        # F = Σ q_n · [Jr; Jz]:  ∂F/∂U_n = −[Jr; Jz]ᵀ D_n
        dF_dU = -np.einsum("...nbk,...nab->...kna", Jrz, D).reshape(x.shape[:-1] + (5, N2))
        dW_dd = -C @ dq_dd
        dW_dU = np.eye(N2) + _times_blockdiag(C, D)
        r = np.concatenate([loads - F, W], axis=-1)
        J = np.concatenate([np.concatenate([Kdd, dF_dU], -1), np.concatenate([dW_dd, dW_dU], -1)], -2)
        return r, J

    tol = rtol * np.linalg.norm(F / fu5, axis=-1) + atol
    x0 = np.zeros(batch + (5 + N2,))
    free_all = np.concatenate([free5, np.ones(N2, bool)])
    x, r, _, it, conv = newton(fun, x0, x_unit=xu, r_unit=ru, tol=tol, free=free_all, max_iter=max_iter)
    d, U = x[..., :5], x[..., 5:].reshape(batch + (balls.n, 2))
    st, _ = _state(balls, psi_b, Jr, Jz, d, U)
    sol = Solution(d, st.loads, st.loads - F, it, conv)
    if check:
        raise_unconverged(sol, F)
    return sol, RefState(st, U, it, conv)


def interpolation_error(balls: BallSet, race: RaceCompliance, cage_angles) -> float:
    """Relative max error of the ball-to-ball compliance interpolated from a grid half as fine.

    Evaluated at ball positions that lie on the fine grid's odd points (where the coarse grid must
    interpolate); the error of the fine grid itself is smaller still (cubic: about 16× for half the step).
    """
    fine = race.matrix(balls.row, balls.azimuth0 + np.asarray(cage_angles)[..., None])
    coarse = race.coarsened().matrix(balls.row, balls.azimuth0 + np.asarray(cage_angles)[..., None])
    return float(np.abs(coarse - fine).max() / np.abs(fine).max())
