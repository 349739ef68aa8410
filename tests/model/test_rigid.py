"""Rigid 5-DOF model (eqs. 1–12) and its inverse: published numbers, equilibrium, symmetry, Jacobian."""

import numpy as np
import pytest

from flexbearing.model import (
    Bearing,
    EquilibriumError,
    Material,
    ball_set,
    ball_state,
    capacity,
    hbu3,
    row_from_catalogue,
    solve_rigid,
)

HBU3 = ball_set(hbu3())

# Load cases of the paper: Table 3 (radial), Table 4 (combined), Tables 6 and 7 (rig cases).
TABLE3 = [[F, 0, 0, 0, 0] for F in (3e3, 4e3, 5e3, 6e3)]
TABLE4 = [[4.9e3, 0, 5.1e3, 1.5e3, 0], [5.0e3, 0, 2.9e3, 0.9e3, 0],
          [5.0e3, 0, -2.9e3, -0.9e3, 0], [4.9e3, 0, -5.1e3, -1.5e3, 0]]
TABLE67 = [[4.9e3, -0.7e3, 0.0, -0.1e3, 0.9e3], [4.9e3, -0.7e3, -2.0e3, -0.1e3, -1.0e3]]


def _harris_209(clearance=0.0):
    m = Material(207.5e9, 0.3)
    row = row_from_catalogue("209", 9, 12.7e-3, 65e-3, 0.52, 0.52, 0.0, clearance)
    return ball_set(Bearing("209", (row,), m, m, m))


def test_harris_209_zero_clearance():
    """Physics notes: δ_r ≈ 51.5 µm, Q_max ≈ 4337 N, Stribeck 4.37 F_r/Z = 4321 N."""
    b = _harris_209()
    sol = solve_rigid(b, [8900.0, 0, 0, 0, 0])
    q = ball_state(b, sol.displacement).Q
    assert sol.displacement[0] == pytest.approx(51.5e-6, rel=2e-3)
    assert q.max() == pytest.approx(4337.0, rel=1e-3)
    assert q.max() == pytest.approx(4.37 * 8900 / 9, rel=5e-3)
    assert not sol.displacement[2:].any()  # reduced DOF set: δz, γ fixed for one deep-groove row


def test_harris_209_clearance():
    b = _harris_209(0.015e-3)
    q = ball_state(b, solve_rigid(b, [8900.0, 0, 0, 0, 0]).displacement).Q
    assert q.max() == pytest.approx(4527.0, rel=1e-3)


def test_preload_state():
    """30 µm interference as 15 µm per row: 37.6° and ≈ 404 N per ball, zero net load (documented)."""
    st = ball_state(HBU3, np.zeros(5))
    np.testing.assert_allclose(st.Q, st.Q[0], rtol=1e-12)
    assert st.Q[0] == pytest.approx(404.3, abs=0.5)
    assert np.degrees(np.abs(st.alpha)) == pytest.approx(37.596, abs=1e-3)
    np.testing.assert_allclose(st.loads, 0.0, atol=1e-9)


@pytest.mark.parametrize("F", TABLE3 + TABLE4 + TABLE67)
def test_inverse_equilibrium_paper_cases(F):
    sol = solve_rigid(HBU3, F)
    assert sol.converged
    scale = np.array([1, 1, 1, 1 / 0.033, 1 / 0.033])
    assert np.linalg.norm(sol.residual * scale) <= 1e-9 * np.linalg.norm(np.array(F) * scale)
    st = ball_state(HBU3, sol.displacement)
    np.testing.assert_allclose(st.loads, F, rtol=0, atol=1e-9 * np.abs(F).max())


def test_inverse_rig_range_batched():
    """Random loads over the Table 5 range (±15 kN, ±5 kNm), batched, from zero displacement."""
    rng = np.random.default_rng(7)
    F = rng.uniform(-1, 1, (200, 5)) * np.array([15e3, 15e3, 15e3, 5e3, 5e3])
    sol = solve_rigid(HBU3, F)
    assert sol.converged.all()
    rel = np.abs(sol.residual).max(axis=-1) / np.abs(F).max(axis=-1)
    assert rel.max() < 1e-9
    assert sol.iterations.max() < 40


def test_radial_symmetry_rows_equal():
    st = ball_state(HBU3, solve_rigid(HBU3, [5e3, 0, 0, 0, 0]).displacement)
    q_out, q_in = HBU3.split(st.Q)
    np.testing.assert_allclose(q_out, q_in, rtol=1e-9)
    a_out, a_in = HBU3.split(st.alpha)
    np.testing.assert_allclose(a_out, -a_in, rtol=1e-9)


@pytest.mark.parametrize("angle", [0.3, 1.1, 2.0 * np.pi / 15 * 4])
def test_rotated_radial_load(angle):
    """A radial load rotated by θ with the cage rotated by θ gives the same element loads."""
    base = ball_state(HBU3, solve_rigid(HBU3, [5e3, 0, 0, 0, 0]).displacement).Q
    F = [5e3 * np.cos(angle), 5e3 * np.sin(angle), 0, 0, 0]
    rot = ball_state(HBU3, solve_rigid(HBU3, F, cage_angle=angle).displacement, angle).Q
    np.testing.assert_allclose(rot, base, rtol=1e-8, atol=1e-8)
    # Rotated by whole ball spacings without moving the cage: the distribution is permuted.
    if np.isclose(angle % (2 * np.pi / 15), 0.0):
        fixed = ball_state(HBU3, solve_rigid(HBU3, F).displacement).Q
        np.testing.assert_allclose(np.roll(fixed[:15], -4), base[:15], rtol=1e-8)


def test_no_tensile_element_loads():
    rng = np.random.default_rng(3)
    d = rng.normal(size=(500, 5)) * np.array([30e-6, 30e-6, 30e-6, 1e-3, 1e-3])
    st = ball_state(HBU3, d)
    assert (st.Q >= 0).all()
    assert (st.Q[st.delta_n <= 0] == 0).all()
    assert (st.Q[st.delta_n > 0] > 0).all()


def test_stiffness_matches_finite_differences():
    rng = np.random.default_rng(11)
    for _ in range(5):
        d = rng.normal(size=5) * np.array([15e-6, 15e-6, 15e-6, 5e-4, 5e-4])
        _, K = ball_state(HBU3, d, stiffness=True)
        Kfd = np.zeros((5, 5))
        h = np.array([1e-10, 1e-10, 1e-10, 3e-9, 3e-9])
        for j in range(5):
            e = np.zeros(5)
            e[j] = h[j]
            Kfd[:, j] = (ball_state(HBU3, d + e).loads - ball_state(HBU3, d - e).loads) / (2 * h[j])
        scale = np.abs(K).max()
        assert np.abs(K - Kfd).max() < 1e-6 * scale
        np.testing.assert_allclose(K, K.T, atol=1e-12 * scale)


def test_batched_equals_loop():
    rng = np.random.default_rng(5)
    d = rng.normal(size=(4, 3, 5)) * 1e-5
    cage = rng.uniform(0, 1, (4, 3, 2))
    st, K = ball_state(HBU3, d, cage, stiffness=True)
    assert st.Q.shape == (4, 3, 30) and K.shape == (4, 3, 5, 5)
    for i in range(4):
        for j in range(3):
            s1, K1 = ball_state(HBU3, d[i, j], cage[i, j], stiffness=True)
            np.testing.assert_allclose(st.Q[i, j], s1.Q, rtol=1e-14)
            np.testing.assert_allclose(K[i, j], K1, rtol=1e-13)


@pytest.mark.parametrize("F,peak", [(3e3, 681.5), (4e3, 786.0), (5e3, 897.5), (6e3, 1017.1)])
def test_hbu3_radial_peak_loads(F, peak):
    """Peak ball load of the rigid HBU3 (docs/model.md); the paper's BEAST shows ≈ 800 N at 5 kN."""
    st = ball_state(HBU3, solve_rigid(HBU3, [F, 0, 0, 0, 0]).displacement)
    assert st.Q.max() == pytest.approx(peak, abs=1.0)
    if F == 5e3:
        assert 800 < st.Q.max() < 900


def test_pure_moment_vector_form():
    """Notes: pure Mx = 1.5 kNm, exact vector form: peak ≈ 7.3 kN, tilt ≈ 2.4 mrad."""
    sol = solve_rigid(HBU3, [0, 0, 0, 1.5e3, 0])
    st = ball_state(HBU3, sol.displacement)
    assert st.Q.max() == pytest.approx(7.3e3, rel=0.02)
    assert sol.displacement[3] == pytest.approx(2.4e-3, rel=0.02)
    # right-hand rule: +Mx tilts the ring positively about x
    assert sol.displacement[3] > 0


def test_capacity_limits():
    ok = ball_state(HBU3, solve_rigid(HBU3, TABLE4[0]).displacement)
    cap = capacity(HBU3, ok)
    assert cap.ok and 3.0e9 < cap.max_pressure < 4.2e9
    big = ball_state(HBU3, solve_rigid(HBU3, [15e3, 15e3, 15e3, 5e3, 5e3]).displacement)
    cap = capacity(HBU3, big)
    assert not cap.ok and cap.max_pressure > 4.2e9


def test_no_equilibrium_is_an_error():
    row = row_from_catalogue("ac", 12, 10e-3, 50e-3, 0.52, 0.53, 0.7)
    b = ball_set(Bearing("ac", (row,)))
    assert solve_rigid(b, [0, 0, 1000, 0, 0]).converged
    with pytest.raises(EquilibriumError, match="Fz=-1000"):
        solve_rigid(b, [0, 0, -1000, 0, 0])
    with pytest.raises(EquilibriumError, match="Mx"):
        solve_rigid(b, [0, 0, 1000, 50, 0])
