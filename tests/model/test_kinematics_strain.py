"""Ball kinematics and the strain observation model."""

import numpy as np
import pytest

from flexbearing.model import (
    StrainModel, ball_set, ball_spacing, ball_state, bpfo, cage_ratio, default_layout, hbu3, integrate_cage,
    loaded_cage_ratio, nominal_cage_ratio, solve_rigid, strain_interpolation_error)

B = hbu3()
BALLS = ball_set(B)


def test_cage_ratio_numbers():
    """Physics notes: 0.4222 at 36°, 0.4227 at 36.5° (Table 1 geometry), 0.4238 at 37.6° (preload)."""
    row = B.rows[0]
    assert cage_ratio(row, np.radians(36.0)) == pytest.approx(0.4222, abs=1e-4)
    assert nominal_cage_ratio(row) == pytest.approx(0.4227, abs=1e-4)
    st = ball_state(BALLS, np.zeros(5))
    np.testing.assert_allclose(loaded_cage_ratio(BALLS, st), 0.4238, atol=1e-4)
    assert bpfo(row, np.radians(36.0)) == pytest.approx(6.332, abs=2e-3)


def test_cage_ratio_moves_with_load():
    """A heavier axial load raises the contact angle of the loaded row and so its cage ratio."""
    st = ball_state(BALLS, solve_rigid(BALLS, [0, 0, 8e3, 0, 0]).displacement)
    r = loaded_cage_ratio(BALLS, st)
    assert r.shape == (2,) and abs(r[0] - r[1]) > 5e-4


def test_cage_slip_drift_over_seconds():
    """0.2 % ratio error at 1000 rpm moves the balls more than one spacing within 5 s (docs)."""
    t = np.linspace(0, 5, 5001)
    w = 1000 * 2 * np.pi / 60
    a0 = integrate_cage(t, w, nominal_cage_ratio(B.rows[0]))
    a1 = integrate_cage(t, w, nominal_cage_ratio(B.rows[0]), slip=0.002)
    assert a1[-1] - a0[-1] > ball_spacing(B.rows[0])
    assert a0[-1] == pytest.approx(w * 5 * nominal_cage_ratio(B.rows[0]), rel=1e-12)


def _toy_strain(n=360):
    az = np.arange(n) * 2 * np.pi / n
    lay = default_layout(B)
    d = (az[:, None] - lay.azimuth[None, :] + np.pi) % (2 * np.pi) - np.pi
    x = d * 6.0  # smooth (Mexican-hat) stand-in for an FE influence: tension over the ball
    shape = np.exp(-0.5 * x**2) * (1 - x**2) * 6e-8
    G = np.stack([shape * (lay.row == r) + 0.2 * shape * (lay.row != r) for r in range(2)])
    return StrainModel(az, G, lay)


def test_layout_default():
    lay = default_layout(B)
    assert lay.n == 8
    np.testing.assert_allclose(np.degrees(lay.azimuth[:4]), [0, 90, 180, 270])
    assert set(lay.z) == {8.81e-3, -8.81e-3}


def test_strain_superposition_and_interpolation():
    sm = _toy_strain()
    # On grid points the table is exact; a single ball over gauge 0 gives its peak influence.
    Q = np.zeros(BALLS.n)
    Q[0] = 1000.0
    eps = sm.strain(BALLS.row, BALLS.azimuth0, Q)
    assert eps[0] == pytest.approx(1000 * sm.G[0, 0, 0], rel=1e-12)
    # Linear in Q: two balls superpose.
    Q2 = np.zeros(BALLS.n)
    Q2[16] = 500.0
    both = sm.strain(BALLS.row, BALLS.azimuth0, Q + Q2)
    np.testing.assert_allclose(both, eps + sm.strain(BALLS.row, BALLS.azimuth0, Q2), rtol=1e-12)
    # Periodic: a full revolution maps to the same value.
    np.testing.assert_allclose(sm.strain(BALLS.row, BALLS.azimuth0 + 2 * np.pi, Q), eps, rtol=1e-12)
    # The cubic table interpolates a smooth influence accurately at 1°.
    assert strain_interpolation_error(sm) < 1e-2


def test_strain_batched():
    sm = _toy_strain()
    rng = np.random.default_rng(0)
    psi = BALLS.azimuth0 + rng.uniform(0, 1, (6, 1))
    Q = rng.uniform(0, 1000, (6, BALLS.n))
    e = sm.strain(BALLS.row, psi, Q)
    assert e.shape == (6, 8)
    for i in range(6):
        np.testing.assert_allclose(e[i], sm.strain(BALLS.row, psi[i], Q[i]), rtol=1e-12)
