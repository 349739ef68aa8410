"""``flexbearing log import``: rig data as CSV and ASAM MDF4 into the strain-log format, units checked; the
imported logs replay as the log they were written from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import flexbearing as fb
from flexbearing.model import bearing_hash
from flexbearing.replay import LogImportError, import_log, load_instrumented_bearing, open_log, read_channel_map
from flexbearing.replay.cli import main

ROOT = Path(__file__).resolve().parents[2]
RIG = ROOT / "recordings" / "rig-case-1.mcap"
LOADS = ("fx", "fy", "fz", "mx", "my")


def _topic(lg, name):
    ts, cols = [], {}
    for tb in lg.iter_topic(name):
        ts.append(tb.t)
        for k, v in tb.data.items():
            cols.setdefault(k, []).append(np.asarray(v))
    return np.concatenate(ts), {k: np.concatenate(v) for k, v in cols.items()}


@pytest.fixture(scope="module")
def rig_data():
    """The rig-case-1 log's strain [m/m], shaft and known loads on the strain samples' times."""
    with open_log(RIG) as lg:
        ts, s = _topic(lg, "/strain")
        tsh, sh = _topic(lg, "/shaft")
        tl, L = _topic(lg, "/truth/loads")
    return {"t": ts, "strain": s["strain"], "speed": np.interp(ts, tsh, sh["speed_rad_s"]),
            "angle": np.interp(ts, tsh, np.unwrap(sh["angle_rad"])),
            "loads": np.column_stack([np.interp(ts, tl, L[k]) for k in LOADS])}


def _write_csv(path, d, units=True, drop=()):
    """A rig's CSV: time in ms, strain in µε, speed in rpm, angle in degrees, loads in kN and kN m."""
    cols = [("t", "ms", d["t"] * 1e3)]
    cols += [(f"SG{k + 1}", "um/m", d["strain"][:, k] * 1e6) for k in range(d["strain"].shape[1])]
    cols += [("n_shaft", "rpm", d["speed"] * 60 / (2 * np.pi)), ("phi", "deg", np.degrees(d["angle"]))]
    cols += [(n, "kN", d["loads"][:, j] / 1e3) for j, n in enumerate(("Fx", "Fy", "Fz"))]
    cols += [(n, "kN m", d["loads"][:, 3 + j] / 1e3) for j, n in enumerate(("Mx", "My"))]
    cols = [c for c in cols if c[0] not in drop]
    with open(path, "w") as f:
        f.write(",".join(f"{n} [{u}]" if units else n for n, u, _ in cols) + "\n")
        np.savetxt(f, np.column_stack([c[2] for c in cols]), delimiter=",", fmt="%.17g")
    return path


def _write_map(path, names):
    text = ('[channels]\ntime = "t"\nshaft_speed = "n_shaft"\nshaft_angle = "phi"\n[channels.strain]\n'
            + "".join(f'"{n}" = "SG{k + 1}"\n' for k, n in enumerate(names)))
    path.write_text(text)
    return path


def _write_mf4(path, d):
    """An MDF4 file as a data logger writes it: strain at 2 kHz, shaft and loads at 500 Hz, units per channel."""
    from asammdf import MDF, Signal

    t, t2 = d["t"], d["t"][::4]
    sigs = [Signal(d["strain"][:, k] * 1e6, t, name=f"SG{k + 1}", unit="um/m") for k in range(d["strain"].shape[1])]
    sigs += [Signal(d["speed"][::4] * 60 / (2 * np.pi), t2, name="n_shaft", unit="rpm"),
             Signal(np.degrees(d["angle"][::4]), t2, name="phi", unit="deg")]
    sigs += [Signal(d["loads"][::4, j] / 1e3, t2, name=n, unit="kN" if j < 3 else "kN m")
             for j, n in enumerate(("Fx", "Fy", "Fz", "Mx", "My"))]
    m = MDF(version="4.10")
    m.append(sigs)
    m.save(str(path), overwrite=True)
    m.close()
    return path


def test_csv_and_mdf4_import_and_replay(fe_cache, rig_data, tmp_path):
    """Both imports hold the original strain in m/m, the shaft in rad and rad/s and the known loads in N and
    N m; replayed, the CSV import gives the original log's estimates (to the round-off of the unit
    conversions) and the MDF4 import (shaft and loads at 500 Hz) the same accuracy within a few newtons."""
    ib = load_instrumented_bearing(None)
    cmap = _write_map(tmp_path / "map.toml", ib.gauges.names)
    csv_log, mdf_log = tmp_path / "csv.mcap", tmp_path / "mdf.mcap"
    assert main(["log", "import", str(_write_csv(tmp_path / "rig.csv", rig_data)), "--out", str(csv_log),
                 "--map", str(cmap)]) == 0
    rep = import_log(_write_mf4(tmp_path / "rig.mf4", rig_data), mdf_log, ib, read_channel_map(cmap))
    assert rep.format == "mdf4" and rep.n_samples == rig_data["t"].size and rep.has_loads
    assert rep.sample_rate_hz == pytest.approx(2000.0, rel=1e-9)
    for path in (csv_log, mdf_log):
        with open_log(path) as lg:
            meta = lg.metadata
            t, s = _topic(lg, "/strain")
            _, sh = _topic(lg, "/shaft")
            _, L = _topic(lg, "/truth/loads")
        assert meta.bearing == "HBU3" and meta.bearing_hash == bearing_hash(ib.bearing)
        assert [g.name for g in meta.gauges] == list(ib.gauges.names)
        np.testing.assert_allclose(t, rig_data["t"] - rig_data["t"][0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(s["strain"], rig_data["strain"], rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(sh["speed_rad_s"], rig_data["speed"], rtol=1e-3)
        np.testing.assert_allclose(np.column_stack([L[k] for k in LOADS]), rig_data["loads"], rtol=1e-3, atol=1.0)
    orig, from_csv, from_mdf = (fb.estimate(p) for p in (RIG, csv_log, mdf_log))
    scale = np.abs(orig.loads).max()
    assert np.abs(from_csv.loads - orig.loads).max() < 1e-6 * scale
    for name in ("Fx", "Fy", "Fz", "Mx", "My"):
        a, b = orig.summary["accuracy"][name]["rmse"], from_mdf.summary["accuracy"][name]["rmse"]
        assert b == pytest.approx(a, rel=0.05, abs=5.0), name


def test_units_are_checked(rig_data, tmp_path, capsys):
    ib = load_instrumented_bearing(None)
    cmap = read_channel_map(_write_map(tmp_path / "map.toml", ib.gauges.names))
    bare = _write_csv(tmp_path / "bare.csv", rig_data, units=False)
    with pytest.raises(LogImportError, match=r"bare.csv: channel 't': no unit stated; .* accepted for time: s, ms"):
        import_log(bare, tmp_path / "o.mcap", ib, cmap)
    with pytest.raises(LogImportError, match=r"bare.csv: channel 'SG1': no unit stated"):
        import_log(bare, tmp_path / "o.mcap", ib, dict(cmap, units={"t": "ms"}))
    # a unit of the wrong quantity
    bad = tmp_path / "bad.csv"
    bad.write_text(_write_csv(tmp_path / "x.csv", rig_data).read_text().replace("SG3 [um/m]", "SG3 [N]"))
    with pytest.raises(LogImportError, match=r"bad.csv: channel 'SG3': unit 'N' is not a unit of strain"):
        import_log(bad, tmp_path / "o.mcap", ib, cmap)
    # the map's [units] states what the file does not
    cmap_units = dict(cmap, units={"t": "ms", "n_shaft": "rpm", "phi": "deg", "Fx": "kN", "Fy": "kN", "Fz": "kN",
                                   "Mx": "kN m", "My": "kN m", **{f"SG{k + 1}": "microstrain" for k in range(8)}})
    rep = import_log(bare, tmp_path / "ok.mcap", ib, cmap_units)
    assert rep.has_loads and rep.channels["Mx"] == {"channel": "Mx", "unit": "kN m"}
    # no shaft speed; some loads but not all five; the output onto the input; the command line's exit code 2
    with pytest.raises(LogImportError, match=r"no column 'n_shaft'"):
        import_log(_write_csv(tmp_path / "ns.csv", rig_data, drop=("n_shaft",)), tmp_path / "o.mcap", ib, cmap)
    with pytest.raises(LogImportError, match=r"known loads \['Fx', 'Fy', 'Fz', 'Mx'\] without \['My'\]"):
        import_log(_write_csv(tmp_path / "nm.csv", rig_data, drop=("My",)), tmp_path / "o.mcap", ib, cmap)
    with pytest.raises(LogImportError, match="is the input file"):
        import_log(bare, bare, ib, cmap)
    assert not (tmp_path / "o.mcap").exists()
    assert main(["log", "import", str(bare), "--out", str(tmp_path / "o.mcap")]) == 2
    assert "no time column 'time'" in capsys.readouterr().err


def test_a_log_whose_gauges_disagree_with_the_bearing_is_refused(tmp_path):
    """The layout check: a bearing description whose gauges sit elsewhere than the log's is an error naming
    the gauge, before any model is derived for it."""
    bearing = tmp_path / "moved.toml"
    text = (ROOT / "docs" / "examples" / "hbu3.toml").read_text()
    bearing.write_text(text + '\n[gauges]\nazimuths_deg = [0, 90, 180, 270]\nz = [0.0101, -0.0088]\n')
    assert main(["replay", str(RIG), "--bearing", str(bearing)]) == 2
