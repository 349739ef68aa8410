"""Value checks of calibrations and replay configs (issue 17, items 5 and 8).

A calibration value outside what the fit assumes (``interference_m = 1.0`` replayed with Fx RMSE 2e8 N),
of the wrong type (a string coerced to a number) or a ``[ukf]`` value of the wrong type (a traceback deep in
the filter) is refused when the file is read: one line naming the file, the table, the key (and the
gauge), the value and the bound; the CLI exits 2. No FE study is needed: the checks run before the filter
is built.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from flexbearing.estimator import BearingMHEConfig, BearingUKFConfig, CalibrationPrior, GaugeCalibration
from flexbearing.model import ConfigError
from flexbearing.replay import load_replay_config, read_calibration, write_calibration
from flexbearing.replay.cli import main

REC = Path(__file__).resolve().parents[2] / "recordings"
NAMES = ("outboard@0", "outboard@90", "outboard@180", "outboard@270",
         "inboard@0", "inboard@90", "inboard@180", "inboard@270")


def _cal(**kw) -> GaugeCalibration:
    """Values like those `flexbearing calibrate` writes (demo calibration of recordings/calibration.mcap)."""
    d = dict(names=NAMES, gain=np.linspace(0.97, 1.04, 8), dz=np.linspace(-4e-4, 5.7e-4, 8),
             dpsi=np.linspace(-6.4e-3, 7.6e-3, 8), interference=1.22e-6, sigma_gain=np.full(8, 7e-4),
             sigma_dz=np.full(8, 4e-5), sigma_dpsi=np.full(8, 8e-4), sigma_interference=6.4e-8,
             residual_rms=np.full(8, 1.2e-6), n_samples=1024, shapes=6, bearing="HBU3",
             bearing_hash="b227fb8791b4a1cc")
    d.update(kw)
    return GaugeCalibration(**d)


def _bad_file(tmp_path, key, value, name="bad.toml") -> Path:
    """A calibration file written by write_calibration with the line of ``key`` replaced."""
    p = tmp_path / name
    write_calibration(_cal(), p, {"logs": ["cal.mcap"]})
    text = p.read_text()
    new, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, count=1, flags=re.M)
    assert n == 1, key
    p.write_text(new)
    return p


def _one_line_error(exc_info, *parts):
    msg = str(exc_info.value)
    assert "\n" not in msg, msg
    for part in parts:
        assert part in msg, (part, msg)
    return msg


def _per_gauge(values) -> str:
    return "[" + ", ".join(values) + "]"


# --- calibration values ------------------------------------------------------------------------------

def test_interference_of_one_metre_is_refused_by_the_cli(tmp_path, capsys):
    bad = _bad_file(tmp_path, "interference_m", "1.0")
    code = main(["replay", str(REC / "rig-case-1.mcap"), "--calibration", str(bad), "--duration", "0.1"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("flexbearing replay: error:"), err
    for part in ("bad.toml", "[calibration]", "interference_m", "1.0", "±2e-05 m"):
        assert part in err, (part, err)


@pytest.mark.parametrize("key, value, parts", [
    ("dz_m", _per_gauge(["1.0"] + ["0.0"] * 7), ("dz_m", "dz[0]", "outboard@0", "1.0 m", "±0.002 m")),
    ("dz_m", _per_gauge(["0.0"] * 7 + ["-2.5e-3"]), ("dz_m", "dz[7]", "inboard@270", "-0.0025 m", "±0.002 m")),
    ("dpsi_rad", _per_gauge(["0.0"] * 3 + ["10.0"] + ["0.0"] * 4), ("dpsi_rad", "dpsi[3]", "10.0 rad", "±0.1 rad")),
    ("dpsi_rad", "10", ("dpsi_rad", "expected 8 finite values", "got 10")),
    ("interference_m", "-3e-5", ("interference_m", "-3e-05 m", "±2e-05 m")),
    ("gain", _per_gauge(["1.0"] * 5 + ["2.0"] + ["1.0"] * 2), ("gain[5]", "2.0 is outside (0.5, 1.5)")),
    ("gain", _per_gauge(["-1.0"] + ["1.0"] * 7), ("gain[0]", "-1.0 is outside (0.5, 1.5)")),
])
def test_out_of_bound_calibration_values(tmp_path, key, value, parts):
    bad = _bad_file(tmp_path, key, value)
    with pytest.raises(ConfigError) as e:
        read_calibration(bad)
    _one_line_error(e, "bad.toml: [calibration]", *parts)


@pytest.mark.parametrize("key, value, parts", [
    ("interference_m", '"1e-6"', ("interference_m", "expected a number [m]", '"1e-6"')),
    ("gain", _per_gauge(['"1.0"'] + ["1.0"] * 7), ("gain[0]", "expected a number", '"1.0"')),
    ("dz_m", _per_gauge(["true"] + ["0.0"] * 7), ("dz_m", "dz[0]", "expected a number [m]", "got true")),
    ("interference_m", "[1e-6]", ("interference_m", "expected a number [m]", "[1e-06]")),
    ("dz_m", _per_gauge(["[0.0]"] + ["0.0"] * 7), ("dz_m", "dz[0]", "expected a number [m]", "[0.0]")),
    ("dz_m", '"0.0"', ("dz_m", "expected 8 finite values [m] (one per gauge)", '"0.0"')),
    ("n_samples", '"1024"', ("n_samples", "expected an integer >= 0", '"1024"')),
    ("shapes", "6.0", ("shapes", "expected an integer >= 0", "6.0")),
    ("bearing", "1", ("bearing", "expected a string", "got 1")),
])
def test_wrong_type_is_refused_not_coerced(tmp_path, key, value, parts):
    bad = _bad_file(tmp_path, key, value)
    with pytest.raises(ConfigError) as e:
        read_calibration(bad)
    _one_line_error(e, "bad.toml: [calibration]", *parts)


@pytest.mark.parametrize("key, value, parts", [
    ("sigma_dz_m", _per_gauge(["-1e-5"] + ["3e-5"] * 7), ("sigma_dz_m", "sigma_dz[0]", "-1e-05 m", "[0, 0.002] m")),
    ("sigma_gain", _per_gauge(["1e-3"] * 7 + ["-1e-3"]), ("sigma_gain[7]", "-0.001", "[0, 0.5]")),
    ("sigma_interference_m", "-1e-8", ("sigma_interference_m", "-1e-08 m", "[0, 2e-05] m")),
    ("residual_rms", _per_gauge(["1e-6"] * 2 + ["-1e-6"] + ["1e-6"] * 5), ("residual_rms[2]", "-1e-06 m/m")),
    ("n_samples", "-5", ("n_samples", "expected an integer >= 0", "-5")),
])
def test_negative_values_are_refused(tmp_path, key, value, parts):
    bad = _bad_file(tmp_path, key, value)
    with pytest.raises(ConfigError) as e:
        read_calibration(bad)
    _one_line_error(e, "bad.toml: [calibration]", *parts)


@pytest.mark.parametrize("key, value, parts", [
    ("dz_m", _per_gauge(["0.0"] + ["nan"] + ["0.0"] * 6), ("dz_m", "dz[1]", "expected a finite number [m]", "nan")),
    ("interference_m", "inf", ("interference_m", "expected a finite number [m]", "inf")),
    ("gain", _per_gauge(["1.0"] * 7), ("gain: expected 8 finite values", "got 7")),
    ("dpsi_rad", _per_gauge(["0.0"] * 9), ("dpsi_rad", "expected 8 finite values [rad]", "got 9")),
    ("sigma_dpsi_rad", _per_gauge(["1e-4"] * 3), ("sigma_dpsi_rad", "expected 8 finite values [rad]", "got 3")),
])
def test_nan_and_wrong_length(tmp_path, key, value, parts):
    bad = _bad_file(tmp_path, key, value)
    with pytest.raises(ConfigError) as e:
        read_calibration(bad)
    _one_line_error(e, "bad.toml: [calibration]", *parts)


def test_unknown_keys_and_tables_still_refused(tmp_path):
    p = tmp_path / "bad.toml"
    write_calibration(_cal(), p)
    p.write_text(p.read_text().replace("[calibration]\n", "[calibration]\ngains = [1.0]\n"))
    with pytest.raises(ConfigError) as e:
        read_calibration(p)
    _one_line_error(e, "bad.toml", "unknown key", "gains")
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("calibration = 5\n")
    with pytest.raises(ConfigError) as e:
        load_replay_config(cfg)
    _one_line_error(e, "cfg.toml", "[calibration]", "expected a table")


def test_calibration_table_in_a_replay_config_is_checked(tmp_path):
    cal = _bad_file(tmp_path, "dz_m", _per_gauge(["0.0"] * 4 + ["0.01"] + ["0.0"] * 3), name="cal.toml")
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[ukf]\nshapes = 6\n\n" + cal.read_text())
    with pytest.raises(ConfigError) as e:
        load_replay_config(cfg)
    _one_line_error(e, "cfg.toml: [calibration] dz_m", "dz[4]", "inboard@0", "0.01 m", "±0.002 m")


def test_the_constructor_checks_too():
    """The Python API (GaugeCalibration(...)) refuses what the file reader refuses, naming the field."""
    for kw, parts in ((dict(dz=[1.0] + [0.0] * 7), ("dz[0]", "1.0 m", "±0.002 m")),
                      (dict(dpsi=np.full(8, 10.0)), ("dpsi[0]", "10.0 rad", "±0.1 rad")),
                      (dict(interference=1.0), ("interference", "1.0 m", "±2e-05 m")),
                      (dict(gain=["1.0"] * 8), ("gain[0]", "expected a number", '"1.0"')),
                      (dict(gain=np.array([True] * 8)), ("gain[0]", "expected a number", "true")),
                      (dict(sigma_dz=np.full(8, -1e-5)), ("sigma_dz[0]", "-1e-05 m")),
                      (dict(dz=np.zeros((2, 4))), ("dz: expected 8 finite values",)),
                      (dict(names=[]), ("names: expected a list of gauge names",)),
                      (dict(interference=np.nan), ("interference: expected a finite number",))):
        with pytest.raises(ValueError) as e:
            _cal(**kw)
        _one_line_error(e, *parts)


def test_valid_calibration_round_trips(tmp_path):
    """What calibrate writes passes, exactly; so do values just inside every bound."""
    for cal in (_cal(), _cal(dz=np.full(8, -2e-3), dpsi=np.full(8, 0.1), interference=-2e-5, gain=np.full(8, 1.49),
                             sigma_dz=np.full(8, 2e-3), sigma_interference=2e-5, residual_rms=[]),
                GaugeCalibration(NAMES, [1] * 8, [0] * 8, [0] * 8)):  # TOML integers are numbers
        p = tmp_path / "cal.toml"
        write_calibration(cal, p, {"logs": ["cal.mcap"], "stride": 4})
        back = read_calibration(p)
        for k in ("gain", "dz", "dpsi", "sigma_gain", "sigma_dz", "sigma_dpsi", "residual_rms"):
            np.testing.assert_array_equal(getattr(back, k), getattr(cal, k))
        assert (back.names, back.interference, back.sigma_interference, back.n_samples, back.shapes,
                back.bearing, back.bearing_hash) == (cal.names, cal.interference, cal.sigma_interference,
                                                     cal.n_samples, cal.shapes, cal.bearing, cal.bearing_hash)
        assert load_replay_config(None, calibration=p).calibration.names == NAMES


def test_the_fit_cannot_reach_beyond_the_bounds():
    """A prior whose search would end outside the checks is refused before the fit runs."""
    CalibrationPrior()
    CalibrationPrior(interference_range=0.0)
    with pytest.raises(ValueError, match="interference_range"):
        CalibrationPrior(interference_range=20e-6)
    with pytest.raises(ValueError, match="dz"):
        CalibrationPrior(dz=5e-3)
    with pytest.raises(ValueError, match="gain: expected a finite number > 0"):
        CalibrationPrior(gain="0.05")


# --- [ukf] and [mhe] values --------------------------------------------------------------------------

def test_wrong_type_ukf_value_is_one_line_with_exit_2(tmp_path, capsys):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('[ukf]\nharmonics = "3"\n')  # a traceback from inside the ring model before
    code = main(["replay", str(REC / "rig-case-1.mcap"), "--config", str(cfg), "--duration", "0.1"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err == f'flexbearing replay: error: {cfg}: [ukf] harmonics: expected an integer, got "3"\n'


@pytest.mark.parametrize("table, line, parts", [
    ("ukf", 'noise_rms = "1e-6"', ("[ukf] noise_rms", "expected a number", '"1e-6"')),
    ("ukf", "shapes = 6.5", ("[ukf] shapes", "expected an integer", "6.5")),
    ("ukf", 'bias_states = "no"', ("[ukf] bias_states", "expected true or false", '"no"')),
    ("ukf", "tol = true", ("[ukf] tol", "expected a number", "true")),
    ("ukf", "gate = 3", ("[ukf] gate", "expected a string", "got 3")),
    ("ukf", 'q_loads = [1e6, 1e6, "1e6", 1e4, 1e4]', ("[ukf] q_loads[2]", "expected a number", '"1e6"')),
    ("ukf", "q_loads = 1e6", ("[ukf] q_loads", "expected an array of 5 numbers", "1000000.0")),
    ("ukf", "sigma0_loads = [500, 500, 500, 50]", ("[ukf] sigma0_loads", "expected an array of 5 numbers", "got 4")),
    ("ukf", "acquire_s = [0.03]", ("[ukf] acquire_s", "expected a number", "[0.03]")),
    ("ukf", "alpha = nan", ("[ukf] alpha", "expected a finite number", "nan")),
    ("ukf", "noise_rms = inf", ("[ukf] noise_rms", "expected a finite number", "inf")),
    ("ukf", "sigma0_position = -1e-4", ("[ukf] sigma0_position", ">= 0", "-0.0001")),
    ("ukf", "sigma0_loads = [500, 500, 500, 50, -50]", ("[ukf] sigma0_loads[4]", ">= 0", "-50")),
    ("ukf", "q_position = -1.0", ("[ukf] q_position", ">= 0", "-1.0")),
    ("ukf", "max_iter = 0", ("[ukf] max_iter", ">= 1", "got 0")),
    ("ukf", "maneuver_fraction = 1.5", ("[ukf] maneuver_fraction", "in [0, 1]", "1.5")),
    ("ukf", "gate_probability = 1.0", ("[ukf] gate_probability", "in (0, 1)", "1.0")),
    ("mhe", 'window = "40"', ("[mhe] window", "expected an integer", '"40"')),
    ("mhe", "window = 0", ("[mhe] window", ">= 2", "got 0")),
    ("mhe", "window = 10\nstride = 20", ("[mhe]", "stride <= window")),
    ("mhe", "noise_rms = -1e-6", ("[mhe] noise_rms", ">= 0", "-1e-06")),
    ("mhe", "lost_nis = -1", ("[mhe] lost_nis", ">= 0", "-1")),
    ("mhe", "load_limit = 5", ("[mhe] load_limit", "expected an array of 5 numbers", "got 5")),
    ("mhe", "relin_threshold = [1, 2]", ("[mhe] relin_threshold", "expected an array of 5 numbers", "got 2")),
    ("mhe", 'huber_process = "3"', ("[mhe] huber_process", "expected a number", '"3"')),
])
def test_bad_config_values(tmp_path, table, line, parts):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(f"[{table}]\n{line}\n")
    with pytest.raises(ConfigError) as e:
        load_replay_config(cfg)
    _one_line_error(e, "cfg.toml", *parts)


def test_config_tables_unknown_keys_and_non_tables(tmp_path):
    cfg = tmp_path / "cfg.toml"
    for text, parts in (("[ukf]\nnoise = 1e-6\n", ("[ukf]", "unknown key", "noise")),
                        ("[mhe]\nwindw = 40\n", ("[mhe]", "unknown key", "windw")),
                        ("ukf = 5\n", ("[ukf]", "expected a table")),
                        ("mhe = [1, 2]\n", ("[mhe]", "expected a table"))):
        cfg.write_text(text)
        with pytest.raises(ConfigError) as e:
            load_replay_config(cfg)
        _one_line_error(e, "cfg.toml", *parts)


def test_valid_configs_still_load(tmp_path):
    """Defaults round-trip; TOML integers where floats are expected, numpy values from Python dicts."""
    assert BearingUKFConfig.from_dict(BearingUKFConfig().to_dict()) == BearingUKFConfig()
    assert BearingMHEConfig.from_dict(BearingMHEConfig().to_dict()) == BearingMHEConfig()
    u = BearingUKFConfig.from_dict({"alpha": 1, "q_loads": np.ones(5), "shapes": np.int64(4), "harmonics": None})
    assert u.q_loads == (1.0,) * 5 and u.shapes == 4 and u.harmonics is None
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[ukf]\nshapes = 4\nharmonics = 6\nnoise_rms = 1e-6\nsigma0_loads = [500, 500, 500, 50, 50]\n"
                   "speed_rpm = -800\n\n[mhe]\nwindow = 20\nstride = 5\nhuber = 0\nload_limit = [1e4, 1e4, 1e4, 1e3, 1e3]\n")
    c = load_replay_config(cfg)
    assert (c.ukf.shapes, c.ukf.harmonics, c.ukf.speed_rpm, c.mhe.window, c.mhe.huber) == (4, 6, -800, 20, 0)
