"""``flexbearing compare`` and ``flexbearing demo``: the comparison reports the replay's own figures, pools logs
exactly, writes its tables, plots and recordings, runs logs in parallel with the same results, and fails clearly.

Short pieces of the shipped sample logs (``--duration``) keep this fast; the figures themselves are the
replay's (tested in test_replay.py) and are not asserted here, only that compare reproduces them.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexbearing.replay.cli import main

REC = Path(__file__).resolve().parents[2] / "recordings"
RIG, FAULTS = REC / "rig-case-1.mcap", REC / "faults.mcap"
DUR = 0.4  # [s] replayed of each log (burn-in 0.142 s)
STATS = ("rmse", "nrmse", "bias", "max_abs", "coverage_2sigma")
LOADS = ("Fx", "Fy", "Fz", "Mx", "My")


def _cli(argv) -> tuple[int, str]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(argv)
    return code, buf.getvalue()


#: Tolerance between runs in different processes: none. A process that compiled the kernels and one that loaded
#: them from numba's disk cache give the same bits (issue 15; tests/estimator/test_determinism.py). Mixing up
#: samples, runs or logs changes the figures by far more.
CROSS_PROCESS = {"rel": 0.0, "abs": 0.0}


def _same_accuracy(a: dict, b: dict, rel: float = 1e-12, abs: float = 1e-12) -> None:
    for name in LOADS:
        for k in STATS:
            x, y = a[name][k], b[name][k]
            assert (x is None) == (y is None), (name, k)
            if x is not None:
                assert x == pytest.approx(y, rel=rel, abs=abs), (name, k)


# ---------------------------------------------------------------------------------------------------
# pooling and run list (no replay)
# ---------------------------------------------------------------------------------------------------
def test_pool_accuracy_equals_the_concatenated_samples():
    """The overall row (the logs' accumulators merged) and a chunked accumulation both equal load_accuracy on
    all samples at once: one scorer."""
    from flexbearing.replay import LoadAccuracy, load_accuracy, pool_accuracy

    rng = np.random.default_rng(7)
    parts, E, T, S = [], [], [], []
    for n, level in ((300, 1000.0), (500, 3000.0), (200, -500.0)):
        truth = level * np.array([1.0, -0.5, 2.0, 0.1, -0.1]) + rng.normal(0, [50, 50, 50, 5, 5], (n, 5))
        est = truth + rng.normal([20, -10, 5, 1, 0], [100, 80, 200, 10, 10], (n, 5))
        sig = np.abs(rng.normal(100, 30, (n, 5)))
        acc = LoadAccuracy()
        for k in range(0, n, 37):  # in blocks, as a replay streams them
            acc.add(est[k:k + 37], sig[k:k + 37], truth[k:k + 37])
        _same_accuracy(acc.result(), load_accuracy(np.arange(n) * 5e-4, est, sig, truth, 0.0))
        parts.append(acc)
        E.append(est), T.append(truth), S.append(sig)
    n = sum(e.shape[0] for e in E)
    whole = load_accuracy(np.arange(n) * 5e-4, np.vstack(E), np.vstack(S), np.vstack(T), 0.0)
    pooled = pool_accuracy(parts)
    _same_accuracy(pooled, whole)
    for name in LOADS:
        assert pooled[name]["truth_std"] == pytest.approx(whole[name]["truth_std"], rel=1e-12)
        assert pooled[name]["n"] == n
    # a constant truth in every log but different between logs: nRMSE from the spread between logs
    a, b = LoadAccuracy(), LoadAccuracy()
    a.add(np.full((10, 5), 1.0), None, np.zeros((10, 5)))
    b.add(np.full((10, 5), 3.0), None, np.full((10, 5), 2.0))
    assert a.result()["Fx"]["nrmse"] is None and a.result()["Fx"]["coverage_2sigma"] is None
    p = pool_accuracy([a, b])
    assert p["Fx"]["truth_std"] == pytest.approx(1.0) and p["Fx"]["nrmse"] == pytest.approx(1.0)
    assert p["Fx"]["coverage_2sigma"] is None
    assert pool_accuracy([None]) is None
    # a large constant level loses no digits to the spread (pairwise merge, not sums of squares)
    c = LoadAccuracy()
    for _ in range(100):
        c.add(np.full((20, 5), 5e3 + 1.0), None, np.full((20, 5), 5e3))
    assert c.result()["Fx"]["truth_std"] == 0.0 and c.result()["Fx"]["nrmse"] is None


def test_run_specs():
    from flexbearing.replay import CompareError, run_specs

    specs = run_specs(["ukf", "mhe"], 6, [0, 6, 4, 0])
    assert [(s.estimator, s.shapes, s.label) for s in specs] == [
        ("ukf", 6, "ukf"), ("ukf", 0, "ukf-M0"), ("ukf", 4, "ukf-M4"),
        ("mhe", 6, "mhe"), ("mhe", 0, "mhe-M0"), ("mhe", 4, "mhe-M4")]
    with pytest.raises(CompareError, match="ekf"):
        run_specs(["ukf", "ekf"], 6)
    with pytest.raises(CompareError, match="M must be >= 0"):
        run_specs(["ukf"], 6, [-1])


def test_bad_input(tmp_path, capsys):
    assert main(["compare", str(tmp_path / "missing.mcap"), "--out", str(tmp_path)]) == 2
    assert "missing.mcap: no such file" in capsys.readouterr().err
    for args, what in ((["--estimators", "ukf,kf"], "--estimators"), (["--jobs", "0"], "--jobs"),
                       (["--duration", "-1"], "--duration")):
        assert main(["compare", str(RIG), "--out", str(tmp_path), *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith("flexbearing compare: error:") and what in err, err
    bad = tmp_path / "bad.toml"
    bad.write_text("[ukf]\nshapse = 4\n")
    assert main(["compare", str(RIG), "--out", str(tmp_path), "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "shapse" in err


def test_finding_the_sample_logs_and_the_output_folder(tmp_path, monkeypatch):
    from flexbearing.replay import find_sample_logs, output_base
    from flexbearing.replay.commands import _cli_demo  # private: monkeypatched below (no public hook for _writable)

    with pytest.raises(FileNotFoundError, match="rig-case-1.mcap"):
        find_sample_logs([tmp_path / "nowhere"])
    assert find_sample_logs([tmp_path / "nowhere", REC]) == [RIG, FAULTS]
    # from anywhere (a clone, an editable install or a wheel): the shipped logs, byte for byte
    monkeypatch.chdir(tmp_path)
    found = find_sample_logs()
    assert [p.read_bytes() for p in found] == [RIG.read_bytes(), FAULTS.read_bytes()]
    # outputs: ./recordings when it exists and is writable, else the working directory
    assert output_base(tmp_path) == tmp_path
    (tmp_path / "recordings").mkdir()
    assert output_base(tmp_path) == tmp_path / "recordings"
    monkeypatch.setattr(_cli_demo, "_writable", lambda d: Path(d) != tmp_path / "recordings")
    assert output_base(tmp_path) == tmp_path
    monkeypatch.setattr(_cli_demo, "_writable", lambda d: False)
    with pytest.raises(ValueError, match="--out"):
        output_base(tmp_path)


# ---------------------------------------------------------------------------------------------------
# the comparison on two logs, in two processes
# ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def compared(tmp_path_factory, fe_cache):
    out = tmp_path_factory.mktemp("compare")
    buf_err = io.StringIO()
    with contextlib.redirect_stderr(buf_err):
        code, text = _cli(["compare", str(RIG), str(FAULTS), "--estimators", "ukf", "--shapes", "0",
                           "--duration", str(DUR), "--jobs", "2", "--out", str(out), "--json"])
    assert code == 0
    return json.loads(text), out, buf_err.getvalue()


@pytest.fixture(scope="module")
def direct(fe_cache):
    """The same runs through replay() itself, in this process."""
    from flexbearing.replay import load_replay_config, replay

    return {(Path(p).name, m): replay(p, load_replay_config(None, m), t_end=DUR)
            for p in (RIG, FAULTS) for m in (6, 0)}


def test_runs_are_the_replays_own_figures(compared, direct):
    res, _, _ = compared
    runs = res["runs"]
    assert [(Path(r["log"]).name, r["estimator"], r["shapes"], r["label"]) for r in runs] == [
        ("rig-case-1.mcap", "ukf", 6, "ukf"), ("rig-case-1.mcap", "ukf", 0, "ukf-M0"),
        ("faults.mcap", "ukf", 6, "ukf"), ("faults.mcap", "ukf", 0, "ukf-M0")]
    for r in runs:
        d = direct[(Path(r["log"]).name, r["shapes"])]
        assert r["n_samples"] == d["n_samples"] == round(DUR * 2000)
        _same_accuracy(r["accuracy"], d["accuracy"], **CROSS_PROCESS)  # workers against this process
        for k in ("anees", "anis", "anis_per_dof", "burn_in_s"):
            assert r[k] == pytest.approx(d[k], **CROSS_PROCESS), k
        # compute time: the replay's, less the plot collection; compilation is not in it
        assert 0 < r["wall_s"] < 30
        assert r["realtime_factor"] == pytest.approx(r["duration_s"] / r["wall_s"], rel=1e-12)
        assert 0 <= r["output_s"] < r["wall_s"] + r["output_s"]


def test_overall_rows_pool_the_logs(compared):
    res, _, _ = compared
    assert [o["label"] for o in res["overall"]] == ["ukf", "ukf-M0"]
    for o in res["overall"]:
        rs = [r for r in res["runs"] if r["label"] == o["label"]]
        assert o["logs"] == [r["log"] for r in rs] and o["log"] == "all"
        assert o["wall_s"] == pytest.approx(sum(r["wall_s"] for r in rs))
        assert o["realtime_factor"] == pytest.approx(2 * DUR / o["wall_s"])
        for name in LOADS:
            a, parts = o["accuracy"][name], [r["accuracy"][name] for r in rs]
            n = sum(p["n"] for p in parts)
            assert a["n"] == n
            assert a["rmse"] == pytest.approx(math.sqrt(sum(p["n"] * p["rmse"] ** 2 for p in parts) / n), rel=1e-12)
            assert a["max_abs"] == max(p["max_abs"] for p in parts)
            assert min(p["rmse"] for p in parts) <= a["rmse"] <= max(p["rmse"] for p in parts)


def test_parallel_equals_serial(compared, tmp_path, fe_cache):
    """One process gives the same figures as two (the runs do not depend on the process layout)."""
    res, _, _ = compared
    code, text = _cli(["compare", str(FAULTS), "--estimators", "ukf", "--duration", str(DUR), "--jobs", "1",
                       "--out", str(tmp_path), "--no-plots", "--json"])
    assert code == 0
    one = json.loads(text)["runs"]
    assert len(one) == 1
    _same_accuracy(one[0]["accuracy"], res["runs"][2]["accuracy"], **CROSS_PROCESS)
    assert one[0]["anees"] == pytest.approx(res["runs"][2]["anees"], **CROSS_PROCESS)
    assert not list(tmp_path.glob("*.png"))


def test_tables_and_plots(compared):
    from matplotlib.image import imread

    res, out, err = compared
    assert res["tables"] == {"markdown": str(out / "comparison.md"), "csv": str(out / "comparison.csv")}
    md = (out / "comparison.md").read_text()
    assert md.count("## ") == 3  # two logs and the pooled rows
    assert md.count("| ukf | Fx |") == 3 and md.count("| ukf-M0 | My |") == 3
    with open(out / "comparison.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["log"] for r in rows] == [r["log"] for r in res["runs"]] + ["all", "all"]
    for row, run in zip(rows, res["runs"] + res["overall"]):
        assert row["label"] == run["label"]
        for name in LOADS:
            for k in ("rmse", "bias", "max_abs", "coverage_2sigma"):
                assert float(row[f"{name}_{k}"]) == run["accuracy"][name][k]  # written with full precision
            assert row[f"{name}_nrmse"] == ""  # constant truth: undefined, empty
        assert float(row["wall_s"]) == run["wall_s"]
    plots = [p for lg in res["logs"] for p in lg["plots"]]
    assert [Path(p).name for p in plots] == ["rig-case-1-loads.png", "rig-case-1-errors.png",
                                             "faults-loads.png", "faults-errors.png"]
    for p in plots:
        img = imread(p)
        assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 600
        assert img[..., :3].std() > 0.05  # drawn, not blank
    assert not list(out.glob(".*.partial*"))  # written atomically, nothing left over
    # stderr is not a terminal here: no progress bar
    assert "\r" not in err and "run/s" not in err and "it/s" not in err


def test_text_table_and_a_log_without_truth(tmp_path, fe_cache):
    """A real log has no truth: estimates and speed are reported, accuracy is '-', no error histogram."""
    bare = tmp_path / "bare.mcap"
    assert main(["log", "strip-truth", str(RIG), str(bare)]) == 0
    code, text = _cli(["compare", str(bare), "--estimators", "ukf", "--duration", "0.3", "--out", str(tmp_path)])
    assert code == 0
    assert "truth: none" in text and "rmse" not in text
    head, row = [ln for ln in text.splitlines() if ln.strip().startswith(("run ", "ukf "))][:2]
    assert head.split()[:3] == ["run", "ANEES", "ANIS"]
    assert row.split()[1] == "-" and float(row.split()[3]) > 0  # no ANEES without truth; ANIS/dof measured
    assert (tmp_path / "bare-loads.png").is_file() and not (tmp_path / "bare-errors.png").exists()
    assert f"tables: {tmp_path / 'comparison.md'}" in text


def test_a_damaged_log_is_named(tmp_path, fe_cache, capsys):
    bad = tmp_path / "notalog.mcap"
    bad.write_bytes(b"this is not an MCAP file" * 10)
    for jobs in ("1", "2"):
        assert main(["compare", str(bad), str(RIG), "--estimators", "ukf", "--duration", "0.1", "--jobs", jobs,
                     "--out", str(tmp_path), "--no-plots"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("flexbearing compare: error:") and "notalog.mcap" in err, err


# ---------------------------------------------------------------------------------------------------
# the MHE, the recording, the demo
# ---------------------------------------------------------------------------------------------------
def test_ukf_and_mhe_side_by_side_in_one_recording(tmp_path, fe_cache):
    import rerun.chunk as rc

    from flexbearing.replay import load_replay_config, replay

    code, text = _cli(["compare", str(RIG), "--duration", "0.3", "--rrd", "--out", str(tmp_path), "--json"])
    assert code == 0
    res = json.loads(text)
    ukf, mhe = res["runs"]
    assert (ukf["estimator"], mhe["estimator"]) == ("ukf", "mhe")
    assert {"window", "stride", "solver", "failed_updates"} <= set(mhe)
    _same_accuracy(mhe["accuracy"], replay(RIG, load_replay_config(None), estimator="mhe", t_end=0.3)["accuracy"])
    rrd = tmp_path / "rig-case-1.rrd"
    assert res["logs"][0]["rrd"] == str(rrd)
    store = rc.RrdReader(rrd).store()
    for lab in ("ukf", "mhe"):
        parts = [c for c in store.stream().filter(content=f"/loads/{lab}/Fx").to_chunks() if not c.is_static]
        assert sum(c.num_rows for c in parts) == 600, lab


def test_demo_from_elsewhere(tmp_path, monkeypatch, fe_cache):
    """Run outside the repository (no recordings/ in the working directory): the sample logs come from the
    package's source tree (editable install) or the installation's share/flexbearing/recordings (wheel), the
    outputs go to the working directory, and the output says where. (The UKF only,
    for speed: the MHE's path through compare is the test above.)"""
    monkeypatch.chdir(tmp_path)
    code, text = _cli(["demo", "--duration", "0.25", "--jobs", "2", "--estimators", "ukf"])
    assert code == 0
    assert (tmp_path / "demo.rrd").is_file() and (tmp_path / "demo-faults.rrd").is_file()
    assert "rerun demo.rrd" in text
    for name in ("comparison.md", "comparison.csv", "rig-case-1-loads.png", "faults-errors.png"):
        assert (tmp_path / "demo" / name).is_file(), name
        assert f"demo/{name}" in text
    from flexbearing.replay import find_sample_logs

    assert all(str(p) in text for p in find_sample_logs())
    # the comparison table per log and pooled, and what the recording shows
    assert text.count("\n  ukf ") == 6 and "all logs: 2 logs" in text
    assert "Loads: Fx, Fy, Fz, Mx, My" in text
    # the real workflow: calibrated on the rig run, applied to every run, the nominal figure beside it
    assert "calibrated on " in text and "calibration.mcap" in text and "applied to every run below" in text
    assert (tmp_path / "demo" / "calibration.toml").is_file()
    assert "UKF RMSE on rig-case-1.mcap, calibrated gauges (nominal gauges): Fx " in text
