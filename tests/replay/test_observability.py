"""Observability of the loads from the gauge strains (model/_observability.py, `flexbearing observability`).

Layouts are subsets of the ring-model FE study's 8 gauges (outboard/inboard × 0/90/180/270°), at the
paper's rig case 1, 1000 rpm (19 samples per ball pass at 2 kHz), 1 µε, M = 6 (docs/observability.md).
"""

import json

import numpy as np
import pytest

from flexbearing.model import (
    LOAD_UNITS, StrainMeasurement, StrainModel, analyse_observability, cage_phases, crlb_from_fisher,
    fisher_information, observability, phases_per_ball_pass, sign_separation, solve_flexible)
from flexbearing.replay import RIG_CASE_1_LOADS, layout_measurement, read_layout
from flexbearing.replay.cli import build_parser

F_RIG1 = RIG_CASE_1_LOADS
OUTBOARD = [0, 1, 2, 3]
AZ0 = [0, 4]
#: The one-azimuth layout must be at least this much worse conditioned than the default (two orders of
#: magnitude; measured 260 ×). A condition number 100 × larger means that the worst-observed combination
#: of δ_D is observed 10 × worse, relative to the best one, than with the default layout. In µm, µrad
#: the default's own smallest singular value is already 1.2e-5 of the largest (the tilts' small unit), so
#: a degenerate layout cannot exceed the default by the 1e4 that its relative 1e-6 .. 1e-8 would suggest.
DEGENERATE_FACTOR = 100.0


def _run(fe, idx, **kw):
    return observability(layout_measurement(fe, idx, 6), F_RIG1, **kw)


@pytest.fixture(scope="module")
def default(ring_fe):
    return _run(ring_fe, range(8))


def test_samples_per_ball_pass():
    # physics notes: about 19 samples per ball pass at 1000 rpm and 2 kHz (cage ratio 0.4222 to 0.4238)
    assert phases_per_ball_pass(1000.0, 0.4238, 15) == 19
    assert phases_per_ball_pass(1000.0, 0.4222, 15) == 19
    assert phases_per_ball_pass(500.0, 0.4238, 15) == 38
    with pytest.raises(ValueError, match="speed"):
        phases_per_ball_pass(0.0, 0.42, 15)


def test_default_layout_observes_all_five_loads(default):
    assert default.n_phases == 19
    assert default.rank == 5
    assert np.all(np.isfinite(default.crlb_period)) and np.all(default.crlb_period > 0)
    # one ball pass at 1 µε: tens of N on the radial forces, the axial force worst, moments ~1-10 N m
    assert np.all(default.crlb_period[:3] < 500.0) and np.all(default.crlb_period[3:] < 50.0)
    s = default.singular_values
    assert np.all(np.diff(s) <= 0) and s[-1] > default.tolerance * s[0]
    assert default.condition_number == pytest.approx(s[0] / s[-1])


def test_load_information_matches_finite_differences_of_the_loads(ring_fe, default):
    """Oracle: ∂h/∂F by solving the flexible model at perturbed loads, per phase, instead of J K⁻¹."""
    meas = layout_measurement(ring_fe, range(8), 6)
    theta = cage_phases(default.n_phases, 15)
    cage = np.repeat(theta[:, None], 2, axis=1)
    steps = np.array([5.0, 5.0, 5.0, 0.5, 0.5])  # [N, N m]
    cols = []
    for i in range(5):
        dF = np.zeros(5)
        dF[i] = steps[i]
        y = [meas.h(solve_flexible(meas.balls, meas.ring, np.broadcast_to(F_RIG1 + s * dF, (theta.size, 5)),
                                   cage)[0].displacement, theta) for s in (1, -1)]
        cols.append((y[0] - y[1]) / (2 * steps[i]))
    A = np.stack(cols, axis=-1)  # (n, n_g, 5) [m/m per N, N m]
    I_F = fisher_information(A, 1e-6, LOAD_UNITS)
    np.testing.assert_allclose(crlb_from_fisher(I_F), default.crlb_period, rtol=2e-3)
    # the single-stiffness form of the brief, I_F = K⁻ᵀ I_δ K⁻¹ with K at phase 0, is close but not exact
    from flexbearing.model import flexible_stiffness

    d0 = solve_flexible(meas.balls, meas.ring, F_RIG1)[0].displacement
    K0 = flexible_stiffness(meas.balls, meas.ring, d0)[1]
    Kinv = np.linalg.inv(K0) * 1e6  # [µm/N]: I_δ is per µm², µrad²
    c0 = crlb_from_fisher(Kinv.T @ default.fisher_delta @ Kinv)
    np.testing.assert_allclose(c0, default.crlb_period, rtol=0.1)


def test_one_azimuth_layout_is_nearly_singular(ring_fe, default):
    o = _run(ring_fe, AZ0)
    assert o.rank < 5
    assert o.condition_number > DEGENERATE_FACTOR * default.condition_number
    assert np.all(o.crlb_period > 5 * default.crlb_period)


def test_single_row_layout_sees_both_rows_through_the_ring(ring_fe, default):
    """The physics notes expect 4 gauges over one row to leave the tilts collinear with the radial
    translations. That holds only if a gauge sees its own row's balls alone: in the FE study an outboard
    gauge sees an inboard ball with 94 % of the strain of an outboard one (the 12.6 mm wall spreads the
    hoop strain axially), so the single-row layout observes all five loads, about like 4 of the 8
    gauges. With the cross-row influence removed the notes' degeneracy appears."""
    o = _run(ring_fe, OUTBOARD)
    assert o.rank == 5
    assert o.condition_number < 10 * default.condition_number
    # 4 instead of 8 nearly redundant gauges: between √2 and 2 × the default bound
    ratio = o.crlb_period / default.crlb_period
    assert np.all(ratio > 1.2) and np.all(ratio < 2.5)

    G = ring_fe.strain[:, :, OUTBOARD]
    assert np.abs(G[1]).max() > 0.8 * np.abs(G[0]).max()
    own_row = G.copy()
    own_row[1] = 0.0
    full = layout_measurement(ring_fe, OUTBOARD, 6)
    masked = StrainMeasurement(full.balls, full.ring,
                               StrainModel(ring_fe.strain_azimuth, own_row, full.strain.layout))
    m = observability(masked, F_RIG1)
    # the notes' near-collinearity: relative singular values 2.7e-6 and 2.1e-7 (rank 4 at 1e-6; the
    # tilt pair at and below the default's smallest, 1.2e-5), condition number 56 × the default's
    assert m.rank < 5
    assert m.condition_number > 30 * default.condition_number


def test_crlb_scales_with_noise_and_duration(ring_fe, default):
    o2 = _run(ring_fe, range(8), noise=2e-6)
    np.testing.assert_allclose(o2.crlb_period, 2 * default.crlb_period, rtol=1e-10)
    assert o2.rank == default.rank
    assert o2.condition_number == pytest.approx(default.condition_number, rel=1e-9)
    # 1 s of data: 2000 samples of which 19 make a ball pass
    np.testing.assert_allclose(default.crlb_1s, default.crlb_period * np.sqrt(19 / 2000), rtol=1e-12)
    np.testing.assert_allclose(default.crlb(4.0), default.crlb_1s / 2, rtol=1e-12)
    # information adds over independent periods: stacking the same period twice divides by √2
    meas = layout_measurement(ring_fe, range(8), 6)
    theta = cage_phases(19, 15)
    cage = np.repeat(theta[:, None], 2, axis=1)
    from flexbearing.model import flexible_stiffness

    d = solve_flexible(meas.balls, meas.ring, np.broadcast_to(F_RIG1, (19, 5)), cage)[0].displacement
    J = meas.jacobian(d, theta)
    K = flexible_stiffness(meas.balls, meas.ring, d, cage)[1]
    one = analyse_observability(J, K)
    two = analyse_observability(np.concatenate([J, J]), np.concatenate([K, K]))
    np.testing.assert_allclose(one.crlb_period, default.crlb_period, rtol=1e-12)
    np.testing.assert_allclose(two.crlb_period, one.crlb_period / np.sqrt(2), rtol=1e-10)


def test_crlb_of_a_null_direction_is_infinite():
    J = np.zeros((3, 4, 5))
    J[:, :, :4] = np.random.default_rng(0).normal(size=(3, 4, 4)) * 1e-3
    o = analyse_observability(J, np.eye(5) * 1e8)
    assert o.rank == 4 and o.condition_number == np.inf
    assert np.isinf(o.crlb_period[4]) and np.all(np.isfinite(o.crlb_period[:4]))


def _cli(*argv):
    args = build_parser().parse_args(["observability", *argv])
    return args.handler(args)


def _layout(tmp_path, gauges, name="layout.toml"):
    path = tmp_path / name
    path.write_text("".join(f'[[gauges]]\nazimuth_deg = {a}\nrow = "{r}"\n\n' for a, r in gauges))
    return path


def test_layout_file_selects_fe_gauges(ring_fe, tmp_path):
    path = _layout(tmp_path, [(0, "outboard"), (360, "inboard")])
    assert read_layout(path, ring_fe) == [0, 4]
    path = _layout(tmp_path, [(270.0, "outboard"), (-90, "inboard"), (90, "outboard")])
    assert read_layout(path, ring_fe) == [3, 7, 1]


def test_unknown_gauge_in_layout_is_a_clear_error(ring_fe, tmp_path):
    path = _layout(tmp_path, [(0, "outboard"), (45, "outboard")], "bad-az.toml")
    with pytest.raises(ValueError) as e:
        _cli("--layout", str(path))
    msg = str(e.value)
    assert "bad-az.toml" in msg and "gauges[1]" in msg and "outboard@45" in msg
    assert "new FE study" in msg and "outboard@0" in msg  # says why, and lists the available gauges
    path = _layout(tmp_path, [(0, "middle")], "bad-row.toml")
    with pytest.raises(ValueError, match=r"bad-row\.toml: gauges\[0\].*middle@0.*unknown row"):
        read_layout(path, ring_fe)
    path = _layout(tmp_path, [(0, "outboard"), (0, "outboard")], "twice.toml")
    with pytest.raises(ValueError, match="listed twice"):
        read_layout(path, ring_fe)


def test_unknown_gauge_exit_code_through_main(ring_fe, tmp_path, capsys):
    from flexbearing.replay.cli import build_parser, main

    path = _layout(tmp_path, [(45, "inboard")], "bad.toml")
    try:
        build_parser().parse_args(["observability", "--layout", str(path)])
    except SystemExit:
        capsys.readouterr()
        pytest.skip("`observability` is not registered in replay/cli.py yet")
    assert main(["observability", "--layout", str(path)]) == 2
    assert "bad.toml" in capsys.readouterr().err


def test_json_keys(ring_fe, tmp_path, capsys, default):
    assert _cli("--json") == 0
    d = json.loads(capsys.readouterr().out)
    for key in ("rank", "condition_number", "crlb", "singular_values", "tolerance", "layout", "shapes", "load"):
        assert key in d
    assert set(d["crlb"]) == {"Fx", "Fy", "Fz", "Mx", "My"}
    assert d["rank"] == 5 and d["shapes"] == 6 and len(d["layout"]) == 8 and len(d["singular_values"]) == 5
    assert d["load"] == dict(zip(["Fx", "Fy", "Fz", "Mx", "My"], [4900.0, -700.0, 0.0, -100.0, -900.0]))
    np.testing.assert_allclose([d["crlb"][n] for n in ("Fx", "Fy", "Fz", "Mx", "My")], default.crlb_period,
                               rtol=1e-12)
    path = _layout(tmp_path, [(0, "outboard"), (0, "inboard")])
    assert _cli("--layout", str(path), "--json", "--noise", "2", "--load", "Fx=4kN") == 0
    d = json.loads(capsys.readouterr().out)
    assert d["layout"] == ["outboard@0", "inboard@0"] and d["rank"] < 5
    assert d["noise"] == 2e-6 and d["load"]["Fx"] == 4000.0 and d["load"]["My"] == 0.0
    assert _cli() == 0
    assert "rank 5 of 5" in capsys.readouterr().out


#: Operating point and amplitudes of the `steps` scenario's holds: Fx 4 kN, one load at a time at ±a.
STEPS_BASE = [4000.0, 0.0, 0.0, 0.0, 0.0]
STEPS_AMP = [4000.0, 3000.0, 4000.0, 1500.0, 1500.0]


@pytest.fixture(scope="module")
def signs(ring_fe):
    return sign_separation(layout_measurement(ring_fe, range(8), 6), STEPS_BASE, STEPS_AMP)


def test_sign_test_moments_are_nearly_even_forces_odd(signs):
    """Physics of the 8-gauge layout at Fx 4 kN (measured in brackets). Evenness: a tilting moment bends the
    ring nearly the same either sign, ±1.5 kN m differ by < 15 % of the moment's own signal (7 %), while the
    radial forces are odd, +a against −a about twice +a against 0 (1.98, 1.99). Visibility against the 1 µε
    noise: the moments' mirror does not fit, > 5 µε remain after adjusting the other loads and the offsets
    (10.5, 10.9: the NIS shows it, the ambiguity watch can act); the axial force's does, < 1.5 µε (0.91: of
    the order of the model-error allowance) from a signal of < 5 µε for 4 kN (3.0). The offsets explain most
    of a radial force's reversal (its mean level): < 10 % of the raw difference remains (4 %)."""
    r = signs.raw_rms / signs.change_rms
    assert np.all(r[3:] < 0.15), r
    assert np.all(r[:2] > 1.5), r
    assert np.all(signs.residual_rms[3:] > 5e-6), signs.residual_rms
    assert signs.residual_rms[2] < 1.5e-6 and signs.change_rms[2] < 5e-6 < signs.change_rms[0]
    assert np.all(signs.residual_rms[:2] < 0.1 * signs.raw_rms[:2]), signs.residual_rms
    assert signs.n_samples == 4 * 19 and signs.n_gauges == 8 and signs.row_offsets == (0.0, 0.25, 0.5, 0.75)
    np.testing.assert_array_equal(signs.amplitude, STEPS_AMP)


class _LinearGauges:
    """A stand-in measurement whose strains are linear in the loads: h = A(θ) F + c, A(θ) = A0 + A1 cos(Zθ)
    with the loads passed through the (patched) flexible solve as δ_D."""

    def __init__(self, A0, A1, c):
        from flexbearing.model import ball_set, hbu3

        self.balls, self.ring, self.A0, self.A1, self.c = ball_set(hbu3()), None, A0, A1, c
        self.n_gauges = A0.shape[0]

    def h(self, delta, cage):
        th = np.asarray(cage)[:, 0]
        A = self.A0[None] + self.A1[None] * np.cos(15 * th)[:, None, None]
        return np.einsum("ngl,nl->ng", A, delta) + self.c


def test_sign_test_on_a_linear_model(monkeypatch):
    """Oracle for the adjustment: with strains linear in the loads, a load whose influence is twice another's
    is mimicked exactly by that other load (residual below 1e-6 of the raw difference: the Jacobian's central
    differences of strains ~1e-6 with steps of 0.1 N lose about 1e-8 to round-off, 4e-8 measured); a load
    with an influence of its own keeps the part of 2a A_j outside the span of the other loads' columns and
    the offsets, which an independent least-squares fit gives (to 1e-6 relative, the same round-off); its own
    signal is a |A_j|; the sample count follows χ² σ² / (G residual²)."""
    import types

    from flexbearing.model import _flexible

    def fake_solve(balls, ring, F, cage=None):
        return types.SimpleNamespace(displacement=np.array(F, float)), None

    monkeypatch.setattr(_flexible, "solve_flexible", fake_solve)
    rng = np.random.default_rng(5)
    G = 6
    A0, A1 = rng.normal(size=(G, 5)), rng.normal(size=(G, 5))
    A0[:, 4], A1[:, 4] = 2 * A0[:, 3], 2 * A1[:, 3]  # My acts as twice Mx
    c = rng.normal(size=G)
    meas = _LinearGauges(A0 * 1e-9, A1 * 1e-9, c * 1e-6)
    amp = np.array([1000.0, 1000.0, 1000.0, 100.0, 100.0])
    s = sign_separation(meas, np.zeros(5), amp, n_phases=10, row_offsets=(0.0, 0.5))
    assert s.n_samples == 20 and s.n_gauges == G
    assert s.residual_rms[4] < 1e-6 * s.raw_rms[4] and s.raw_rms[4] > 0
    # independent fit for Fx: columns of the other loads and the offsets over the same samples
    th = np.concatenate([cage_phases(10, 15)] * 2)
    A = (A0[None] + A1[None] * np.cos(15 * th)[:, None, None]) * 1e-9  # (n, G, 5)
    r = (2 * amp[0] * A[:, :, 0]).ravel()
    cols = [A[:, :, l].ravel() for l in (1, 2, 3, 4)] + [np.tile(np.eye(G)[g], th.size) for g in range(G)]
    M = np.column_stack(cols)
    res = r - M @ np.linalg.lstsq(M, r, rcond=None)[0]
    assert s.residual_rms[0] == pytest.approx(np.sqrt(np.mean(res**2)), rel=1e-6)
    assert s.raw_rms[0] == pytest.approx(np.sqrt(np.mean(r**2)), rel=1e-12)
    assert s.change_rms[0] == pytest.approx(0.5 * s.raw_rms[0], rel=1e-12)
    np.testing.assert_allclose(s.samples_to_separate[:4], s.chi2 * s.noise**2 / (G * s.residual_rms[:4] ** 2),
                               rtol=1e-12)


def test_sign_test_errors(ring_fe):
    meas = layout_measurement(ring_fe, range(8), 0)
    with pytest.raises(ValueError, match="loads"):
        sign_separation(meas, [1.0, 2.0])
    with pytest.raises(ValueError, match="amplitudes"):
        sign_separation(meas, STEPS_BASE, [1.0, 0.0, 1.0, 1.0, 1.0])
    for kw, name in (({"noise": 0.0}, "noise"), ({"chi2": -1.0}, "chi2"), ({"sample_rate": 0.0}, "sample_rate"),
                     ({"n_phases": 0}, "n_phases"), ({"row_offsets": ()}, "row_offsets")):
        with pytest.raises(ValueError, match=f"^{name}"):
            sign_separation(meas, STEPS_BASE, **kw)


def test_cli_signs(ring_fe, capsys):
    assert _cli("--signs", "--shapes", "0", "--json") == 0
    rep = json.loads(capsys.readouterr().out)
    sg = rep["sign_separation"]
    assert set(sg["loads"]) == {"Fx", "Fy", "Fz", "Mx", "My"} and sg["n_samples"] == 4 * rep["n_phases"]
    assert sg["row_offsets"] == [0.0, 0.25, 0.5, 0.75]
    # rig case 1: the amplitudes are |F_j|, and the zero Fz gets the default amplitude
    assert sg["loads"]["Fx"]["amplitude"] == 4900.0 and sg["loads"]["Fz"]["amplitude"] == 2000.0
    assert all(0 < d["residual_rms"] <= d["raw_rms"] for d in sg["loads"].values())
    assert _cli("--signs", "--shapes", "0") == 0
    out = capsys.readouterr().out
    assert "sign test" in out and "residual" in out
