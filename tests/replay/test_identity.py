"""Which bearing a log was recorded for: the content hash, the metadata key, and the estimators' check
(docs/log-format.md). A log of another bearing is an error naming both unless explicitly allowed."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

import flexbearing as fb
from flexbearing.model import bearing_from_dict, bearing_hash, bearing_to_dict, hbu3
from flexbearing.replay import LogMetadata, StrainLogWriter, load_bearing, open_log
from flexbearing.replay.cli import main

ROOT = Path(__file__).resolve().parents[2]
RIG = ROOT / "recordings" / "rig-case-1.mcap"
EXAMPLES = ROOT / "docs" / "examples"
OTHER_HASH = "0123456789abcdef"


def test_bearing_hash_is_the_content_not_the_name():
    b = hbu3()
    h = bearing_hash(b)
    assert len(h) == 16 and int(h, 16) >= 0
    # the same bearing through its TOML form (degree conversions) and the shipped example file
    assert bearing_hash(bearing_from_dict(bearing_to_dict(b))) == h
    assert bearing_hash(load_bearing(EXAMPLES / "hbu3.toml")) == h
    assert bearing_hash(dataclasses.replace(b, name="renamed")) == h
    # any change of the description changes it
    assert bearing_hash(b.replace(axial_interference=b.axial_interference + 1e-6)) != h
    d = bearing_to_dict(b)
    d["rows"][0]["n_balls"] += 1
    assert bearing_hash(bearing_from_dict(d)) != h
    assert bearing_hash(load_bearing(EXAMPLES / "deep-groove-209.toml")) != h


def test_metadata_records_the_hash_and_checks_the_bearing():
    with open_log(RIG) as lg:
        meta = lg.metadata
    assert meta.bearing == "HBU3" and meta.bearing_hash == bearing_hash(hbu3())
    rec = dataclasses.replace(meta, bearing_hash=bearing_hash(hbu3())).to_record()
    back = LogMetadata.from_record(rec)
    assert back.bearing_hash == bearing_hash(hbu3()) and "bearing_hash" not in back.extra
    assert back.check_bearing(hbu3(), "log.mcap") is None
    other = dataclasses.replace(hbu3(), name="B2")
    with pytest.raises(ValueError, match=r"log.mcap: recorded for bearing 'HBU3' \(hash [0-9a-f]{16}\), but the "
                                         r"bearing in use is 'B2' \(hash [0-9a-f]{16}\)"):
        back.check_bearing(other, "log.mcap")
    # the same name with another content is refused too
    with pytest.raises(ValueError, match=OTHER_HASH):
        dataclasses.replace(back, bearing_hash=OTHER_HASH).check_bearing(hbu3(), "log.mcap")
    assert "allowed" in back.check_bearing(other, "log.mcap", allow_other=True)
    anon = dataclasses.replace(back, bearing="", bearing_hash=None)
    assert "records no bearing" in anon.check_bearing(hbu3(), "log.mcap")


def _copy_with_metadata(dst, t_end, **changes):
    """The first ``t_end`` seconds of the shipped rig-case-1 log (strain and shaft) under other metadata."""
    with open_log(RIG) as lg:
        meta = dataclasses.replace(lg.metadata, **changes)
        blocks = list(lg.iter_blocks(t_end=t_end))
    with StrainLogWriter(dst, meta) as w:
        for b in blocks:
            w.write_strain(float(b.t[0]), b.strain)
            w.write_shaft(float(b.t[0]), b.shaft_angle, b.shaft_speed)
    return dst


def test_estimators_refuse_a_log_of_another_bearing(fe_cache, tmp_path, capsys):
    log = _copy_with_metadata(tmp_path / "other.mcap", 0.6, bearing="B2", bearing_hash=OTHER_HASH)
    both = r"recorded for bearing 'B2' \(hash 0123456789abcdef\), but the bearing in use is 'HBU3'"
    with pytest.raises(ValueError, match=both):
        fb.estimate(log)
    assert main(["replay", str(log), "--json"]) == 2
    err = capsys.readouterr().err
    assert "'B2'" in err and "'HBU3'" in err and len(err.strip().splitlines()) == 1
    est = fb.estimate(log, config=fb.ReplayConfig(allow_other_bearing=True))
    assert est.loads.shape[0] > 0
    assert any("'B2'" in w and "allowed" in w for w in est.summary["warnings"])
    assert main(["replay", str(log), "--json", "--allow-other-bearing"]) == 0
    assert any("allowed" in w for w in json.loads(capsys.readouterr().out)["warnings"])


def test_a_log_without_bearing_is_estimated_with_a_warning(fe_cache, tmp_path):
    log = _copy_with_metadata(tmp_path / "anon.mcap", 0.6, bearing="", bearing_hash=None)
    est = fb.estimate(log)
    assert any("records no bearing" in w for w in est.summary["warnings"])


def test_calibration_records_its_bearing_and_is_refused_by_another(tmp_path):
    from flexbearing.estimator import GaugeCalibration
    from flexbearing.replay import read_calibration, write_calibration

    names = tuple(f"g{i}" for i in range(8))
    b = hbu3()
    cal = GaugeCalibration(names, [1.0] * 8, [0.0] * 8, [0.0] * 8, 1e-6, bearing=b.name,
                           bearing_hash=bearing_hash(b))
    write_calibration(cal, tmp_path / "cal.toml")
    back = read_calibration(tmp_path / "cal.toml")
    assert (back.bearing, back.bearing_hash) == (b.name, bearing_hash(b))
    assert back.check_bearing(b) is None
    other = b.replace(axial_interference=b.axial_interference + 2e-6)
    with pytest.raises(ValueError, match=r"calibration: fitted for bearing 'HBU3' \(hash [0-9a-f]{16}\), but the "
                                         r"bearing in use is 'HBU3' \(hash [0-9a-f]{16}\)"):
        back.check_bearing(other)
    assert "allowed" in back.check_bearing(other, allow_other=True)
    # a calibration that records no bearing (written before it was recorded) applies to any
    legacy = GaugeCalibration(names, [1.0] * 8, [0.0] * 8, [0.0] * 8)
    assert legacy.check_bearing(other) is None


_OWN_ROW = """
[[rows]]
name = "{name}"
n_balls = 14
ball_diameter = 12.0e-3
pitch_diameter = 64.0e-3
inner_conformity = 0.52
outer_conformity = 0.53
contact_angle_deg = {angle}
z = {z}
"""
OWN_TOML = """
name = "T-14"
axial_interference = 35e-6
[materials.outer_ring]
E = 210e9
nu = 0.29
""" + _OWN_ROW.format(name="outboard", angle=-34.0, z=9.0e-3) + _OWN_ROW.format(name="inboard", angle=34.0, z=-9.0e-3)


@pytest.mark.parametrize("command", [["replay", str(RIG)], ["calibrate", str(ROOT / "recordings" / "calibration.mcap"),
                                                           "--out", "cal.toml"], ["compare", str(RIG), "--no-plots"]])
def test_another_bearing_refuses_the_hbu3_log_before_deriving_its_models(command, tmp_path, monkeypatch, capsys):
    """``--bearing B.toml`` with an HBU3 log: an error naming both bearings, at once (no FE study of B runs:
    the cache stays empty), exit code 2."""
    own = tmp_path / "own.toml"
    own.write_text(OWN_TOML)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("FLEXBEARING_CACHE", str(tmp_path / "cache"))
    assert main([*command, "--bearing", str(own)]) == 2
    err = capsys.readouterr().err
    assert "recorded for bearing 'HBU3'" in err and "the bearing in use is 'T-14'" in err
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


def test_api_takes_the_instrumented_bearing(tmp_path):
    own = tmp_path / "own.toml"
    own.write_text(OWN_TOML)
    ib = fb.load_bearing(own)
    assert isinstance(ib, fb.InstrumentedBearing) and ib.name == "T-14" and ib.gauges.n == 8
    with pytest.raises(ValueError, match="the bearing in use is 'T-14'"):
        fb.estimate(RIG, ib)
    with pytest.raises(ValueError, match="the bearing in use is 'T-14'"):
        fb.calibrate(own, [ROOT / "recordings" / "calibration.mcap"])
