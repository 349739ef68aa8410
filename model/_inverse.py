"""Loads to displacement: damped Newton solve of the bearing equilibrium (inverse of eq. 12).

Solves ``F(δ_D) = F_ext`` for the inner-ring displacement δ_D, where F is the bearing-load function of
the rigid (eqs. 1–12) or flexible (eqs. 9, 13, 19) model, using its analytic Jacobian (the bearing
stiffness). The unknowns are scaled (translations in µm, rotations in µm per reference radius) and so are
the residuals (forces in N, moments per reference radius), so one tolerance serves all five equations.

Damping: each Newton step is halved until the scaled residual norm decreases (Armijo backtracking);
where the stiffness is singular or nearly so (an unloaded bearing, a bearing with clearance, a row
lifting off) a Levenberg–Marquardt term ``λ diag(K)`` is added. Everything is batched over the leading
axes of ``F_ext``; each problem converges and stops on its own.

Start inside a clearance dead zone: with clearance (a deep-groove row under axial load, a radial clearance
larger than Newton's 50 µm step limit, an axially loose double row) no ball touches at δ = 0, the residual
is flat there and Newton cannot leave it. :func:`clearance_start` computes the start from the rigid
clearance geometry instead: it moves the inner ring along the load direction (steepest descent of the
contact energy in scaled units) to where the load carried along that direction equals the requested one,
i.e. past the displacement at which the most loaded ball first touches by its Hertz approach. The contact
energy Σ (2/5) K_n max(|d| − A, 0)^{5/2} is convex in δ_D, so the load along that ray grows monotonically
and the 1-D root is unique. Contacts that would be reached only on the opposite groove flank of an angular
contact row (the contact angle changing sign through the unloaded torus) or beyond |α| = 90° do not count:
that "equilibrium" is not a bearing (an axial load against the only row stays an error). :func:`solve` uses
it when given ``geometry`` and no ``x0``.

Reduced DOF sets (documented in docs/model.md): the ``free`` mask fixes DOFs at zero. By default a
single-row bearing has its tilts fixed (a single row is not a moment bearing in this model) and a single
deep-groove row (zero contact angle) also has δz fixed unless an axial load is asked for; a nonzero
load on a fixed DOF is an error, never a silent wrong answer. What the balls transmit on a fixed DOF (e.g.
the moment of a single angular-contact row under a radial load, its tilt held at zero) is not a residual
of the solve but the reaction of that constraint (the mounting); reports give it as such.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

from ._bearing import BallSet
from ._rigid import kinematics


class EquilibriumError(RuntimeError):
    """The bearing cannot reach equilibrium under the requested loads."""


class Solution(NamedTuple):
    """Result of an inverse solve (leading axes as the loads)."""

    #: Displacement δ_D (δx, δy, δz, γx, γy), (..., 5) [m, rad].
    displacement: np.ndarray
    #: Loads reproduced by the model at the solution, (..., 5) [N, N m].
    loads: np.ndarray
    #: Residual loads − requested loads, (..., 5) [N, N m].
    residual: np.ndarray
    #: Newton iterations used, (...) [-].
    iterations: np.ndarray
    #: Converged to the tolerance, (...) [bool].
    converged: np.ndarray


def default_free(balls: BallSet, loads) -> np.ndarray:
    """The default free-DOF mask (5,) for ``loads`` (…, 5); see the module docstring."""
    b = balls.bearing
    free = np.ones(5, dtype=bool)
    loads = np.asarray(loads, dtype=float)
    if len(b.rows) == 1:
        free[3:] = False
        r = b.rows[0]
        if r.inner_groove_center_z == r.outer_groove_center_z and b.axial_interference == 0.0:
            if not np.any(loads[..., 2] != 0.0):
                free[2] = False
    return free


def reference_radius(balls: BallSet) -> float:
    """Pitch radius used to scale rotations and moments [m]."""
    return float(np.mean([r.pitch_diameter for r in balls.bearing.rows]) / 2.0)


def newton(
    fun: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    x0,
    *,
    x_unit,
    r_unit,
    tol,
    free=None,
    max_iter: int = 100,
    max_step: float = 50.0,
):
    """Batched damped Newton solve of ``fun(x)[0] = 0``.

    ``fun`` maps x (..., n) to the residual (..., n) and its Jacobian (..., n, n) in physical units;
    ``x_unit`` (n,) and ``r_unit`` (n,) scale unknowns and residuals to comparable numbers; ``tol`` (...)
    bounds the scaled residual norm. Returns ``(x, r, J, iterations, converged)``. Each step is limited to
    ``max_step`` scaled units and backtracked until the scaled residual norm decreases; a
    Levenberg–Marquardt term is added where the Jacobian is (nearly) singular.
    """
    x = np.array(x0, dtype=float)
    batch = x.shape[:-1]
    n = x.shape[-1]
    free = np.ones(n, bool) if free is None else np.asarray(free, bool)
    fi = np.flatnonzero(free)
    xu = np.asarray(x_unit, float)
    ru = np.asarray(r_unit, float)
    tol = np.broadcast_to(np.asarray(tol, float), batch)

    def scaled(xx):
        r, J = fun(xx)
        return r, J, (r / ru)[..., fi]

    r, J, rs = scaled(x)
    norm = np.linalg.norm(rs, axis=-1)
    it = np.zeros(batch, dtype=int)
    done = norm <= tol
    lam = np.zeros(batch)
    eye = np.eye(fi.size)
    for _ in range(max_iter):
        if np.all(done):
            break
        Js = (J / ru[:, None] * xu[None, :])[..., fi[:, None], fi[None, :]]
        diag = np.abs(np.diagonal(Js, axis1=-2, axis2=-1))
        dmax = np.max(diag, axis=-1, keepdims=True)
        reg = np.maximum(lam[..., None] * diag, 1e-10 * np.maximum(dmax, 1e-30)) + np.where(dmax > 0, 0.0, 1.0)
        step = -np.linalg.solve(Js + reg[..., None] * eye, rs[..., None])[..., 0]
        smax = np.max(np.abs(step), axis=-1, keepdims=True)
        step = step * np.minimum(1.0, max_step / np.maximum(smax, 1e-300))
        t = np.ones(batch)
        accepted = done.copy()
        x_new = x.copy()
        for _ls in range(30):
            trial = x.copy()
            trial[..., fi] = x[..., fi] + (t[..., None] * step) * xu[fi]
            r2, J2, rs2 = scaled(trial)
            n2 = np.linalg.norm(rs2, axis=-1)
            ok = ~accepted & np.isfinite(n2) & (n2 <= (1.0 - 1e-4 * t) * norm)
            x_new[ok] = trial[ok]
            r[ok], J[ok], rs[ok] = r2[ok], J2[ok], rs2[ok]
            norm = np.where(ok, n2, norm)
            accepted |= ok
            if np.all(accepted):
                break
            t = np.where(accepted, t, 0.5 * t)
        lam = np.where(~accepted, np.maximum(10.0 * lam, 1e-6), 0.3 * lam)
        x = x_new
        it = it + (~done)
        done = done | (norm <= tol)
        if np.all(done | (lam > 1e8)):
            break
    return x, r, J, it, norm <= tol


def load_units(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Scaling of δ_D (µm, µm per radius) and of the loads (N, N per radius)."""
    return (np.array([1e-6, 1e-6, 1e-6, 1e-6 / radius, 1e-6 / radius]),
            np.array([1.0, 1.0, 1.0, radius, radius]))


def check_free_loads(loads, free, names=("Fx", "Fy", "Fz", "Mx", "My")) -> None:
    """A nonzero load on a fixed DOF is an :class:`EquilibriumError`."""
    F = np.asarray(loads, dtype=float)
    if np.any(F[..., ~free] != 0.0):
        bad = [names[i] for i in np.flatnonzero(~free) if np.any(F[..., i] != 0.0)]
        raise EquilibriumError(
            f"loads {', '.join(bad)} act on DOFs this bearing cannot carry in this model "
            "(fixed in the reduced DOF set)")


def solve(
    evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    loads,
    *,
    radius: float,
    free=None,
    x0=None,
    geometry=None,
    rtol: float = 1e-11,
    atol: float = 1e-9,
    max_iter: int = 100,
) -> Solution:
    """Damped Newton solve of ``evaluate(δ)[0] = loads`` (see :func:`newton`).

    Parameters
    ----------
    evaluate : δ (..., 5) → (loads (..., 5) [N, N m], stiffness (..., 5, 5)).
    loads : requested external loads (..., 5) [N, N, N, N m, N m].
    radius : reference radius for scaling rotations and moments [m].
    free : (5,) bool mask of the free DOFs (others stay at x0, default zero).
    x0 : starting displacement (..., 5) [m, rad]; default zero displacement, or with ``geometry`` the
        rigid clearance geometry's start (:func:`clearance_start`).
    geometry : the :class:`BallSet` of ``evaluate`` (or ``(balls, cage_angle)``): without ``x0``, start from
        its rigid clearance geometry, so that a bearing with clearance finds its equilibrium. Only the start
        depends on it.
    rtol, atol : convergence when |residual|_scaled <= rtol |loads|_scaled + atol [N].
    max_iter : Newton iterations at most.
    """
    F = np.asarray(loads, dtype=float)
    batch = F.shape[:-1]
    free = np.ones(5, bool) if free is None else np.asarray(free, bool)
    check_free_loads(F, free)
    xu, fu = load_units(radius)
    if x0 is None and geometry is not None:
        balls, cage = geometry if isinstance(geometry, tuple) else (geometry, 0.0)
        x0 = clearance_start(balls, F, free, cage)
    x = np.zeros(batch + (5,)) if x0 is None else np.array(np.broadcast_to(x0, batch + (5,)), dtype=float)

    def fun(d):
        out, K = evaluate(d)
        return out - F, K

    tol = rtol * np.linalg.norm(F / fu, axis=-1) + atol
    x, r, _, it, conv = newton(fun, x, x_unit=xu, r_unit=fu, tol=tol, free=free, max_iter=max_iter)
    # converged means the final residual meets the tolerance (on the free DOFs: the others are reactions)
    conv = conv & within_tolerance(r, F, free, radius, rtol, atol)
    return Solution(x, r + F, r, it, conv)


def raise_unconverged(sol: Solution, loads) -> None:
    """Raise :class:`EquilibriumError` naming the worst unconverged load case of ``sol``."""
    bad = ~np.asarray(sol.converged)
    if not np.any(bad):
        return
    F = np.asarray(loads, dtype=float)
    res = np.broadcast_to(sol.residual, np.broadcast_shapes(F.shape, sol.residual.shape))
    idx = np.unravel_index(np.argmax(np.where(bad, np.abs(res).max(axis=-1), -1.0)), bad.shape)
    f = np.broadcast_to(F, res.shape)[idx]
    r = res[idx]
    names = ("Fx", "Fy", "Fz", "Mx", "My")
    carried = np.broadcast_to(sol.loads, res.shape)[idx]
    why = ("the bearing cannot carry this load (e.g. an axial load against the only row, or a moment on a "
           "single row)")
    if not np.any(carried != 0.0):
        why += ("; no ball carries load at the last iterate (a clearance dead zone: without a start, "
                "solve_rigid(..., geometry=balls) starts from the clearance geometry)")
    raise EquilibriumError(
        f"no equilibrium found for loads ({', '.join(f'{n}={v:g}' for n, v in zip(names, f))}) "
        f"after {int(np.asarray(sol.iterations)[idx])} iterations: residual "
        f"({', '.join(f'{n}={v:.3g}' for n, v in zip(names, r))}); {why}")


def within_tolerance(residual, loads, free, radius: float, rtol: float = 1e-11, atol: float = 1e-9) -> np.ndarray:
    """Whether the residual on the free DOFs meets :func:`solve`'s tolerance, |r|_scaled <= rtol |F|_scaled +
    atol, and is finite (...): the check a report makes itself rather than trusting a flag."""
    _, fu = load_units(radius)
    free = np.asarray(free, bool)
    r = np.asarray(residual, float) / fu
    F = np.asarray(loads, float) / fu
    norm = np.linalg.norm(np.where(free, r, 0.0), axis=-1)
    return np.isfinite(norm) & (norm <= rtol * np.linalg.norm(F, axis=-1) + atol)


def _ray(balls: BallSet, d0r, d0z, ar, az, t, sign0):
    """Load carried along the ray and its validity at ray parameter ``t`` (...) [µm of scaled travel].

    Returns ``(g, k, valid)``: g = Σ Q n·a (generalised force along the ray direction), k = dg/dt, and
    whether every loaded contact lies on the row's own flank with |α| < 90° (see the module docstring).
    """
    dr = d0r + t[..., None] * ar
    dz = d0z + t[..., None] * az
    s = np.hypot(dr, dz)
    dn = s - balls.A
    pos = np.maximum(dn, 0.0)
    root = np.sqrt(pos)
    Q = balls.K_n * pos * root
    with np.errstate(invalid="ignore", divide="ignore"):
        nr, nz = np.where(s > 0, dr / s, 1.0), np.where(s > 0, dz / s, 0.0)
    na = nr * ar + nz * az
    ta = -nz * ar + nr * az
    g = np.sum(Q * na, axis=-1)
    k = np.sum(1.5 * balls.K_n * root * na**2 + np.where(s > 0, Q / np.where(s > 0, s, 1.0), 0.0) * ta**2, axis=-1)
    loaded = dn > 0
    bad = loaded & ((nr <= 0.0) | (sign0 * nz < 0.0))
    return g, k, ~np.any(bad, axis=-1)


def clearance_start(balls: BallSet, loads, free=None, cage_angle=0.0, *, max_step: float = 50.0) -> np.ndarray:
    """Starting displacement (..., 5) from the rigid clearance geometry (module docstring) [m, rad].

    Along the direction v of the load in scaled units (µm and µm per reference radius; v ∝ F/f_u · x_u
    on the free DOFs: the steepest descent of the contact energy minus the work of the loads), the start is
    t·v with t the root of vᵀF(t v) = vᵀF_ext: beyond the rigid displacement that closes the clearance of the
    most loaded ball by the Hertz approach that carries the load along v. It is used only where Newton
    could not leave δ = 0: the load the balls carry along v at δ = 0 is short of the requested one by more
    than the stiffness there times Newton's step limit ``max_step`` (in scaled units). Elsewhere, and where
    no valid contact closes along v (an axial load against the only angular-contact row), the start is 0.
    """
    F = np.asarray(loads, dtype=float)
    batch = F.shape[:-1]
    free = default_free(balls, F) if free is None else np.asarray(free, bool)
    xu, fu = load_units(reference_radius(balls))
    w = np.where(free, F / fu, 0.0)
    nrm = np.linalg.norm(w, axis=-1, keepdims=True)
    e = np.where(nrm > 0, w / np.where(nrm > 0, nrm, 1.0), 0.0)
    v = e * xu                                                     # physical displacement per scaled unit
    _, Jr, Jz = kinematics(balls, cage_angle)
    ar = np.einsum("...nk,...k->...n", Jr, v)
    az = np.einsum("...nk,...k->...n", Jz, v)
    shape = np.broadcast_shapes(ar.shape, (balls.n,))
    ar, az = np.broadcast_to(ar, shape), np.broadcast_to(az, shape)
    batch = shape[:-1]
    target = np.broadcast_to(np.einsum("...k,...k->...", v, F), batch)
    d0r, d0z = balls.R_i - balls.R_o, balls.z_i - balls.z_o
    sign0 = np.concatenate([np.full(r.n_balls, np.sign(round(math.sin(r.free_contact_angle), 12)))
                            for r in balls.bearing.rows])
    zero = np.zeros(batch)
    g0, k0, _ = _ray(balls, d0r, d0z, ar, az, zero, sign0)
    need = (target > 0) & (g0 - target + k0 * max_step < 0)
    x0 = np.zeros(batch + (5,))
    if not np.any(need):
        return x0
    # bracket: grow the travel geometrically from 1 nm until the load along v is reached
    lo, hi = zero.copy(), np.full(batch, 1e-3)
    found = np.zeros(batch, bool)
    for _ in range(40):                                            # 1e-3 µm · 2^40 ≈ 1 km: beyond any bearing
        g, _, ok = _ray(balls, d0r, d0z, ar, az, hi, sign0)
        reached = need & ~found & ((g >= target) | ~ok)
        found |= reached
        grow = need & ~found
        lo = np.where(grow, hi, lo)
        hi = np.where(grow, 2.0 * hi, hi)
        if not np.any(grow):
            break
    # bisection to the first point where the load along v is reached on valid contacts
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        g, _, ok = _ray(balls, d0r, d0z, ar, az, mid, sign0)
        up = (g >= target) | ~ok
        hi = np.where(found & up, mid, hi)
        lo = np.where(found & ~up, mid, lo)
        if np.all(~found | (hi - lo <= 1e-9 * hi)):
            break
    g, _, ok = _ray(balls, d0r, d0z, ar, az, hi, sign0)
    use = need & found & ok & (g >= target)
    return np.where(use[..., None], hi[..., None] * v, x0)
