"""Strain-log simulator: determinism, the log contract, truth vs the estimator's model, sensor statistics,
anti-alias filter, faults, the reduced twin, capacity, cage kinematics and the phase-grid shortcut."""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

from flexbearing.model import (
    ball_set, bearing_hash, capacity, loaded_cage_ratio, solve_flexible, solve_reference, solve_rigid)
from flexbearing.replay import (
    SCENARIOS, AntiAlias, CapacityError, DeviatedBearing, DeviationSpec, Scenario, SensorSpec,
    SimSettings, draw_deviations, draw_sensor, open_log, shortcut_error, simulate, slip_function)

FS = 2000.0
UE = 1e-6
TOPICS = ("/strain", "/shaft", "/truth/loads", "/truth/displacement", "/truth/element_loads", "/truth/cage")


def _decode(path):
    with open_log(path) as log:
        out = {t: log.read_topic(t) for t in TOPICS}
        meta = log.read_metadata()
    return out, meta


@pytest.fixture(scope="module")
def rig(truth_models, tmp_path_factory):
    """rig-case-1, 0.5 s, seed 7, written and kept in memory."""
    path = tmp_path_factory.mktemp("sim") / "rig.mcap"
    res = simulate(truth_models, "rig-case-1", 0.5, seed=7, out=path, keep_arrays=True)
    return res, path


def test_same_seed_same_log_other_seed_other_bearing(truth_models, rig, tmp_path):
    res, path = rig
    again = tmp_path / "again.mcap"
    simulate(truth_models, "rig-case-1", 0.5, seed=7, out=again)
    a, ma = _decode(path)
    b, mb = _decode(again)
    for t in TOPICS:
        np.testing.assert_array_equal(a[t].t, b[t].t)
        for k in a[t].data:
            np.testing.assert_array_equal(a[t].data[k], b[t].data[k], err_msg=f"{t}.{k}")
    assert ma == mb
    other = simulate(truth_models, "rig-case-1", 0.05, seed=8)
    assert other.deviations != res.deviations
    assert other.sensor["gain"] != res.sensor["gain"]


def test_log_reads_back(truth_models, rig):
    res, path = rig
    with open_log(path) as log:
        info = log.info()
        meta = log.read_metadata()
    assert info.n_gauges == 8 and info.sample_rate_hz == FS
    assert info.n_samples == 0.5 * FS == res.n_samples
    assert info.gaps == [] and info.problems == [] and info.has_truth
    md = info.metadata
    assert (md.scenario, md.seed, md.truth_model) == ("rig-case-1", 7, "reference")
    # the bearing it was simulated for: name and content hash (docs/log-format.md)
    assert (md.bearing, md.bearing_hash) == (truth_models.bearing.name, bearing_hash(truth_models.bearing))
    # the nominal gauge positions, not the displaced ones
    np.testing.assert_array_equal([g.azimuth_rad for g in md.gauges], truth_models.layout.azimuth)
    np.testing.assert_array_equal([g.axial_m for g in md.gauges], truth_models.layout.z)
    truth = meta["flexbearing.truth"]
    dev = json.loads(truth["deviations"])
    assert dev == res.deviations and abs(dev["bolt_scale"] - 1) <= 0.3
    assert "anti_alias" in json.loads(truth["settings"])
    cage_rows = np.array(json.loads(truth["cage_angle_rows_rad"]))
    assert cage_rows.shape == (2, 250)
    # reader's strain equals the in-memory log
    with open_log(path) as log:
        x = np.concatenate([b.strain for b in log.iter_blocks()])
    np.testing.assert_array_equal(x, res.arrays["strain"])


def test_truth_loads_match_scenario(truth_models, tmp_path):
    path = tmp_path / "sweep.mcap"
    T = 1.0
    res = simulate(truth_models, "radial-sweep", T, seed=1, out=path)
    with open_log(path) as log:
        L = log.read_topic("/truth/loads")
        E = log.read_topic("/truth/element_loads")
    got = np.stack([L.data[k] for k in ("fx", "fy", "fz", "mx", "my")], -1)
    want = SCENARIOS["radial-sweep"].loads(L.t, T)
    tol = SimSettings().load_tol
    assert np.abs(got[:, :3] - want[:, :3]).max() <= tol[0]
    assert np.abs(got[:, 3:] - want[:, 3:]).max() <= tol[1]
    np.testing.assert_allclose(got[[100, 700, 1200, 1900], 0], [3000, 4000, 5000, 6000], atol=1e-6)
    assert E.data["load"].shape == (res.n_samples // 4, 2, 15)


def test_truth_is_not_the_reduced_model(truth_models, rig):
    """Inverse-crime check: the estimator's model at the true loads and ball positions misses the truth."""
    res, _ = rig
    A = res.arrays
    k = np.arange(0, res.n_samples, 5)
    balls = ball_set(truth_models.bearing)
    _, fs = solve_flexible(balls, truth_models.ring, A["loads"][k], A["cage"][k])
    psi = balls.azimuth0 + A["cage"][k][:, balls.row]
    red = truth_models.reduced_strain.strain(balls.row, psi, fs.state.Q)
    diff = A["clean"][k] - red
    rms = np.sqrt(np.mean(diff ** 2))
    assert rms > 5 * UE, rms  # the noise is 1 µε
    assert np.abs(A["clean"]).max() > 50 * UE


def test_noise_gain_offset_in_the_log(truth_models, rig):
    res, _ = rig
    quiet = simulate(truth_models, "rig-case-1", 0.5, seed=7, keep_arrays=True,
                     settings=SimSettings(sensor=SensorSpec(noise_rms=0.0)))
    noise = res.arrays["strain"] - quiet.arrays["strain"]
    assert np.sqrt(np.mean(noise ** 2)) == pytest.approx(1 * UE, rel=0.05)
    assert abs(noise.mean()) < 0.05 * UE
    # everything else identical: gain and offset recovered from the noise-free log
    clean = quiet.arrays["clean"]
    g = np.array(res.sensor["gain"])
    off = quiet.arrays["strain"] - clean * g
    sn = res.sensor
    want = np.array(sn["bias"]) - np.array(sn["drift_amplitude"]) * np.expm1(-quiet.arrays["t"][:, None] / sn["drift_tau_s"])
    np.testing.assert_allclose(off, want, rtol=0, atol=1e-6 * UE)  # offset = bias + drift exactly
    np.testing.assert_allclose(off[0], sn["bias"], atol=1e-6 * UE)
    # the reduced ("noise only") sensor: gain exactly 1, no offset
    ns = draw_sensor(SensorSpec.noise_only(), np.random.default_rng(0), 8)
    assert np.all(ns.gain == 1) and np.all(ns.offset(np.array([0.0, 3600.0])) == 0)


def test_sensor_statistics_and_drift_bound():
    spec = SensorSpec()
    S = [draw_sensor(spec, np.random.default_rng(s), 8) for s in range(400)]
    gain = np.concatenate([s.gain for s in S])
    assert np.std(gain) == pytest.approx(0.02, rel=0.08) and abs(gain.mean() - 1) < 0.003
    bias = np.concatenate([s.bias for s in S])
    assert np.abs(bias).max() <= 10 * UE and np.abs(bias).max() > 9 * UE
    t = np.linspace(0, 4 * 3600, 2001)
    off = np.stack([s.offset(t) for s in S])  # (seed, t, gauge)
    assert np.abs(off).max() <= 20 * UE + 1e-15
    rate = np.abs(np.diff(off, axis=1) / np.diff(t)[None, :, None]).max()
    assert rate <= 3 * UE / 60 * 1.0001  # at most 3 µε per minute
    assert np.abs(off[:, -1] - off[:, 0]).max() > 5 * UE  # it does drift


def test_anti_alias_filter_attenuates_above_1khz():
    s = SimSettings()
    fi = s.sample_rate * s.oversample
    aa = AntiAlias(s)
    n = int(0.2 * fi)
    tau = (np.arange(n) - aa.preroll) / fi
    for f, lo, hi in ((1300.0, 0, 1e-3), (1050.0, 0, 1e-3), (300.0, 0.999, 1.001)):
        x = np.sin(2 * np.pi * f * tau)[:, None]
        aa = AntiAlias(s)
        y = aa(x)
        k0 = aa.preroll + aa.delay
        out = y[k0 + 2 * aa.delay::s.oversample, 0]  # skip the filter start-up
        t_out = tau[k0 + 2 * aa.delay::s.oversample] - aa.delay / fi
        amp = np.sqrt(2 * np.mean(out ** 2))
        assert lo <= amp <= hi, (f, amp)
        if f < 1000:  # delay compensated: in phase with the input at the output times
            np.testing.assert_allclose(out, np.sin(2 * np.pi * f * t_out), atol=2e-3)
    assert abs(AntiAlias(s).response([1200.0])[0]) < 1e-3


def test_faults_are_reported_by_the_reader(truth_models, tmp_path):
    path = tmp_path / "faults.mcap"
    res = simulate(truth_models, "faults", 1.0, seed=3, out=path, keep_arrays=True)
    f = json.loads(open_log(path).read_metadata()["flexbearing.truth"]["faults"])
    with open_log(path) as log:
        info = log.info()
        blocks = list(log.iter_blocks())
    n_gap = f["gap_first_sample_after"] - f["gap_first_missing_sample"]
    assert n_gap == 60
    assert len(info.gaps) == 1 and info.gaps[0].missing_samples == n_gap
    assert info.n_samples == 2000 - n_gap == res.n_samples
    dead = f["dead_gauge"]
    valid = np.concatenate([b.valid for b in blocks])
    t = np.concatenate([b.t for b in blocks])
    assert not valid[t >= f["dead_from_sample"] / FS, dead].any()
    assert valid[t < f["dead_from_sample"] / FS, dead].mean() > 0.99
    assert info.masked_per_gauge[dead] >= 2000 - f["dead_from_sample"]
    assert sum(info.masked_per_gauge) - info.masked_per_gauge[dead] >= 1  # NaN and saturating spikes
    x = np.concatenate([b.strain for b in blocks])
    assert np.isnan(x).any()
    A = res.arrays
    resid = (A["strain"] - A["clean"] * np.array(res.sensor["gain"]))[A["written"]]
    live = np.ones(8, bool)
    live[dead] = False
    n_out = np.sum(np.abs(resid[:, live]) > 30 * UE)
    assert n_out >= 0.5 * f["spikes"] * 7 / 8 - 3


def test_reduced_truth_reproduces_the_estimator_model(truth_models, tmp_path):
    path = tmp_path / "twin.mcap"
    T = 0.1
    s0 = SimSettings(sensor=SensorSpec(noise_rms=0.0))
    res = simulate(truth_models, "rig-case-2", T, seed=5, out=path, truth_model="reduced", settings=s0)
    with open_log(path) as log:
        x = np.concatenate([b.strain for b in log.iter_blocks()])
        L = log.read_topic("/truth/loads")
        C = log.read_topic("/truth/cage")
        assert log.info().metadata.truth_model == "reduced"
    F = np.stack([L.data[k] for k in ("fx", "fy", "fz", "mx", "my")], -1)
    np.testing.assert_array_equal(F, SCENARIOS["rig-case-2"].loads(L.t, T))
    balls = ball_set(truth_models.bearing)
    cage = np.repeat(C.data["angle_rad"][:, None], 2, axis=1)
    _, fs = solve_flexible(balls, truth_models.ring, F, cage)
    eps = truth_models.reduced_strain.strain(balls.row, balls.azimuth0 + cage[:, balls.row], fs.state.Q)
    assert np.abs(x - eps).max() < 1e-6 * UE
    noisy = simulate(truth_models, "rig-case-2", T, seed=5, truth_model="reduced", keep_arrays=True)
    d = noisy.arrays["strain"] - x
    assert np.sqrt(np.mean(d ** 2)) == pytest.approx(UE, rel=0.1)
    # nominal cage ratio, no slip
    w = noisy.arrays["shaft_speed"]
    from flexbearing.model import nominal_cage_ratio
    np.testing.assert_allclose(noisy.arrays["cage_rate"][:, 0], nominal_cage_ratio(truth_models.bearing.rows[0]) * w)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenarios_within_capacity(truth_models, name):
    """The programme over its default duration is carried by the rigid model (which overestimates the peak
    ball load) with the worst preload deviation; the simulator itself checks every truth solve."""
    sc = SCENARIOS[name]
    t = np.linspace(0, sc.duration, 241)
    F = sc.loads(t, sc.duration)
    assert F.shape == (t.size, 5) and np.all(np.isfinite(F))
    for dz in (-5e-6, 5e-6):
        b = truth_models.bearing.replace(axial_interference=truth_models.bearing.axial_interference + dz)
        balls = ball_set(b)
        for cage in (0.0, 0.2):
            st = solve_rigid(balls, F, np.full((t.size, 2), cage))
            from flexbearing.model import ball_state
            cap = capacity(balls, ball_state(balls, st.displacement, np.full((t.size, 2), cage)))
            assert np.all(cap.ok), (name, cap.max_pressure.max())
    w = sc.speed(t, sc.duration)
    assert np.all(w > 0) and np.all(w <= 1500 * 2 * np.pi / 60 + 1e-9)
    if name == "manoeuvre":
        assert np.all(np.ptp(F, axis=0) > [2000, 4000, 5000, 100, 1500])
        rpm = w * 60 / (2 * np.pi)
        assert rpm.min() == pytest.approx(300, abs=1) and rpm.max() == pytest.approx(1500, abs=1)
    if name == "contact-loss":
        st = solve_rigid(ball_set(truth_models.bearing), F[120], np.zeros(2))
        from flexbearing.model import ball_state
        Q = ball_state(ball_set(truth_models.bearing), st.displacement, np.zeros(2)).Q
        assert np.sum(Q <= 0) >= 4


def test_overload_raises(truth_models):
    big = Scenario("overload", "too much", lambda t, T: np.broadcast_to([15e3, 0, 15e3, 5e3, 0], np.shape(t) + (5,)),
                   lambda t, T: np.full(np.shape(t), 100.0), 0.05)
    with pytest.raises(CapacityError, match="capacity"):
        simulate(truth_models, big, 0.01, seed=0)


def test_cage_follows_loaded_ratio_within_slip(truth_models, rig):
    res, _ = rig
    A = res.arrays
    dev = draw_deviations(DeviationSpec(), np.random.default_rng(np.random.SeedSequence(7).spawn(6)[0]), 8,
                          truth_models.gauge_radius)
    assert dev.to_dict() == res.deviations
    tr = DeviatedBearing(truth_models, dev, SimSettings())
    F = SCENARIOS["rig-case-1"].loads(np.zeros(1), 1.0)[0]
    cage = np.linspace(0, 2 * np.pi / 15, 8, endpoint=False)[:, None] + np.zeros(2)
    _, ref = solve_reference(tr.balls, tr.race, np.broadcast_to(F, (8, 5)), cage)
    ratio = loaded_cage_ratio(tr.balls, ref.state).mean(axis=0)
    assert np.all(np.abs(ratio - 0.4227) > 2e-4)  # the load moves the ratio off the nominal one
    bound = SimSettings().slip or SCENARIOS["rig-case-1"].slip
    mean_rate = (A["cage"][-1] - A["cage"][0]) / (A["t"][-1] - A["t"][0])
    mean_w = (A["shaft_angle"][-1] - A["shaft_angle"][0]) / (A["t"][-1] - A["t"][0])
    rel = mean_rate / (ratio * mean_w) - 1
    assert np.all(np.abs(rel) <= bound.bound + 1e-4), rel
    assert np.all(rel < 0)  # the default mean slip is negative (cage lags)
    assert np.abs(A["slip"]).max() <= bound.bound
    # large slip in the 'slip' scenario
    sp = slip_function(SCENARIOS["slip"].slip, np.random.default_rng(1))(np.linspace(0, 4, 400))
    assert sp.max() <= -0.02 + 1e-12 and sp.min() >= -0.06 - 1e-12


def test_slip_scenario_cage_lags(truth_models):
    res = simulate(truth_models, "slip", 0.1, seed=2, keep_arrays=True)
    A = res.arrays
    rel = A["cage_rate"][:, 0] / A["shaft_speed"] / 0.42 - 1
    assert rel.max() < -0.015


def test_phase_grid_matches_direct_solve(truth_models):
    """The shortcut against solve_reference at every checked sample (stated in docs/simulator.md)."""
    for name, T in (("rig-case-1", 0.3), ("contact-loss", 0.6)):
        e = shortcut_error(truth_models, name, T, seed=4, n_check=24)
        assert e["strain"] < 0.5 * UE, (name, e)
        assert e["element_load_N"] < 15.0, (name, e)
        assert max(e["displacement"][:3]) < 0.1e-6 and max(e["displacement"][3:]) < 2e-6


def test_cli_list_and_run(truth_models, tmp_path, monkeypatch, capsys):
    from flexbearing.replay.cli import build_parser

    parser = build_parser()
    # the sub-command imports the FE bundle when it runs: stand in the session's truth models for it (there
    # is no public hook; this patches the private module by name in sys.modules)
    fake = types.ModuleType("flexbearing.replay.simulator._truth")
    fake.default_truth_models = lambda ib=None, progress=None: truth_models
    monkeypatch.setitem(sys.modules, "flexbearing.replay.simulator._truth", fake)
    args = parser.parse_args(["simulate", "--list"])
    assert args.handler(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == list(SCENARIOS)
    out = tmp_path / "cli.mcap"
    args = parser.parse_args(["simulate", "--scenario", "rig-case-1", "--duration", "0.05", "--seed", "3",
                              "--out", str(out), "--json"])
    assert args.handler(args) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n_samples"] == 100 and d["seed"] == 3 and d["truth_model"] == "reference"
    assert open_log(out).info().n_samples == 100
