"""Rerun recordings (``flexbearing replay --rrd``) and their headless inspection (``flexbearing inspect``).

Contracts checked: the entity tree and the time axis (seconds from the first strain sample, the replayed
range exactly), values that round-trip to the estimator's output, the physics behind the geometry against
independent NumPy oracles (element loads and modal coordinates of the flexible model, the raceway
deformation u_r = φ·c of eq. 9/15, the predicted strain h(δ, cage) + bias), the truth element loads of
the log, the properties (source hash, ring model), ``rerun rrd verify``, atomic writes, and clear errors
for bad input and damaged files.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flexbearing.replay.cli import main

REC = Path(__file__).resolve().parents[2] / "recordings"
LOG = REC / "rig-case-1.mcap"
T_END = 0.5  # [s] of the log replayed by the module fixture


def _rerun_cli() -> str:
    exe = Path(sys.executable).parent / "rerun"
    found = str(exe) if exe.exists() else shutil.which("rerun")
    if found is None:
        pytest.fail("the rerun CLI (shipped with rerun-sdk) is not on PATH")
    return found


def _verify(path) -> subprocess.CompletedProcess:
    return subprocess.run([_rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True,
                          env={**os.environ, "CI": "1"}, timeout=120)


def _cli(argv) -> tuple[int, str]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(argv)
    return code, buf.getvalue()


@pytest.fixture(scope="module")
def ukf(fe_cache):
    from flexbearing.replay import ReplayConfig, build_ukf

    return build_ukf(ReplayConfig())


@pytest.fixture(scope="module")
def recorded(ukf, tmp_path_factory):
    """The first T_END s of rig-case-1 replayed by the UKF into a recording; the chunks kept as well."""
    from flexbearing.replay import RecordingWriter, ReplayConfig, read_recording, replay

    out = tmp_path_factory.mktemp("rrd") / "x.rrd"
    chunks = []
    props = {"settings": {"note": "test", "q": 1.5}}
    with RecordingWriter(out, ukf.measurement, log_path=LOG, properties=props) as rec:
        res = replay(LOG, ReplayConfig(), ukf=ukf, callbacks=(chunks.append, rec.sink("ukf")), t_end=T_END)
    return out, chunks, res, read_recording(out), rec


def _cat(chunks, name):
    return np.concatenate([getattr(c, name) for c in chunks])


def _values(rr_, entity):
    from flexbearing.replay import entity_values

    header, rows = entity_values(rr_, entity)
    return header, rows


def _column_block(header, rows, prefix):
    """(rows, k) float array of the columns whose names start with ``prefix``."""
    idx = [i for i, h in enumerate(header) if h.startswith(prefix)]
    return np.array([[float(r[i]) for i in idx] for r in rows])


# ---------------------------------------------------------------------------------------------------
# the done criterion: replay --estimator ... --rrd, then inspect --json
# ---------------------------------------------------------------------------------------------------
def test_cli_replay_rrd_then_inspect_json(ukf, tmp_path):
    out = tmp_path / "x.rrd"
    code, text = _cli(["replay", str(LOG), "--duration", "0.3", "--rrd", str(out), "--rrd-fps", "20", "--json"])
    assert code == 0
    res = json.loads(text)
    assert res["estimator"] == "ukf" and res["recording"]["path"] == str(out)
    assert res["recording"]["bytes"] == out.stat().st_size > 0
    assert res["recording"]["us_per_sample"] > 0 and 0 < res["recording"]["overhead_pct"] < 100
    code, text = _cli(["inspect", str(out), "--json"])
    assert code == 0
    doc = json.loads(text)
    assert {"entities", "timelines", "properties"} <= set(doc)
    counts = {e["path"]: e["count"] for e in doc["entities"]}
    for prefix in ("/ring/", "/element_loads/", "/loads/", "/strain/"):
        assert any(p.startswith(prefix) and n > 0 for p, n in counts.items()), prefix
    # full rate for the series, 20 Hz for the geometry (0.3 s: frames at 0, 0.05, ..., 0.25)
    assert counts["/loads/ukf/Fx"] == counts["/strain/g3/ukf"] == res["n_samples"] == 600
    assert counts["/ring/row1/ukf/balls"] == counts["/element_loads/row0/ukf"] == 6
    # time axis: seconds from the first strain sample; the range is the replayed duration
    tl = doc["timelines"]["time"]
    assert tl["min"] == 0.0
    assert tl["max"] + 1 / 2000 == pytest.approx(res["duration_s"], abs=1e-9)
    assert doc["properties"]["display"]["fps_hz"] == 20.0
    assert _verify(out).returncode == 0


def test_recording_range_equals_log_duration(recorded):
    out, chunks, res, rr_, _ = recorded
    from flexbearing.replay import recording_summary as summary

    doc = summary(rr_)
    t = _cat(chunks, "t")
    assert doc["timelines"]["time"]["min"] == t[0] == 0.0
    assert doc["timelines"]["time"]["max"] == pytest.approx(t[-1], abs=1e-12)
    assert t[-1] + 1 / 2000 == pytest.approx(res["duration_s"]) == pytest.approx(T_END)
    # the truth series stop with the replay, too
    truth = [e for e in doc["entities"] if e["path"].startswith("/truth/loads/")]
    assert len(truth) == 5 and all(e["count"] == t.size for e in truth)


# ---------------------------------------------------------------------------------------------------
# values
# ---------------------------------------------------------------------------------------------------
def test_load_series_round_trip_and_two_sigma(recorded):
    import rerun.chunk as rc

    out, chunks, _, rr_, _ = recorded
    loads, sig, t = _cat(chunks, "loads"), _cat(chunks, "sigma_loads"), _cat(chunks, "t")
    # straight from the SDK's reader (not through our inspect code)
    parts = [c for c in rc.RrdReader(out).store().stream().filter(content="/loads/ukf/Mx").to_chunks()
             if not c.is_static]
    rb = [c.to_record_batch() for c in parts]
    tt = np.concatenate([b.column("time").cast("int64").to_numpy() for b in rb]) * 1e-9
    v = np.concatenate([np.asarray(b.column("Scalars:scalars").to_pylist()) for b in rb])
    o = np.argsort(tt)
    np.testing.assert_allclose(tt[o], t, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(v[o, 0], loads[:, 3])
    np.testing.assert_allclose(v[o, 1], loads[:, 3] - 2 * sig[:, 3], rtol=1e-15)
    np.testing.assert_allclose(v[o, 2], loads[:, 3] + 2 * sig[:, 3], rtol=1e-15)
    # displacement and wrapped cage phase
    h, rows = _values(rr_, "/loads/ukf/tilt")
    np.testing.assert_array_equal(_column_block(h, rows, "Scalars"), _cat(chunks, "delta")[:, 3:])
    h, rows = _values(rr_, "/loads/ukf/cage")
    cage = _column_block(h, rows, "Scalars")
    np.testing.assert_allclose(cage, np.mod(_cat(chunks, "cage"), 2 * np.pi / 15), atol=1e-15)
    assert np.all((cage >= 0) & (cage < 2 * np.pi / 15))


def test_strain_measured_and_predicted_against_numpy_oracle(recorded, ukf):
    out, chunks, _, rr_, _ = recorded
    strain = _cat(chunks, "strain")
    h, rows = _values(rr_, "/strain/g5/ukf")
    v = _column_block(h, rows, "Scalars")
    assert h[1:] == ["Scalars:scalars[g5 measured]", "Scalars:scalars[g5 predicted ukf]"]
    np.testing.assert_array_equal(v[:, 0], strain[:, 5])
    # predicted strain: the NumPy flexible model h(δ, cage) + bias (the compiled chord iteration in the
    # writer must agree to far below the gauge noise of 1e-6)
    d, cage, bias = _cat(chunks, "delta"), _cat(chunks, "cage"), _cat(chunks, "bias")
    k = np.arange(0, d.shape[0], 97)
    ref = ukf.measurement.h(d[k], cage[k], tol=1e-9) + bias[k]
    np.testing.assert_allclose(v[k, 1], ref[:, 5], rtol=0, atol=1e-10)
    # and the prediction explains the measurement to the noise level (the gauge's own, not zero)
    resid = np.sqrt(np.nanmean((v[:, 0] - v[:, 1]) ** 2))
    assert resid < min(3e-6, 0.15 * np.sqrt(np.nanmean(v[:, 0] ** 2)))
    # NIS
    h, rows = _values(rr_, "/strain/nis/ukf")
    np.testing.assert_array_equal(_column_block(h, rows, "Scalars")[:, 0], _cat(chunks, "nis"))


def test_element_loads_and_deformation_against_flexible_model(recorded, ukf):
    from flexbearing.model import flexible_state, shapes

    out, chunks, _, rr_, rec = recorded
    meas = ukf.measurement
    t, d, cage = _cat(chunks, "t"), _cat(chunks, "delta"), _cat(chunks, "cage")
    h, rows = _values(rr_, "/element_loads/row1/ukf")
    tf = np.array([float(r[0]) for r in rows])
    np.testing.assert_allclose(tf, np.arange(0, T_END - 1e-9, 1 / 50), atol=1e-9)  # 50 Hz frames
    j = np.searchsorted(t, tf - 1e-9)
    fs = flexible_state(meas.balls, meas.ring, d[j], cage[j], tol=1e-9)  # the oracle (NumPy, Newton)
    sl = slice(15, 30)
    az = _column_block(h, rows, "azimuth_rad")
    q = _column_block(h, rows, "load_N")
    o = np.argsort(np.mod(meas.balls.azimuth0[sl][None, :] + cage[j, 1:2], 2 * np.pi), axis=1)
    np.testing.assert_allclose(az, np.take_along_axis(np.mod(fs.state.azimuth[:, sl], 2 * np.pi), o, 1), atol=1e-12)
    np.testing.assert_allclose(q, np.take_along_axis(fs.state.Q[:, sl], o, 1), rtol=1e-6, atol=1e-3)
    assert q.max() > 500  # a loaded row: the comparison is not between zeros
    # the chart: x = azimuth [deg], y = -Q / 10 N
    xy = _column_block(h, rows, "Points2D:positions").reshape(len(rows), 15, 2)
    np.testing.assert_allclose(xy[..., 0], np.degrees(az), rtol=1e-6)
    np.testing.assert_allclose(xy[..., 1], -q / 10.0, rtol=1e-6, atol=1e-4)
    # the ring view: raceway R + f u_r(psi), u_r = phi(psi) . c (eqs. 9, 15), c the modal coordinates
    h, rows = _values(rr_, "/ring/row0/ukf/raceway")
    pts = _column_block(h, rows, "LineStrips2D:strips").reshape(len(rows), -1, 2)
    psi = np.arctan2(pts[..., 1], pts[..., 0])
    rad = np.hypot(pts[..., 0], pts[..., 1])
    row = meas.balls.bearing.rows[0]
    R = row.outer_groove_center_radius + row.outer_groove_radius * math.cos(row.free_contact_angle)
    u_ref = np.einsum("fj,fgj->fg", fs.modal, shapes(psi, meas.ring.M, meas.ring.m0))
    f = rec.exaggeration
    assert f > 1 and np.ptp(u_ref) > 1e-7
    np.testing.assert_allclose((rad - R) / f, u_ref, atol=2e-6 * R / f)  # float32 geometry
    # the stated exaggeration brings the deformation to a few per cent of the radius
    assert 0.01 < f * np.abs(u_ref).max() / R < 0.3
    props = _props(rr_)
    assert props["display"]["exaggeration"] == f


def test_truth_element_loads_from_the_log(recorded):
    from flexbearing.replay import open_log

    _, _, _, rr_, _ = recorded
    with open_log(LOG) as lg:
        b = lg.read_topic("/truth/element_loads", t_end=T_END)
    h, rows = _values(rr_, "/ring/row0/truth/balls")
    tf = np.array([float(r[0]) for r in rows])
    j = np.searchsorted(b.t, tf - 1e-9)
    np.testing.assert_allclose(b.t[j], tf, atol=1e-9)
    np.testing.assert_array_equal(_column_block(h, rows, "load_N"), b.data["load"][j, 0, :])


def _props(rr_):
    from flexbearing.replay import recording_properties as properties

    return properties(rr_)


def test_properties(recorded, ukf):
    from flexbearing.replay import file_sha256

    _, _, _, rr_, _ = recorded
    p = _props(rr_)
    assert p["source"]["log_sha256"] == file_sha256(LOG)
    assert p["source"]["log_path"] == str(LOG) and p["source"]["sample_rate_hz"] == 2000.0
    assert p["ring_model"]["M"] == ukf.measurement.ring.M == 6
    assert p["bearing"]["name"] == "HBU3" and p["bearing"]["n_balls"] == [15, 15]
    assert p["flexbearing"]["format"] == "flexbearing.recording"
    assert json.loads(p["runs"]["labels"]) == ["ukf"]
    assert p["run_ukf"]["n_samples"] == int(T_END * 2000)
    assert p["settings"] == {"note": "test", "q": 1.5}
    assert p["display"]["timeline"] == "time" and p["display"]["load_ref_N"] > 0


def test_verify_passes_and_catches_truncation(recorded, tmp_path):
    out = recorded[0]
    assert _verify(out).returncode == 0
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(out.read_bytes()[: out.stat().st_size // 2])
    assert _verify(cut).returncode != 0


# ---------------------------------------------------------------------------------------------------
# several runs in one recording, per-run measurement model
# ---------------------------------------------------------------------------------------------------
def test_two_runs_one_recording_own_measurement(recorded, tmp_path):
    """The same chunks into two runs, the second with the rigid model (M = 0): its raceway is the nominal
    circle (u_r = 0) while the flexible run's is deformed; the measured strain shows once."""
    from flexbearing.model import StrainMeasurement
    from flexbearing.replay import RecordingWriter, read_recording, recording_summary as summary

    _, chunks, _, _, rec0 = recorded
    flex = rec0.measurement
    rigid = StrainMeasurement(flex.balls, flex.ring.truncated(0).without_uniform(), flex.strain)
    out = tmp_path / "two.rrd"
    with RecordingWriter(out, flex, log_path=LOG, fps=25.0, exaggeration=500.0) as rec:
        a, b = rec.sink("flex"), rec.sink("rigid", measurement=rigid)
        for c in chunks[:5]:
            a(c)
            b(c)
    rr_ = read_recording(out)
    doc = summary(rr_)
    paths = {e["path"] for e in doc["entities"]}
    assert {"/loads/flex/Fx", "/loads/rigid/Fx", "/ring/row0/rigid/raceway"} <= paths
    r = {}
    for lab in ("flex", "rigid"):
        h, rows = _values(rr_, f"/ring/row0/{lab}/raceway")
        pts = _column_block(h, rows, "LineStrips2D:strips").reshape(len(rows), -1, 2)
        r[lab] = np.hypot(pts[..., 0], pts[..., 1])
    row = rigid.balls.bearing.rows[0]
    R = row.outer_groove_center_radius + row.outer_groove_radius * math.cos(row.free_contact_angle)
    np.testing.assert_allclose(r["rigid"], R, rtol=1e-6)
    assert np.ptp(r["flex"]) > 1e-4  # 500 × µm
    assert _props(rr_)["display"]["exaggeration"] == 500.0
    # the measured strain is visible in the first run's series only
    from flexbearing.replay import entity_values

    vis = {}
    for lab in ("flex", "rigid"):
        for ch in rr_.chunks_of(f"/strain/g0/{lab}"):
            rb = ch.to_record_batch()
            if "SeriesLines:visible_series" in rb.schema.names:
                vis[lab] = rb.column("SeriesLines:visible_series")[rb.num_rows - 1].as_py()
    assert vis == {"flex": [True, True], "rigid": [False, True]}
    h, rows = entity_values(rr_, "/strain/g0/rigid")
    assert len(rows) == sum(c.t.size for c in chunks[:5])
    assert _verify(out).returncode == 0


def test_cli_both_estimators(ukf, tmp_path):
    """--estimator both: the UKF, then the MHE, into one recording; per-run estimate files; {"runs": [...]}.
    (Needs the MHE replay.)"""
    out, est = tmp_path / "b.rrd", tmp_path / "est.mcap"
    code, text = _cli(["replay", str(LOG), "--estimator", "both", "--duration", "0.2", "--rrd", str(out),
                       "--out", str(est), "--json"])
    assert code == 0
    doc = json.loads(text)
    assert [r["estimator"] for r in doc["runs"]] == ["ukf", "mhe"]
    assert (tmp_path / "est.ukf.mcap").exists() and (tmp_path / "est.mhe.mcap").exists() and not est.exists()
    from flexbearing.replay import read_recording, recording_summary as summary

    s = summary(read_recording(out))
    counts = {e["path"]: e["count"] for e in s["entities"]}
    for lab, run in zip(("ukf", "mhe"), doc["runs"]):
        assert counts[f"/loads/{lab}/Fz"] == run["n_samples"] > 0
        assert counts[f"/ring/row0/{lab}/balls"] > 0 and counts[f"/strain/g0/{lab}"] > 0
    assert json.loads(s["properties"]["runs"]["labels"]) == ["ukf", "mhe"]
    assert _verify(out).returncode == 0


# ---------------------------------------------------------------------------------------------------
# atomic writes, bad input, damaged files
# ---------------------------------------------------------------------------------------------------
def test_exception_keeps_old_file_and_leaves_no_partial(recorded, tmp_path):
    from flexbearing.replay import RecordingWriter

    _, chunks, _, _, rec0 = recorded
    out = tmp_path / "keep.rrd"
    out.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with RecordingWriter(out, rec0.measurement, log_path=LOG) as rec:
            rec.sink("ukf")(chunks[0])
            raise RuntimeError("boom")
    assert out.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.rrd"]


def test_bad_chunks_and_arguments(recorded, tmp_path):
    from flexbearing.replay import RecordingWriter

    _, chunks, _, _, rec0 = recorded
    out = tmp_path / "bad.rrd"
    with pytest.raises(ValueError, match=r"bad\.rrd.*'loads'.*shape"):
        with RecordingWriter(out, rec0.measurement, log_path=LOG) as rec:
            rec.sink("ukf")(chunks[0]._replace(loads=chunks[0].loads[:, :4]))
    with pytest.raises(ValueError, match=r"bad\.rrd.*increase across chunks"):
        with RecordingWriter(out, rec0.measurement, log_path=LOG) as rec:
            s = rec.sink("ukf")
            s(chunks[1])
            s(chunks[0])
    with pytest.raises(ValueError, match="already used"):
        with RecordingWriter(out, rec0.measurement, log_path=LOG) as rec:
            rec.sink("ukf")
            rec.sink("ukf")
    with pytest.raises(ValueError, match="not 'truth'"):
        with RecordingWriter(out, rec0.measurement, log_path=LOG) as rec:
            rec.sink("truth")
    with pytest.raises(ValueError, match="fps"):
        RecordingWriter(out, rec0.measurement, log_path=LOG, fps=0)
    with pytest.raises(ValueError, match="reserved"):
        RecordingWriter(out, rec0.measurement, log_path=LOG, properties={"source": 1})
    with pytest.raises(FileNotFoundError, match="nope.mcap"):
        RecordingWriter(out, rec0.measurement, log_path=tmp_path / "nope.mcap")
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_rerun_off_is_a_clear_error(recorded, tmp_path, monkeypatch):
    from flexbearing.replay import RecordingWriter

    monkeypatch.setenv("RERUN", "off")
    with pytest.raises(ValueError, match="RERUN=off"):
        RecordingWriter(tmp_path / "off.rrd", recorded[4].measurement, log_path=LOG)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind", ["junk", "empty", "truncated", "missing"])
def test_inspect_bad_files(recorded, tmp_path, capsys, kind):
    src = recorded[0]
    f = tmp_path / f"{kind}.rrd"
    if kind == "junk":
        f.write_bytes(b"not a recording at all\n" * 10)
    elif kind == "empty":
        f.write_bytes(b"")
    elif kind == "truncated":
        f.write_bytes(src.read_bytes()[: int(src.stat().st_size * 0.7)])
    assert main(["inspect", str(f), "--json"]) == 2
    err = capsys.readouterr().err
    assert f"{kind}.rrd" in err and "error" in err
    if kind == "truncated":
        assert "truncated" in err


def test_inspect_csv_of_one_entity(recorded, tmp_path, capsys):
    import csv

    out, chunks, _, _, _ = recorded
    path = tmp_path / "fz.csv"
    assert main(["inspect", str(out), "--entity", "/loads/ukf/Fz", "--csv", str(path)]) == 0
    with open(path) as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time_s", "Scalars:scalars[Fz ukf]", "Scalars:scalars[Fz ukf −2σ]",
                       "Scalars:scalars[Fz ukf +2σ]"]
    v = np.array(rows[1:], float)
    np.testing.assert_allclose(v[:, 0], _cat(chunks, "t"), atol=1e-9)
    np.testing.assert_array_equal(v[:, 1], _cat(chunks, "loads")[:, 2])  # repr: exact round trip
    capsys.readouterr()
    assert main(["inspect", str(out), "--entity", "/loads/ukf/Fq", "--csv", str(path)]) == 2
    assert "no entity '/loads/ukf/Fq'" in capsys.readouterr().err
    assert main(["inspect", str(out), "--entity", "/loads/ukf/Fz"]) == 2
    assert "--csv" in capsys.readouterr().err


def test_inspect_text_summary(recorded):
    code, text = _cli(["inspect", str(recorded[0])])
    assert code == 0
    assert "/loads/ukf/Fx" in text and "timelines:" in text and "log_sha256" in text
    # the load statistics of the truth: the constant rig-case-1 loads (Fx 4.9 kN)
    assert "/truth/loads/Fx Fx truth" in text and "4900" in text
