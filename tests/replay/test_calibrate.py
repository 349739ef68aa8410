"""``flexbearing calibrate`` and ``replay --calibration`` (replay/_calibrate.py, replay/_replay.py).

End to end on the real FE models: the shipped calibration run of the bearing of the shipped sample log
(seed 1: same deviations and gauges), fitted, then the shipped rig-case-1 log replayed with and without
it. Without it the gauges' mounting and gain errors bias the forces (Fx ≈ 600 N RMSE); with it
the targets of issue 5 hold (measured: Fx 198, Fy 130, Fz 142 N, Mx 13, My 32 N m). Plus the file format
and its error paths.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from flexbearing.estimator import GaugeCalibration
from flexbearing.replay import read_calibration, write_calibration
from flexbearing.model import ConfigError
from flexbearing.replay import load_replay_config
from flexbearing.replay.cli import main

REC = Path(__file__).resolve().parents[2] / "recordings"
NAMES = ("outboard@0", "outboard@90", "outboard@180", "outboard@270",
         "inboard@0", "inboard@90", "inboard@180", "inboard@270")


def _cal(**kw):
    d = dict(names=NAMES, gain=np.full(8, 1.01), dz=np.linspace(-2e-4, 2e-4, 8), dpsi=np.full(8, 1e-3),
             interference=1.5e-6, sigma_dz=np.full(8, 3e-5), n_samples=100)
    d.update(kw)
    return GaugeCalibration(**d)


def test_file_roundtrip_atomic_and_config(tmp_path):
    p = tmp_path / "cal.toml"
    write_calibration(_cal(), p, {"logs": ["rüttel-prüfstand ✓ 😀.mcap"], "stride": np.int64(4)})
    assert [f.name for f in tmp_path.iterdir()] == ["cal.toml"]  # no temporary left behind
    umask = os.umask(0)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask  # as open() would make it, not mkstemp's 0600
    from flexbearing.replay import read_toml

    assert read_toml(p)["calibration_provenance"]["logs"] == ["rüttel-prüfstand ✓ 😀.mcap"]
    back = read_calibration(p)
    np.testing.assert_array_equal(back.dz, _cal().dz)
    assert back.interference == 1.5e-6 and back.names == NAMES
    # replay config: the calibration's posterior σ replaces the mounting tolerance of the position states...
    cfg = load_replay_config(None, calibration=p)
    assert cfg.calibration is not None and cfg.calibration_source == str(p)
    assert cfg.ukf.sigma0_position == pytest.approx(3e-5)
    # ... unless [ukf] sets it; a [calibration] table inside the config works too
    c2 = tmp_path / "cfg.toml"
    c2.write_text("[ukf]\nsigma0_position = 1e-4\n\n" + p.read_text())
    cfg = load_replay_config(c2)
    assert cfg.ukf.sigma0_position == 1e-4 and cfg.calibration.n_samples == 100
    assert load_replay_config(None).calibration is None


def test_file_errors_name_the_file(tmp_path):
    p = tmp_path / "none.toml"
    p.write_text("[ukf]\nshapes = 6\n")
    with pytest.raises(ConfigError, match=r"none.toml: no \[calibration\] table"):
        read_calibration(p)
    bad = tmp_path / "bad.toml"
    write_calibration(_cal(), bad)
    bad.write_text(bad.read_text().replace("\ngain = [", "\ngain = [1.0, "))
    with pytest.raises(ConfigError, match=r"bad.toml: \[calibration\] gain: expected 8 finite values"):
        read_calibration(bad)
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[calibration]\nnames = []\n")
    with pytest.raises(ConfigError, match=r"cfg.toml: \[calibration\]: missing key 'gain'"):
        load_replay_config(cfg)


def test_cli_errors(tmp_path, capsys):
    assert main(["calibrate", str(REC / "rig-case-1.mcap"), "--out", str(tmp_path / "x.json")]) == 2
    assert "must end in .toml" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "x.toml")]) == 2
    assert "missing.mcap: no such file" in capsys.readouterr().err
    assert main(["calibrate", str(REC / "rig-case-1.mcap"), "--stride", "0", "--out", str(tmp_path / "x.toml")]) == 2
    assert "--stride must be >= 1" in capsys.readouterr().err


def test_calibrate_needs_known_loads(fe_cache, tmp_path, capsys):
    bare = tmp_path / "bare.mcap"
    assert main(["log", "strip-truth", str(REC / "rig-case-1.mcap"), str(bare)]) == 0
    capsys.readouterr()
    assert main(["calibrate", str(bare), "--out", str(tmp_path / "c.toml")]) == 2
    assert "bare.mcap: no /truth/loads topic" in capsys.readouterr().err
    assert not (tmp_path / "c.toml").exists()


def test_calibration_fixes_the_shipped_log(fe_cache, tmp_path, capsys):
    """recordings/calibration.mcap (seed 1, 2.2 s: the bearing of recordings/rig-case-1.mcap; regenerate.sh
    writes it with `simulate --scenario calibration --duration 2.2 --seed 1`), every 8th sample."""
    clog, cal = REC / "calibration.mcap", tmp_path / "cal.toml"
    assert main(["calibrate", str(clog), "--stride", "8", "--out", str(cal), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["out"] == str(cal) and rep["n_samples"] > 400 and rep["logs"][0]["log"] == str(clog)
    c = read_calibration(cal)
    # the simulator's draws for seed 1 (truth record): gains N(1, 2 %), preload ± 5 µm; the fit finds
    # the gains to 0.02 and keeps the residual at the noise level (1 µε, + the reduced model's error)
    from flexbearing.replay import open_log

    with open_log(clog) as lg:
        truth = lg.read_metadata()["flexbearing.truth"]
    gain = np.array(json.loads(truth["sensor"])["gain"])
    dev = json.loads(truth["deviations"])
    np.testing.assert_allclose(c.gain, gain, atol=0.02)
    assert np.all(c.residual_rms < 1.5e-6)
    # the places and the preload against the simulator's draws (its sign conventions; measured: correlation
    # 0.60 axial, 0.70 circumferential, preload 1.2 against 2.0 µm; the fit also absorbs model error)
    assert np.corrcoef(c.dz, dev["gauge_dz_m"])[0, 1] > 0.4
    assert np.corrcoef(c.dpsi, dev["gauge_dpsi_rad"])[0, 1] > 0.4
    assert c.interference == pytest.approx(dev["axial_interference_m"], abs=1.5e-6)
    assert c.shapes == 6
    out = {}
    for label, extra in (("nominal", []), ("calibrated", ["--calibration", str(cal)])):
        assert main(["replay", str(REC / "rig-case-1.mcap"), "--json", *extra]) == 0
        out[label] = json.loads(capsys.readouterr().out)
    assert out["calibrated"]["calibration"] == str(cal) and out["nominal"]["calibration"] is None
    acc, nom = out["calibrated"]["accuracy"], out["nominal"]["accuracy"]
    # issue 5's rig-case targets hold with the calibration ...
    assert acc["Fx"]["rmse"] <= 300 and acc["Fy"]["rmse"] <= 300 and acc["Fz"]["rmse"] <= 300
    assert acc["Mx"]["rmse"] <= 250 and acc["My"]["rmse"] <= 250
    # ... and the forces are at least twice as accurate as with the nominal gauges
    for k in ("Fx", "Fz"):
        assert acc[k]["rmse"] <= 0.5 * nom[k]["rmse"], k
