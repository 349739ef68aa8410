"""The inverse from inside a clearance dead zone (issue 17 item 7): Harris's deep-groove 209 with diametral
clearance under radial and axial load, checked for equilibrium, against closed-form ball-load sums that do
not use the solver, and against the physics notes' numbers.

209 (physics notes): Z = 9, D = 12.7 mm, d_m = 65 mm, f_i = f_o = 0.52, E = 207.5 GPa, one ball at ψ = 0.
A = (f_i + f_o − 1) D = 0.508 mm. A deep-groove row's rigid geometry: ball n at ψ_n = 2πn/Z approaches by
δ_n = δ_r cos ψ_n − P_d/2 under a radial shift δ_r; under an axial shift δ_z every ball has
s = √((A − P_d/2)² + δ_z²), δ_n = s − A, sin α = δ_z / s, and the free contact angle (first touch) is
cos α_f = 1 − P_d / (2A).
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexbearing.model import Bearing, EquilibriumError, Material, ball_set, ball_state, row_from_catalogue, solve_rigid
from flexbearing.replay.cli import main

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"
Z, D, DM, F = 9, 12.7e-3, 65e-3, 0.52
A = (2 * F - 1) * D


def _b209(pd):
    m = Material(207.5e9, 0.3)
    return ball_set(Bearing("209", (row_from_catalogue("209", Z, D, DM, F, F, 0.0, pd),), m, m, m))


def _bisect(f, lo, hi, n=200):
    """Root of the increasing f in [lo, hi] by bisection (no solver of the package involved)."""
    for _ in range(n):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def _radial_closed_form(Kn, pd, Fr, cage=0.0):
    """δ_r and the ball loads from Σ K_n (δ_r cos ψ − P_d/2)₊^1.5 cos ψ = F_r (Harris's radial load zone)."""
    psi = cage + 2 * np.pi * np.arange(Z) / Z

    def q(dr):
        return Kn * np.maximum(dr * np.cos(psi) - pd / 2, 0.0) ** 1.5

    dr = _bisect(lambda dr: np.sum(q(dr) * np.cos(psi)) - Fr, 0.0, 1e-3)
    return dr, q(dr)


def _axial_closed_form(Kn, pd, Fa):
    """δ_z and the common contact angle from Z K_n (s − A)₊^1.5 sin α = F_a."""
    s0 = A - pd / 2

    def fz(dz):
        s = math.hypot(s0, dz)
        return Z * Kn * max(s - A, 0.0) ** 1.5 * dz / s - Fa

    dz = _bisect(fz, 0.0, 2e-3)
    return dz, math.atan2(dz, s0)


def _solve(b, loads, cage=0.0):
    sol = solve_rigid(b, loads, cage, geometry=(b, cage))
    return sol, ball_state(b, sol.displacement, cage)


def test_axial_load_with_clearance_was_a_dead_zone():
    """From δ = 0 no ball touches, the residual is flat and Newton's first steps (50 µm at most) do not
    reach the 86.97 µm of axial play: this is why the start matters."""
    b = _b209(0.015e-3)
    with pytest.raises(EquilibriumError, match="no ball carries load"):
        solve_rigid(b, [0, 0, 1000.0, 0, 0], x0=np.zeros(5))
    play = math.sqrt(A**2 - (A - 0.015e-3 / 2) ** 2)
    assert play == pytest.approx(86.97e-6, abs=0.01e-6)


@pytest.mark.parametrize("pd", [0.015e-3, 0.05e-3, 0.1e-3])
@pytest.mark.parametrize("Fa", [100.0, 1000.0, 5000.0])
def test_deep_groove_with_clearance_under_axial_load(pd, Fa):
    b = _b209(pd)
    sol, st = _solve(b, [0, 0, Fa, 0, 0])
    assert sol.converged
    np.testing.assert_allclose(sol.residual[:3], 0.0, atol=1e-6)          # N
    dz, alpha = _axial_closed_form(float(b.K_n[0]), pd, Fa)
    assert sol.displacement[2] == pytest.approx(dz, rel=1e-7)
    np.testing.assert_allclose(st.alpha, alpha, atol=1e-9)                 # rad, every ball alike
    np.testing.assert_allclose(st.Q, Fa / (Z * math.sin(alpha)), rtol=1e-7)
    # the loaded contact angle exceeds the free one, cos α_f = 1 − P_d / (2 (f_i + f_o − 1) D)
    alpha_f = math.acos(1 - pd / (2 * A))
    assert alpha > alpha_f


def test_axial_contact_angle_tends_to_the_free_one_at_small_load():
    """With 0.015 mm clearance α_f = 9.858°; at 1 N the Hertz approach adds 0.09° (9.951°), at 1 kN the
    angle is 15.295° (δz = 136.87 µm against 86.97 µm of play)."""
    b = _b209(0.015e-3)
    alpha_f = math.degrees(math.acos(1 - 0.015e-3 / (2 * A)))
    assert alpha_f == pytest.approx(9.858, abs=1e-3)
    a1 = math.degrees(_solve(b, [0, 0, 1.0, 0, 0])[1].alpha[0])
    sol, st = _solve(b, [0, 0, 1000.0, 0, 0])
    assert alpha_f < a1 < alpha_f + 0.1
    assert a1 == pytest.approx(9.951, abs=1e-3)
    assert math.degrees(st.alpha[0]) == pytest.approx(15.295, abs=1e-3)
    assert sol.displacement[2] == pytest.approx(136.87e-6, abs=0.01e-6)


@pytest.mark.parametrize("pd", [0.0, 0.015e-3, 0.05e-3, 0.1e-3, 0.2e-3])
def test_radial_load_with_clearance_matches_the_load_zone_sum(pd):
    b = _b209(pd)
    sol, st = _solve(b, [8900.0, 0, 0, 0, 0])
    assert sol.converged
    assert abs(sol.residual[0]) < 1e-6 and abs(sol.residual[1]) < 1e-6   # N
    dr, q = _radial_closed_form(float(b.K_n[0]), pd, 8900.0)
    assert sol.displacement[0] == pytest.approx(dr, rel=1e-7)
    np.testing.assert_allclose(st.Q, q, rtol=1e-6, atol=1e-6)


def test_physics_notes_209_numbers_and_the_clearance_trend():
    """Physics notes: zero clearance δ_r ≈ 51.5 µm, Q_max ≈ 4337 N; 0.015 mm: Q_max ≈ 4527 N (rel 1e-3).
    More clearance: fewer loaded balls, higher Q_max (5 loaded at 0, 3 at 0.1 mm: δ_r cos ψ > P_d/2 only
    for |ψ| < 62.8°); 0.1 mm radial clearance: δ_r = 109.36 µm, Q_max = 5369 N (the load-zone sum)."""
    out = {}
    for pd in (0.0, 0.015e-3, 0.05e-3, 0.1e-3):
        sol, st = _solve(_b209(pd), [8900.0, 0, 0, 0, 0])
        out[pd] = (sol.displacement[0], st.Q.max(), int(np.sum(st.Q > 0)))
    assert out[0.0][0] == pytest.approx(51.5e-6, rel=2e-3)
    assert out[0.0][1] == pytest.approx(4337.0, rel=1e-3)
    assert out[0.015e-3][1] == pytest.approx(4527.0, rel=1e-3)
    assert out[0.1e-3][0] == pytest.approx(109.36e-6, rel=1e-3)
    assert out[0.1e-3][1] == pytest.approx(5369.0, rel=1e-3)
    qmax = [v[1] for v in out.values()]
    loaded = [v[2] for v in out.values()]
    assert all(a < b for a, b in zip(qmax, qmax[1:]))
    assert all(a >= b for a, b in zip(loaded, loaded[1:])) and loaded[0] == 5 and loaded[-1] == 3


def test_clearance_to_zero_tends_to_the_zero_clearance_solution():
    ref, st0 = _solve(_b209(0.0), [8900.0, 0, 0, 0, 0])
    for pd, tol in ((1e-6, 2e-2), (1e-8, 2e-4), (1e-10, 2e-6)):
        sol, st = _solve(_b209(pd), [8900.0, 0, 0, 0, 0])
        # δ_r moves by about P_d/2 plus a little; Q_max by a comparable relative amount
        assert sol.displacement[0] == pytest.approx(ref.displacement[0], rel=tol)
        assert st.Q.max() == pytest.approx(st0.Q.max(), rel=tol)


def test_batched_and_other_cage_angles():
    """Many load cases at once, the load between two balls (cage 20°), and combined radial + axial."""
    b = _b209(0.1e-3)
    loads = np.array([[8900.0, 0, 0, 0, 0], [0, 8900.0, 0, 0, 0], [6000, 6000, 0, 0, 0], [3000, 0, 1000, 0, 0]])
    sol = solve_rigid(b, loads, geometry=b)
    assert sol.converged.all()
    np.testing.assert_allclose(sol.residual[:, :3], 0.0, atol=1e-6)
    cage = math.pi / 9
    sol, st = _solve(b, [8900.0, 0, 0, 0, 0], cage)
    assert sol.converged and abs(sol.residual[0]) < 1e-6
    dr, q = _radial_closed_form(float(b.K_n[0]), 0.1e-3, 8900.0, cage)
    assert sol.displacement[0] == pytest.approx(dr, rel=1e-7)
    np.testing.assert_allclose(st.Q, q, rtol=1e-6, atol=1e-6)
    assert int(np.sum(st.Q > 0)) == 4                                      # the balls at ±20° and ±60°


def test_axial_load_against_the_only_angular_contact_row_stays_an_error():
    """The torus groove would 'carry' −Fz on the opposite flank after 0.64 mm of axial travel (the contact
    angle through zero to −40°); that is not a bearing, and the clearance start does not go there."""
    row = row_from_catalogue("ac", 12, 10e-3, 50e-3, 0.52, 0.53, 0.7)
    b = ball_set(Bearing("ac", (row,)))
    assert solve_rigid(b, [0, 0, 1000, 0, 0], geometry=b).converged
    with pytest.raises(EquilibriumError, match="Fz=-1000"):
        solve_rigid(b, [0, 0, -1000, 0, 0], geometry=b)


def test_double_row_with_axial_clearance_under_radial_load():
    """An axially loose double row (negative axial interference: 40 µm of axial clearance, 20 µm per row)
    has nothing touching at δ = 0; it carries a radial load once the clearance closes."""
    from flexbearing.model import hbu3

    b = ball_set(hbu3().replace(axial_interference=-40e-6))
    assert not ball_state(b, np.zeros(5)).Q.any()
    sol, st = _solve(b, [5000.0, 0, 0, 0, 0])
    assert sol.converged and np.abs(sol.residual).max() < 1e-6
    assert st.Q.max() > 0


@pytest.mark.parametrize("pd,load,peak", [("0.015e-3", "Fz=1000", 421.22), ("0.1e-3", "Fx=8900", 5369.4)])
def test_cli_reproductions(tmp_path, capsys, pd, load, peak):
    """Issue 17's probe rows: the 209 example with clearance from the CLI (before: exit 2, "the bearing cannot
    carry this load")."""
    p = tmp_path / "209c.toml"
    p.write_text((EXAMPLES / "deep-groove-209.toml").read_text().replace(
        "diametral_clearance = 0.0", f"diametral_clearance = {pd}"))
    assert main(["solve", "--bearing", str(p), "--load", load, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["converged"] and d["within_capacity"]
    assert max(abs(v) for v in d["residual"].values()) < 1e-6
    assert max(d["rows"][0]["Q"]) == pytest.approx(peak, abs=0.1)
