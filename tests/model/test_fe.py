"""Tests of the outer-ring FE study (flexbearing.model._fe).

One default study (module fixture) and one refined model carry most of the
run time; the ring-theory and symmetry checks use small meshes.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from flexbearing.model import (
    FESettings, Raceway, RingGeometry, build_ring_model, default_gauges,
    elasticity_matrix, hbu3_raceways, hertz_patch, interpolate_race, modal_compliance,
    plain_ring, ring_theory_compliance, run_fe_study)

DEG = np.pi / 180


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def default(ring_fe_study):
    """The default study of the HBU3 ring with its model (the session's one solve, tests/conftest.py)."""
    g, rws, gg, s, model, study = ring_fe_study
    print(f"\ndefault study: {study.n_dofs} dofs, {study.n_cells} cells, timings "
          + ", ".join(f"{k} {v:.1f} s" for k, v in study.timings.items()))
    return g, rws, gg, s, model, study


def _ring_case(k_f=1.0e9, n_azimuth=72):
    g = plain_ring(foundation_stiffness=k_f)
    rw = Raceway("ring", z_groove=0.0, groove_radius=g.bore_radius - 6.73e-3, groove_curvature=6.73e-3,
                 contact_angle=0.0, a=1.0e-3, b=1.9e-3)
    R_c = 0.5 * (g.bore_radius + g.outer_radius)
    s = FESettings(n_azimuth=n_azimuth, n_radial=2, n_axial=2, profile_radius=R_c,
                   gauge_length=1.0e-3, gauge_refine=(0.0, 0.0))
    gauges = np.array([[0.0, 0.0]])
    model = build_ring_model(g, s, [rw], gauges)
    return g, rw, s, gauges, model, run_fe_study(g, [rw], gauges, s, model=model)


# ---------------------------------------------------------------- contracts
def test_assembly_matches_skfem_linear_elasticity():
    from skfem import Basis, ElementHexS2, ElementVector, asm
    from skfem.models.elasticity import lame_parameters, linear_elasticity
    g = plain_ring()
    s = FESettings(n_azimuth=8, n_radial=1, n_axial=1, gauge_refine=(0.0, 0.0))
    m = build_ring_model(g, s)
    lam, mu = lame_parameters(g.youngs_modulus, g.poisson_ratio)
    K = elasticity_matrix(m.scalar_basis, lam, mu)
    vb = Basis(m.mesh, ElementVector(ElementHexS2()), intorder=4)
    K_ref = asm(linear_elasticity(lam, mu), vb)
    idx = np.empty(K.shape[0], int)          # skfem dof of my dof 3 s + i
    for i, I in enumerate(vb.split_indices()):
        idx[3 * np.arange(I.size) + i] = I
    diff = abs(K - K_ref[idx][:, idx]).max()
    assert diff < 1e-10 * abs(K_ref).max()


def test_hertz_patch_reproduces_outer_contact_stiffness():
    # independent: K_o = 9.33e5 N/mm^1.5 from the notes (exact elliptic route)
    from scipy.special import ellipe, ellipk
    a, b = hertz_patch(1000.0)
    k = a / b
    m = 1 - 1 / k**2
    D, f, gam = 12.7, 6.73 / 12.7, 12.7 * np.cos(36 * DEG) / 65.99
    rho = (4 - 1 / f - 2 * gam / (1 + gam)) / D
    dstar = 2 * ellipk(m) / np.pi * (np.pi / (2 * k**2 * ellipe(m))) ** (1 / 3)
    eta = 2 * (1 - 0.3**2) / 206e3
    K_o = 2**1.5 / (1.5 * eta) * rho**-0.5 * dstar**-1.5
    assert K_o == pytest.approx(9.33e5, rel=3e-3)
    assert 1.0e-3 < a < 1.6e-3 and 0.15e-3 < b < 0.3e-3


def test_patch_load_is_exactly_one_newton_along_normal(default):
    g, rws, gg, s, model, st = default
    for rw in rws:
        F = model.load_vectors(rw, [0.3, 2.0]).toarray()
        for j, psi in enumerate([0.3, 2.0]):
            f, _ = model.resultant(F[j])
            n = np.array([rw.normal[0] * np.cos(psi), rw.normal[0] * np.sin(psi), rw.normal[1]])
            np.testing.assert_allclose(f, n, atol=1e-12)


# ---------------------------------------------------------------- default study
def test_default_study_shapes_and_units(default):
    g, rws, gg, s, model, st = default
    assert st.u_ref.shape == (2, 72, 120)                  # Table 2: 5 deg, 3 deg
    assert st.u_race.shape == (2, 144, 2, 144, 2)
    assert st.strain.shape == (2, 360, 8)
    assert st.profile_radius == pytest.approx(39.42e-3)
    # speed is measured by `python benchmarks/bench_model.py --fe`, not asserted here
    assert set(st.timings) >= {"mesh", "assemble", "factorize", "solve", "post", "total"}


def test_ovalisation_and_lug_stiffening(default):
    g, rws, gg, s, model, st = default
    u = st.u_ref[0, 0]                       # load at psi = 0 (between lugs)
    k90 = np.argmin(np.abs(st.profile_azimuth - 90 * DEG))
    assert u[0] > 0 and u[k90] < 0           # ovalisation: out at the load, in at 90 deg
    c_self = np.einsum("jjc,c->j", st.u_race[0, :, 0, :, :], st.race_normal[0])
    j45 = int(round(45 / 2.5))
    print(f"\nself compliance between lugs {c_self[0]:.3e}, at a lug {c_self[j45]:.3e} m/N;"
          f" peak u_ref {st.u_ref.max():.3e} m/N")
    assert 1e-9 < c_self[0] < 1e-7
    assert c_self[j45] < 0.8 * c_self[0]


def test_reciprocity_of_raceway_compliance():
    """With the response read on the load patch itself (no window), the raceway compliance is
    symmetric (Maxwell–Betti), for the normal loads and for the direction-resolved Green's function."""
    from dataclasses import replace

    s = FESettings(n_azimuth=24, n_radial=2, n_axial=8, load_step=15 * DEG, race_step=15 * DEG,
                   profile_step=15 * DEG, strain_step=15 * DEG, gauge_refine=(0.0, 0.0),
                   response_window=None, direction_resolved=True)
    rws = hbu3_raceways()
    st = run_fe_study(RingGeometry(), rws, default_gauges(rws), s)
    n = st.u_race.shape[1] * 2
    C = np.einsum("rjskc,sc->rjsk", st.u_race, st.race_normal).reshape(n, n)
    assert np.abs(C - C.T).max() < 1e-9 * np.abs(C).max()
    G = st.u_race_rz
    assert np.abs(G - np.transpose(G, (3, 4, 5, 0, 1, 2))).max() < 1e-9 * np.abs(G).max()
    # the normal-load response is the direction-resolved one contracted with the normal
    np.testing.assert_allclose(np.einsum("rjdske,rd->rjske", G, st.race_normal), st.u_race,
                               atol=1e-12 * np.abs(G).max())
    # with the (default) response window the bulk response is smaller than under the patch
    sw = run_fe_study(RingGeometry(), rws, default_gauges(rws), replace(s, response_window=(4e-3, 3e-3)))
    self_patch = np.einsum("jjc,c->j", st.u_race[0, :, 0, :, :], st.race_normal[0])
    self_win = np.einsum("jjc,c->j", sw.u_race[0, :, 0, :, :], sw.race_normal[0])
    assert np.all(self_win < self_patch) and np.all(self_win > 0.5 * self_patch)


def test_equilibrium_of_spring_reactions(default):
    g, rws, gg, s, model, st = default
    F = model.load_vectors(rws[1], [0.7]).toarray().ravel()
    U = model.solve(F)
    f_load, m_load = model.resultant(F)
    f_spr, m_spr = model.spring_reaction(U)
    np.testing.assert_allclose(f_spr + f_load, 0, atol=1e-9)
    np.testing.assert_allclose(m_spr + m_load, 0, atol=1e-9 * 0.07)


def test_strain_adjoint_matches_direct_and_interpolation(default):
    g, rws, gg, s, model, st = default
    psi = np.array([st.strain_azimuth[17], 13.3 * DEG, 201.1 * DEG])
    F = model.load_vectors(rws[0], psi)
    U = model.solve(F.T.tocsc())
    G = sp.vstack([model.hoop_strain_functional(p, z, s.gauge_length) for p, z in gg])
    eps = (G @ U).T
    j = np.argmin(np.abs(st.strain_azimuth - psi[0]))
    np.testing.assert_allclose(eps[0], st.strain[0, j], rtol=1e-8, atol=1e-14)
    # off-grid raceway compliance vs periodic cubic interpolation of u_race
    resp = np.array([5.1, 13.3, 40.7, 201.1, 300.0]) * DEG
    from dataclasses import replace

    window = replace(rws[0], a=s.response_window[0], b=s.response_window[1])
    Rr = model.load_vectors(window, resp, "r")                # the response-window functional
    direct = (Rr @ U[:, 1:]).T                              # (2 loads, 5 resp)
    interp = interpolate_race(st, 0, psi[1:, None], 0, resp[None, :])[..., 0]
    err = np.abs(interp - direct).max() / np.abs(direct).max()
    print(f"\nu_race interpolation error (2.5 deg grid, off-grid load and response): {err:.2e}")
    assert err < 0.02


def test_mesh_convergence(default):
    g, rws, gg, s, model, st = default
    fine = FESettings(n_azimuth=72, n_radial=3, n_axial=26, gauge_refine=(10 * DEG, 1.25 * DEG),
                      load_step=15 * DEG, race_step=15 * DEG, strain_step=1 * DEG)
    sf = run_fe_study(g, rws, gg, fine)
    u0, u1 = st.u_ref[:, ::3], sf.u_ref
    d_u = np.abs(u1 - u0).max() / np.abs(u1).max()
    st_sub = st._replace(u_ref=u0, load_azimuth=sf.load_azimuth)
    a0 = np.hypot(*np.moveaxis(modal_compliance(st_sub, 6), 2, 0)).mean(axis=(0, 1))[2:]
    a1 = np.hypot(*np.moveaxis(modal_compliance(sf, 6), 2, 0)).mean(axis=(0, 1))[2:]
    d_m = np.abs(a1 / a0 - 1)
    p0, p1 = np.abs(st.strain).max(axis=(0, 1)), np.abs(sf.strain).max(axis=(0, 1))
    d_e = np.abs(p1 / p0 - 1)
    print(f"\nconvergence ({st.n_dofs} -> {sf.n_dofs} dofs): u_ref {d_u:.2%}, modes 2..6 "
          f"{np.round(100 * d_m, 2)} %, peak strain per gauge {np.round(100 * d_e, 2)} %")
    assert d_u < 0.02 and np.all(d_m < 0.02) and np.all(d_e < 0.02)


# ---------------------------------------------------------------- ring theory
def test_ring_theory_and_rotational_invariance():
    g, rw, s, gauges, model, st = _ring_case()
    # Fourier coefficients of the applied radial line load (per centroidal length)
    F = model.load_vectors(rw, [0.0]).toarray().reshape(-1, 3)
    x = model.doflocs
    R_c = st.profile_radius
    psi_n = np.arctan2(x[1], x[0])
    f_r = F[:, 0] * np.cos(psi_n) + F[:, 1] * np.sin(psi_n)
    n = np.arange(7)
    q = (f_r[None, :] * np.cos(np.outer(n, psi_n))).sum(axis=1) / (np.pi * R_c)
    q[0] *= 0.5
    u = modal_compliance(st, 6)[0, 0, 0]               # load at psi = 0
    c_fe = u / q
    c_thin = ring_theory_compliance(g, 6)
    c_tim = ring_theory_compliance(g, 6, shear=True)
    print("\nn, FE / thin ring, FE / thin ring + shear:")
    for k in range(7):
        print(f"  {k}: {c_fe[k] / c_thin[k]:.4f}  {c_fe[k] / c_tim[k]:.4f}")
    # thin ring (bending only): FE is stiffer-theory + transverse shear, which
    # grows like (n h / R)^2 -- 2.3 % at n = 6 for h / R = 0.063; with the
    # Timoshenko shear term the remaining gap (offset load / foundation
    # surfaces, kappa = 5/6) stays below 1.5 %.
    assert np.all(np.abs(c_fe / c_thin - 1) < 0.03)
    assert np.all(np.abs(c_fe[1:] / c_tim[1:] - 1) < 0.02)
    # rotational invariance: shift by one cell (2 race steps) exact, half a cell close
    ur = st.u_race[0, :, 0, :, 0]
    sh2 = np.roll(np.roll(ur, 2, axis=0), 2, axis=1)
    sh1 = np.roll(np.roll(ur, 1, axis=0), 1, axis=1)
    assert np.abs(sh2 - ur).max() < 1e-8 * np.abs(ur).max()
    assert np.abs(sh1 - ur).max() < 1e-2 * np.abs(ur).max()


def test_free_ring_hoop_strain_is_tensile_over_the_ball():
    g, rw, s, gauges, model, st = _ring_case(k_f=1.0e6)
    eps = st.strain[0, :, 0]                     # gauge at psi = 0
    assert eps[0] > 0
    assert eps[90] < 0 and eps[270] < 0          # compression at +-90 deg
    # sign change between 0.4 and 0.8 rad (notes: near +-0.6 rad for a free ring)
    k = np.argmax(eps < 0)
    print(f"\nfree ring: first hoop-strain sign change at {st.strain_azimuth[k]:.3f} rad")
    assert 0.4 < st.strain_azimuth[k] < 0.8


def test_mirror_symmetry_of_the_rows():
    g = RingGeometry(flange_z=0.0, bolt_faces="both")
    rws = hbu3_raceways()
    gg = default_gauges(rws)
    s = FESettings(n_azimuth=24, n_axial=8, load_step=10 * DEG, race_step=10 * DEG,
                   strain_step=5 * DEG, gauge_refine=(0.0, 0.0))
    st = run_fe_study(g, rws, gg, s)
    scale = np.abs(st.u_race).max()
    np.testing.assert_allclose(st.u_ref[0], st.u_ref[1], atol=1e-8 * scale)
    flip = np.array([1.0, -1.0])
    np.testing.assert_allclose(st.u_race[0, :, 0], st.u_race[1, :, 1] * flip, atol=1e-8 * scale)
    np.testing.assert_allclose(st.u_race[0, :, 1], st.u_race[1, :, 0] * flip, atol=1e-8 * scale)
    np.testing.assert_allclose(st.strain[0][:, :4], st.strain[1][:, 4:],
                               atol=1e-8 * np.abs(st.strain).max())
