"""Flexible model (eqs. 9, 13–19, Fig. 3): compliance fit, solvers, rigid limit, equilibrium."""

import numpy as np
import pytest

from flexbearing.model import (
    FitError, RingModel, ball_set, ball_state, fit_report, fit_ring_model, flexible_state,
    flexible_stiffness, hbu3, shapes, solve_flexible, solve_rigid)

BALLS = ball_set(hbu3())
ROWS = ("outboard", "inboard")
COS36 = np.cos(np.radians(36))


@pytest.fixture(scope="module")
def ring(foundation_u_ref):
    Psi, psi, u = foundation_u_ref
    return fit_ring_model(Psi, psi, u, 10, 12, ROWS, COS36)


def test_projection_recovers_exact_trig_content():
    """A u_ref made of shapes m ≤ 3 with Ψ-dependence of order ≤ 2 is recovered to round-off (eq. 18)."""
    Psi = np.radians(np.arange(0, 360, 5.0))
    psi = np.radians(np.arange(0, 360, 3.0))
    rng = np.random.default_rng(0)
    coef = rng.normal(size=(1, 6, 5)) * 1e-9
    rm0 = RingModel(3, 2, coef, ("r",))
    th = rm0.theta(np.zeros(Psi.size, int), Psi)[:, 0]  # (72, 6): one channel
    u = (th @ shapes(psi, 3).T)[None]
    rm = fit_ring_model(Psi, psi, u, 3, 2, ("r",))
    np.testing.assert_allclose(rm.coef[:, 0], coef, atol=1e-12 * np.abs(coef).max())


def test_fit_converges_in_M_and_K(foundation_u_ref):
    Psi, psi, u = foundation_u_ref
    rep = fit_report(Psi, psi, u, ROWS, COS36, Ms=(1, 2, 4, 6, 10, 20), Ks=(0, 4, 8, 16, 24))
    err = np.array(rep["error"])
    # monotone non-increasing in M (at the highest K) and in K (at the highest M)
    assert np.all(np.diff(err[:, -1]) <= 1e-12)
    assert np.all(np.diff(err[-1, :]) <= 1e-12)
    assert err[0, -1] > 0.5  # one shape order misses most of the local deformation
    # converged: M = 10 → 20 and K = 16 → 24 change the error by < 1 %
    assert err[-2, -1] - err[-1, -1] < 0.01 and err[-1, -2] - err[-1, -1] < 0.01
    # what remains is exactly the uniform expansion (m = 0), which eq. (15) excludes
    u0 = u.mean(axis=-1, keepdims=True)
    assert err[-1, -1] == pytest.approx(np.linalg.norm(u0 * np.ones_like(u)) / np.linalg.norm(u), rel=1e-3)


def test_bad_grids_are_errors(foundation_u_ref):
    Psi, psi, u = foundation_u_ref
    with pytest.raises(FitError, match="profile_azimuth: the Fourier projection"):
        fit_ring_model(Psi, psi**1.01, u, 4, 4, ROWS)
    with pytest.raises(FitError, match="u_ref: expected shape"):
        fit_ring_model(Psi, psi, u[:, :, :-1], 4, 4, ROWS)
    with pytest.raises(FitError, match="M = 60"):
        fit_ring_model(Psi, psi, u, 60, 4, ROWS)
    with pytest.raises(FitError, match="K = 40"):
        fit_ring_model(Psi, psi, u, 4, 40, ROWS)
    with pytest.raises(FitError, match="NaN"):
        fit_ring_model(Psi, psi, np.where(u > u.max() * 0.99, np.nan, u), 4, 4, ROWS)


def test_rigid_limits(ring):
    """M = 0, or a ring 1e9 times stiffer, reproduces the rigid model."""
    d = np.array([10e-6, -3e-6, 4e-6, 2e-4, -1e-4])
    rigid = ball_state(BALLS, d)
    m0 = flexible_state(BALLS, ring.truncated(0, 0), d)
    np.testing.assert_array_equal(m0.state.Q, rigid.Q)
    stiff = RingModel(ring.M, ring.K, ring.coef * 1e-9, ring.rows)
    fs = flexible_state(BALLS, stiff, d)
    np.testing.assert_allclose(fs.state.Q, rigid.Q, rtol=1e-7, atol=1e-6)
    sol0 = solve_rigid(BALLS, [5e3, 0, 0, 0, 0])
    sol, _ = solve_flexible(BALLS, ring.truncated(0, 0), [5e3, 0, 0, 0, 0])
    np.testing.assert_allclose(sol.displacement, sol0.displacement, rtol=1e-10)


def test_fixed_point_and_newton_agree(ring):
    """Where the paper's fixed point converges (a moderately flexible ring) both give the same loads."""
    soft = RingModel(ring.M, ring.K, ring.coef * 0.3, ring.rows)
    d = np.array([[10e-6, 0, 0, 0, 0], [8e-6, -3e-6, 10e-6, 1.5e-3, 2e-4]])
    fp = flexible_state(BALLS, soft, d, method="fixed-point", tol=1e-9, max_iter=500)
    nt = flexible_state(BALLS, soft, d, method="newton", tol=1e-9)
    assert fp.converged.all() and nt.converged.all()
    assert (nt.iterations < fp.iterations).all()
    np.testing.assert_allclose(fp.state.Q, nt.state.Q, atol=1e-7)


def test_newton_converges_where_fixed_point_fails(ring):
    """The fixed point is slow for this ring (56 cycles) and diverges for a twice softer one."""
    d = np.array([10e-6, 0, 0, 0, 0])
    fp = flexible_state(BALLS, ring, d, method="fixed-point", tol=1e-9, max_iter=300)
    nt = flexible_state(BALLS, ring, d, method="newton", tol=1e-9)
    assert nt.converged and nt.iterations < 10
    assert fp.converged and fp.iterations > 5 * nt.iterations
    soft = RingModel(ring.M, ring.K, 2 * ring.coef, ring.rows)
    with np.errstate(all="ignore"):
        fp2 = flexible_state(BALLS, soft, d, method="fixed-point", tol=1e-9, max_iter=300)
    nt2 = flexible_state(BALLS, soft, d, method="newton", tol=1e-9)
    assert not fp2.converged and nt2.converged


def test_flexible_inverse_equilibrium(ring):
    F = np.array([[5e3, 0, 0, 0, 0], [4.9e3, 0, 5.1e3, 1.5e3, 0], [4.9e3, -700, -2e3, -100, -1e3]])
    sol, fs = solve_flexible(BALLS, ring, F)
    assert sol.converged.all()
    np.testing.assert_allclose(fs.state.loads, F, atol=1e-9 * np.abs(F).max())
    # the modal equation holds at the solution
    th = ring.theta(BALLS.row, fs.state.azimuth)[..., 0, :]  # the paper's single radial channel
    c = np.einsum("...nj,...n->...j", th, fs.state.Q_r)
    np.testing.assert_allclose(fs.modal, c, atol=1e-12)


def test_flexible_lowers_the_radial_peak(ring):
    """Ovalisation spreads the load zone (paper §4.2.1): flexible peak below the rigid peak."""
    q_rigid = ball_state(BALLS, solve_rigid(BALLS, [5e3, 0, 0, 0, 0]).displacement).Q
    _, fs = solve_flexible(BALLS, ring, [5e3, 0, 0, 0, 0])
    assert fs.state.Q.max() < q_rigid.max()
    assert fs.state.Q.sum() == pytest.approx(q_rigid.sum(), rel=0.1)


def test_flexible_stiffness_fd(ring):
    d = np.array([12e-6, -4e-6, 6e-6, 2e-4, -1e-4])
    _, K = flexible_stiffness(BALLS, ring, d, tol=1e-13)
    h = np.array([1e-10] * 3 + [3e-9] * 2)
    Kfd = np.zeros((5, 5))
    for j in range(5):
        e = np.zeros(5)
        e[j] = h[j]
        Kfd[:, j] = (flexible_state(BALLS, ring, d + e, tol=1e-13).state.loads
                     - flexible_state(BALLS, ring, d - e, tol=1e-13).state.loads) / (2 * h[j])
    assert np.abs(K - Kfd).max() < 1e-6 * np.abs(K).max()


def test_batched_flexible_matches_single(ring):
    rng = np.random.default_rng(2)
    d = rng.normal(size=(3, 5)) * np.array([8e-6, 8e-6, 8e-6, 3e-4, 3e-4])
    cage = rng.uniform(0, 0.4, 3)
    fs = flexible_state(BALLS, ring, d, cage)
    for i in range(3):
        one = flexible_state(BALLS, ring, d[i], cage[i])
        np.testing.assert_allclose(fs.state.Q[i], one.state.Q, rtol=1e-12, atol=1e-9)


def test_hbu3_fixed_point_diverges_newton_converges():
    """With the shipped HBU3 ring the paper's fixed point diverges (docs/model.md); Newton converges
    in a few iterations, and both agree where the fixed point converges (the ring half as compliant)."""
    from flexbearing.replay import default_ring_model

    ring = default_ring_model().truncated(6)
    d = solve_rigid(BALLS, [5e3, -700, 1e3, 200, 900]).displacement
    nt = flexible_state(BALLS, ring, d)
    assert nt.converged and nt.iterations <= 8
    fp = flexible_state(BALLS, ring, d, method="fixed-point", tol=1e-6, max_iter=200)
    assert not fp.converged
    half = RingModel(ring.M, ring.K, 0.5 * ring.coef, ring.rows, ring.channels, ring.m0, ring.drive)
    fp = flexible_state(BALLS, half, d, method="fixed-point", tol=1e-9, max_iter=500)
    nt = flexible_state(BALLS, half, d, tol=1e-9)
    assert fp.converged
    np.testing.assert_allclose(fp.state.Q, nt.state.Q, atol=1e-6)
