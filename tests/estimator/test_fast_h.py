"""Contracts of the compiled measurement function (estimator/_fast_h.py).

Oracle: the NumPy model ``StrainMeasurement.h`` / ``flexible_state`` (Newton branch). Tolerance 1e-9 of the
strain scale (max |ε| of the batch); the kernel uses the same equations, so agreement is to round-off.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from flexbearing.estimator import FastStrainMeasurement
from flexbearing.model import StrainMeasurement, StrainModel, ball_set, flexible_state, hbu3
from flexbearing.replay import default_ring_model

RTOL = 1e-9


@pytest.fixture(scope="module")
def strain_model(ring_fe):
    from flexbearing.replay import default_layout_from

    return StrainModel(ring_fe.strain_azimuth, ring_fe.strain, default_layout_from(ring_fe.gauges))


@pytest.fixture(scope="module")
def balls():
    return ball_set(hbu3())


def _meas(balls, sm, ring):
    return StrainMeasurement(balls, ring, sm)


def _sigma(seed, n=15):
    rng = np.random.default_rng(seed)
    d = np.column_stack([rng.normal(0, 20e-6, (n, 3)), rng.normal(0, 1e-4, (n, 2))])
    cage = rng.uniform(-np.pi, 3 * np.pi, n)
    cage[3] = cage[2]  # consecutive equal cage angles exercise the geometry reuse
    return d, cage


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("M,m0", [(6, True), (6, False), (4, True), (10, True)])
def test_converged_equals_numpy(balls, strain_model, M, m0):
    ring = default_ring_model().truncated(M)
    ring = ring if m0 else ring.without_uniform()
    meas = _meas(balls, strain_model, ring)
    fast = FastStrainMeasurement(meas)
    for seed in range(3):
        d, cage = _sigma(seed)
        eps, c = fast.h(d, cage)
        ref = meas.h(d, cage)
        fs = meas.state(d, cage)
        assert eps.shape == ref.shape and c.shape == fs.modal.shape
        assert _rel(eps, ref) < RTOL
        assert _rel(c, fs.modal) < RTOL
        # warm start from a perturbed solution converges to the same strains
        eps2, _ = fast.h(d, cage, 0.8 * fs.modal)
        assert _rel(eps2, ref) < RTOL


@pytest.mark.parametrize("n_iter", [1, 2, 3])
def test_fixed_iterations_equal_numpy(balls, strain_model, n_iter):
    meas = _meas(balls, strain_model, default_ring_model().truncated(6))
    fast = FastStrainMeasurement(meas)
    d, cage = _sigma(10 + n_iter)
    c0 = 0.7 * meas.state(d[:1], cage[:1]).modal[0]
    fs = flexible_state(meas.balls, meas.ring, d, cage, tol=0, max_iter=n_iter, modal0=c0)
    ref = meas.strain.strain(meas.balls.row, fs.state.azimuth, fs.state.Q)
    eps, c = fast.h(d, cage, c0, n_iter=n_iter)
    assert _rel(eps, ref) < RTOL
    assert _rel(c, fs.modal) < RTOL
    # fixed count really is not converged for one step (otherwise the test would not discriminate)
    if n_iter == 1:
        assert _rel(eps, meas.h(d, cage)) > 1e-7


def test_rigid_equals_rigid_model(balls, strain_model):
    ring = default_ring_model().truncated(0).without_uniform()
    assert ring.M == 0 and not ring.m0 and ring.n_coords == 0
    meas = _meas(balls, strain_model, ring)
    fast = FastStrainMeasurement(meas)
    d, cage = _sigma(5)
    eps, c = fast.h(d, cage)
    from flexbearing.model import ball_state

    st = ball_state(balls, d, cage)
    ref = strain_model.strain(balls.row, st.azimuth, st.Q)
    assert c.shape == (15, 0)
    assert _rel(eps, ref) < RTOL
    assert _rel(eps, meas.h(d, cage)) < RTOL


def test_theta_table_is_close(balls, strain_model):
    meas = _meas(balls, strain_model, default_ring_model().truncated(6))
    fast = FastStrainMeasurement(meas, theta="table")
    assert fast.theta_table_error() < 1e-8
    d, cage = _sigma(7)
    assert _rel(fast.h(d, cage)[0], meas.h(d, cage)) < 1e-8


def test_unsupported_channels_raise(balls, strain_model):
    ring = default_ring_model().truncated(2)
    n_rows = len(ring.rows)
    chans = ((0, 0), (1, 0))
    coef = np.repeat(ring.coef, 2, axis=1)
    other = replace(ring, coef=coef, channels=chans)
    assert other.channels == chans
    with pytest.raises(ValueError, match="shared radial channel"):
        FastStrainMeasurement(_meas(balls, strain_model, other))
    assert n_rows == 2


def test_shared_jacobian_converges_to_numpy(balls, strain_model):
    meas = _meas(balls, strain_model, default_ring_model().truncated(6))
    fast = FastStrainMeasurement(meas)
    d, cage = _sigma(21)
    d = d[0] + 0.05 * (d - d[0])  # sigma points about a mean (σ0), as the UKF's
    eps, c, its, _ = fast.h_full(d, cage, shared_jacobian=True)
    assert np.all(its < 50)
    assert _rel(eps, meas.h(d, cage)) < RTOL


def test_per_row_cage_and_loads_equal_numpy(balls, strain_model):
    """One cage angle per row (the rows' cages drift apart) and the bearing loads of eq. 12."""
    meas = _meas(balls, strain_model, default_ring_model().truncated(6))
    fast = FastStrainMeasurement(meas)
    d, cage = _sigma(31)
    cage2 = np.column_stack([cage, cage + np.random.default_rng(3).uniform(-0.3, 0.3, cage.size)])
    eps, c, its, F = fast.h_full(d, cage2)
    assert _rel(eps, meas.h(d, cage2)) < RTOL
    fs = meas.state(d, cage2)
    assert _rel(c, fs.modal) < RTOL
    F_ref = fs.state.loads  # eq. 12 at the deformed race
    assert np.abs(F - F_ref).max() < RTOL * np.abs(F_ref).max()
    # a (n_sig, n_rows) cage with equal rows is the scalar-per-sigma-point case
    e1, _ = fast.h(d, np.column_stack([cage, cage]))
    e2, _ = fast.h(d, cage)
    assert np.array_equal(e1, e2)
    with pytest.raises(ValueError, match="cage"):
        fast.h(d, np.zeros((d.shape[0], 3)))


def test_direction_resolved_strain_equals_numpy(balls, strain_model):
    """With G_rz the kernel evaluates Σ G_r Q_r + G_z Q_z like StrainModel.strain_rz (contact angles of
    the flexible solution)."""
    G = strain_model.G
    rng = np.random.default_rng(7)
    G_rz = np.stack([0.9 * G, 0.4 * G + 0.1 * rng.standard_normal(G.shape) * np.abs(G).max()], axis=2)
    sm = StrainModel(strain_model.azimuth, G, strain_model.layout, G_rz)
    meas = _meas(balls, sm, default_ring_model().truncated(6))
    fast = FastStrainMeasurement(meas)
    assert fast.rz
    d, cage = _sigma(41)
    eps, _ = fast.h(d, cage)
    fs = meas.state(d, cage)
    ref = sm.strain_rz(balls.row, fs.state.azimuth, fs.state.Q_r, fs.state.Q_z)
    assert _rel(eps, ref) < RTOL
    assert _rel(meas.h(d, cage), ref) < 1e-14
    # and differs from the nominal-angle model (the test would pass trivially otherwise)
    assert _rel(eps, strain_model.strain(balls.row, fs.state.azimuth, fs.state.Q)) > 1e-2
