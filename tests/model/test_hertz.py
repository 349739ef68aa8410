"""Hertz contact (eq. 1) against the public check numbers of the physics notes."""

import numpy as np
import pytest

from flexbearing.model import ball_set, contact, hbu3, series

MM15 = 1e-3**1.5  # N/mm^1.5 -> N/m^1.5 factor


def _hbu3_contacts(E=206e9, method="exact"):
    D, dm, alpha = 12.70e-3, 65.99e-3, np.radians(36.0)
    g = D * np.cos(alpha) / dm
    ci = contact(D, 6.59 / 12.70, g, True, E, 0.3, E, 0.3, method)
    co = contact(D, 6.73 / 12.70, g, False, E, 0.3, E, 0.3, method)
    return ci, co


def test_hbu3_load_deflection_factors():
    """Notes: K_i = 1.041e6, K_o = 9.33e5, K_n = 3.480e5 N/mm^1.5 at E = 206 GPa (0.1 %)."""
    ci, co = _hbu3_contacts()
    assert ci.K * MM15 == pytest.approx(1.041e6, rel=1e-3)
    assert co.K * MM15 == pytest.approx(9.33e5, rel=1e-3)
    assert series(ci.K, co.K) * MM15 == pytest.approx(3.480e5, rel=1e-3)


def test_modulus_scaling():
    """K_n ∝ 1/η: 3.548e5 N/mm^1.5 at E = 210 GPa (notes), exactly the ratio 210/206."""
    ci, co = _hbu3_contacts(E=210e9)
    assert series(ci.K, co.K) * MM15 == pytest.approx(3.548e5, rel=1e-3)
    c0 = _hbu3_contacts()
    assert series(ci.K, co.K) / series(c0[0].K, c0[1].K) == pytest.approx(210 / 206, rel=1e-12)


def test_harris_steel_constant():
    """K_p = 2.15e5 Σρ^-1/2 δ*^-3/2 N/mm^1.5 for steel (Harris), E = 207.5 GPa, ν = 0.3."""
    ci = contact(12.7e-3, 0.52, 0.2, True, 207.5e9, 0.3, 207.5e9, 0.3)
    const = ci.K * MM15 / ((ci.sum_rho * 1e-3) ** -0.5 * ci.delta_star**-1.5)
    assert const == pytest.approx(2.15e5, rel=5e-3)


def test_hamrock_brewe_within_two_percent():
    for exact, hb in zip(_hbu3_contacts(), _hbu3_contacts(method="hamrock-brewe")):
        assert hb.K == pytest.approx(exact.K, rel=0.02)
        assert hb.kappa == pytest.approx(exact.kappa, rel=0.02)
        a_e, b_e = exact.semi_axes(1000.0)
        a_h, b_h = hb.semi_axes(1000.0)
        assert a_h == pytest.approx(a_e, rel=0.03) and b_h == pytest.approx(b_e, rel=0.03)


def test_contact_consistency():
    """Pressure integrates to the load: Q = (2/3) p_max π a b; ellipse a across the groove (κ > 1)."""
    ci, _ = _hbu3_contacts()
    Q = np.array([0.0, 100.0, 1000.0, 5000.0])
    a, b = ci.semi_axes(Q)
    p = ci.max_pressure(Q)
    assert p[0] == 0.0
    np.testing.assert_allclose(2.0 / 3.0 * p[1:] * np.pi * a[1:] * b[1:], Q[1:], rtol=1e-12)
    assert ci.kappa > 1.0
    # p_max ∝ Q^(1/3)
    assert p[3] / p[2] == pytest.approx(5.0 ** (1 / 3), rel=1e-12)


def test_bad_conformity():
    with pytest.raises(ValueError, match="conformity"):
        contact(12.7e-3, 0.5, 0.15, True, 206e9, 0.3, 206e9, 0.3)
    with pytest.raises(ValueError, match="Hertz method"):
        contact(12.7e-3, 0.52, 0.15, True, 206e9, 0.3, 206e9, 0.3, "foo")


def test_ball_set_uses_series_factor():
    b = ball_set(hbu3())
    assert b.K_n.shape == (30,)
    # At the free contact angle of the Table 1 geometry (36.5°) K_n is within 0.3 % of the 36° value.
    assert b.K_n[0] * MM15 == pytest.approx(3.480e5, rel=3e-3)
