"""Sensor health (replay/formats/_health.py) and the runs it protects: the probe rows of docs/robustness.md that
are about the content of a log (a stuck gauge, no signal, a unit mix-up, a wrong shaft speed), each on a copy of
the shipped ``rig-case-1`` log damaged through the public writer (tests/replay/damage.py).

Tolerances: a stuck gauge masked must leave Fx, Fy, Fz within twice the clean log's RMSE or clean + 500 N (the
issue's bound); a wrong shaft speed recovered from the strain must give the clean log's accuracy within 10 %.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexbearing.model import hbu3, nominal_cage_ratio
from flexbearing.replay import GaugeMonitor, UnusableLogError, ball_pass_line, check_health, open_log
from flexbearing.replay.cli import main

REC = Path(__file__).resolve().parents[2] / "recordings"
CLEAN = REC / "rig-case-1.mcap"
_spec = importlib.util.spec_from_file_location("_damage", Path(__file__).with_name("damage.py"))
damage = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(damage)

RHO = nominal_cage_ratio(hbu3().rows[0])
Z = hbu3().rows[0].n_balls


def _stuck(t, x):
    x[:, 3] = 1.234e-4
    return x


DAMAGE = {
    "stuck": dict(strain=_stuck),
    "zero": dict(strain=lambda t, x: 0 * x),
    "nan": dict(strain=lambda t, x: x * np.nan),
    "ue_as_mm": dict(strain=lambda t, x: x * 1e6),
    "mm_as_ue": dict(units="microstrain"),
    "speed0": dict(speed=lambda t, w: 0 * w),
    "speed2": dict(speed=lambda t, w: 2 * w),
}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("damaged")
    return {k: damage.rewrite(CLEAN, d / f"{k}.mcap", **kw) for k, kw in DAMAGE.items()}


def _health(path):
    with open_log(path) as lg:
        return check_health(lg, n_balls=(Z, Z), cage_ratio=(RHO, RHO))


def _replay(*args):
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        code = main(["replay", *map(str, args), "--json"])
    return code, (json.loads(buf.getvalue()) if code == 0 else None), err.getvalue()


def test_clean_logs_are_healthy():
    for p in sorted(REC.glob("*.mcap")):
        r = _health(p)
        assert r.flat_gauges == () and r.warnings == [], p
        # the ball-pass line at Z ρ f_shaft (1000 rpm: 105.7 Hz nominal), within 1 %
        assert r.ball_pass_hz == pytest.approx(Z * RHO * 1000 / 60, rel=0.01)
        assert not r.track_speed_from_strain


def test_ball_pass_line_of_a_synthetic_ripple():
    fs, f0 = 2000.0, 87.3
    t = np.arange(2000) / fs
    rng = np.random.default_rng(3)
    x = 2e-5 * np.sin(2 * np.pi * 1.5 * t)[:, None] + 5e-6 * np.maximum(np.sin(2 * np.pi * f0 * t), 0)[:, None] \
        + 1e-6 * rng.standard_normal((t.size, 4))
    f, prom = ball_pass_line(x, fs)
    assert f == pytest.approx(f0, abs=0.1) and prom > 100
    # narrow ball pulses at a low speed: their harmonics (weighted by f² in the difference) are not taken for
    # the ball pass, nor is the difference's blue noise
    for fb, width in ((30.0, 0.05), (15.0, 0.03)):
        pulse = np.exp(-((((t * fb) % 1.0) - 0.5) / width) ** 2)
        x = 5e-6 * pulse[:, None] * np.array([1.0, 0.5, 0.8, 0.3]) + 1e-6 * rng.standard_normal((t.size, 4))
        f, prom = ball_pass_line(x, fs)
        assert f == pytest.approx(fb, abs=0.2) and prom > 20, (fb, f, prom)
    f, prom = ball_pass_line(1e-6 * rng.standard_normal((2000, 4)), fs)
    assert prom < 20  # white noise has no line


@pytest.mark.parametrize("kind, words", [
    ("zero", "every gauge is constant, flat or dead"),
    ("nan", "every sample of every gauge is NaN"),
    ("ue_as_mm", "look like microstrain stored as m/m"),
    ("mm_as_ue", "1e6 too small"),
])
def test_no_usable_signal_is_an_error_with_the_cause(logs, kind, words):
    with pytest.raises(UnusableLogError, match=words) as e:
        _health(logs[kind])
    assert str(logs[kind]) in str(e.value) and "\n" not in str(e.value)


def test_stuck_gauge_found_and_named(logs):
    r = _health(logs["stuck"])
    assert r.flat_gauges == (3,)
    assert len(r.warnings) == 1 and "gauge 3 (outboard@270) stuck at 0.0001234" in r.warnings[0]


@pytest.mark.parametrize("kind, factor", [("speed0", 0.0), ("speed2", 2.0)])
def test_shaft_speed_against_the_strain(logs, kind, factor):
    r = _health(logs[kind])
    assert r.track_speed_from_strain and "/shaft: speed" in r.warnings[0]
    # the strain's speed is the true 1000 rpm within 1 % (nominal cage ratio vs the loaded one)
    assert r.strain_speed_rad_s == pytest.approx(1000 * 2 * math.pi / 60, rel=0.01)
    assert r.shaft_speed_rad_s == pytest.approx(factor * 1000 * 2 * math.pi / 60)


def test_gauge_monitor_masks_a_stuck_run_from_its_start():
    fs = 2000.0
    rng = np.random.default_rng(0)
    x = 1e-6 * rng.standard_normal((3000, 2))
    x[1000:2500, 1] = 7e-6  # stuck for 0.75 s, then moving again
    t = np.arange(3000) / fs
    mon = GaugeMonitor(2, fs, source="log")
    masks = [mon.mask(t[k:k + 137], x[k:k + 137], np.ones((min(137, 3000 - k), 2), bool))
             for k in range(0, 3000, 137)]  # blocks that do not align with the run
    m = np.concatenate(masks)
    assert not m[:, 0].any()
    assert m[1000:2500, 1].all() and not m[:1000, 1].any() and not m[2500:, 1].any()
    assert len(mon.warnings) == 2 and "stuck at 7e-06 m/m from t = 0.500 s" in mon.warnings[0]
    assert "moving again" in mon.warnings[1]
    # a run shorter than STUCK_S (20 samples at 2 kHz) is not a stuck gauge
    y = 1e-6 * rng.standard_normal((500, 1))
    y[100:115, 0] = 0.0
    assert not GaugeMonitor(1, fs).mask(t[:500], y, np.ones((500, 1), bool)).any()


@pytest.fixture(scope="module")
def clean_run(fe_cache):
    code, res, _ = _replay(CLEAN)
    assert code == 0
    return res


def _rmse(res):
    return {k: res["accuracy"][k]["rmse"] for k in ("Fx", "Fy", "Fz")}


def test_stuck_gauge_replays_masked_within_bound(logs, clean_run, tmp_path):
    from flexbearing.replay import read_recording, recording_summary

    code, res, err = _replay(logs["stuck"], "--rrd", tmp_path / "stuck.rrd")
    assert code == 0
    assert any("gauge 3 (outboard@270) stuck" in w for w in res["warnings"])
    # and in the recording, as a text log at the time it names
    assert "/warnings/ukf" in json.dumps(recording_summary(read_recording(tmp_path / "stuck.rrd")), default=str)
    assert res["masked_gauges"]["3"]["invalid_samples"] == res["n_samples"]
    clean = _rmse(clean_run)
    for k, v in _rmse(res).items():
        assert v <= max(2 * clean[k], clean[k] + 500.0), (k, v, clean[k])


def test_wrong_shaft_speed_is_warned_and_tracked_from_the_strain(logs, clean_run):
    code, res, _ = _replay(logs["speed0"])
    assert code == 0 and any("/shaft: speed 0 rad/s disagrees" in w for w in res["warnings"])
    assert res["health"]["track_speed_from_strain"]
    assert res["accuracy"] is not None and res["burn_in_s"] < 0.2  # not silently null
    clean = _rmse(clean_run)
    for k, v in _rmse(res).items():
        assert v == pytest.approx(clean[k], rel=0.1), k


@pytest.mark.parametrize("kind", ["zero", "nan", "ue_as_mm"])
def test_replay_without_signal_exits_2_and_writes_nothing(logs, kind, tmp_path, fe_cache):
    out = tmp_path / "est.mcap"
    code, _, err = _replay(logs[kind], "--out", out)
    assert code == 2 and "no usable signal" in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not list(tmp_path.iterdir())


def test_calibrate_refuses_a_log_without_signal(logs, tmp_path, fe_cache):
    out = tmp_path / "cal.toml"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["calibrate", str(logs["nan"]), "--out", str(out)]) == 2
    assert "no usable signal" in err.getvalue() and not out.exists()


def test_log_info_reports_health(logs, capsys):
    assert main(["log", "info", str(logs["stuck"]), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["health"]["flat_gauges"] == [3] and any("gauge 3" in w for w in d["warnings"])
    assert main(["log", "info", str(logs["zero"]), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["health"]["usable"] is False and "no usable signal" in d["warnings"][0]


def test_calibrate_refuses_loads_that_do_not_vary(tmp_path, fe_cache):
    """rig-case-1 holds one load: no fit can tell a gauge's gain from its place and the preload."""
    out = tmp_path / "cal.toml"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["calibrate", str(CLEAN), "--out", str(out)]) == 2
    assert "the applied loads hardly vary" in err.getvalue() and not out.exists()


def test_a_log_shorter_than_the_acquisition_is_refused(tmp_path, fe_cache):
    one = damage.rewrite(CLEAN, tmp_path / "one.mcap", t_end=0.0004)
    code, _, err = _replay(one, "--out", tmp_path / "est.mcap")
    assert code == 2 and "1 strain sample per gauge" in err and "needs at least 61" in err
    assert not (tmp_path / "est.mcap").exists()


def test_calibrate_refuses_a_gauge_it_cannot_fit(tmp_path, fe_cache):
    """A gauge stuck through the calibration run is masked in every sample: its gain and place have no data."""
    log = damage.rewrite(REC / "calibration.mcap", tmp_path / "cal-stuck.mcap", strain=_stuck)
    out = tmp_path / "cal.toml"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["calibrate", str(log), "--out", str(out)]) == 2
    assert "gauge 3 (outboard@270) usable in 0 % of the calibration samples" in err.getvalue()
    assert not out.exists()
