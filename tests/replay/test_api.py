"""The public estimation API (``import flexbearing as fb``): the same numbers as the command line, streaming
equal to whole-log, typed results, clean errors, and the README's example as written."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import flexbearing as fb

ROOT = Path(__file__).resolve().parents[2]
RIG = ROOT / "recordings" / "rig-case-1.mcap"
DUR = 0.4  # s of the log: acquisition (50 ms), burn-in (one cage revolution, 0.14 s) and 0.2 s scored


@pytest.fixture(scope="module")
def est(ring_fe):
    return fb.estimate(RIG, fb.hbu3(), t_end=DUR)


def test_estimate_shapes_units_and_summary(est):
    n = est.t.size
    assert n == est.summary["n_samples"] == round(DUR * 2000)
    assert est.loads.shape == (n, 5) and est.covariance.shape == (n, 5, 5) and est.sigma.shape == (n, 5)
    # the reported 1σ is the covariance's diagonal; the covariance is symmetric positive definite
    assert np.array_equal(est.sigma, np.sqrt(np.einsum("kii->ki", est.covariance)))
    assert np.allclose(est.covariance, np.swapaxes(est.covariance, 1, 2), rtol=0, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(est.covariance) > 0)
    assert est.cage.shape == (n, 2) and est.used.shape == (n, 8) and est.truth.shape == (n, 5)
    s = est.summary
    assert s["estimator"] == "ukf" and s["acquisitions"] == 1 and s["warnings"] == []
    # the log has /truth/displacement: the displacement's NEES is scored (it was always null before)
    assert s["anees"] is not None and s["anees_delta"] is not None
    # the loads are the paper's Table 6 case (Fx 4.9 kN): a physical sanity bound, not a tuned figure
    assert abs(float(np.median(est.loads[-200:, 0])) - 4900.0) < 1500.0
    json.dumps(s)  # the summary is plain JSON


def test_api_equals_replay_csv_of_the_command_line(est, tmp_path):
    """``fb.estimate`` and ``flexbearing replay --csv`` run the same pipeline: equal to 1e-12 (the CSV's
    %.17g round-trips; the CLI runs in another process, with the kernels loaded from numba's cache)."""
    import pandas as pd

    csv = tmp_path / "est.csv"
    subprocess.run([sys.executable, "-m", "flexbearing", "replay", str(RIG), "--duration", str(DUR), "--csv",
                    str(csv)], check=True, capture_output=True, text=True, cwd=tmp_path)
    cli = pd.read_csv(csv, keep_default_na=False, na_values={"nis": ["nan"]}, dtype={"masked": str})
    api = est.to_pandas()
    assert list(api.columns) == list(cli.columns)
    assert api["masked"].tolist() == cli["masked"].tolist()
    num = [c for c in api.columns if c != "masked"]
    a, b = api[num].to_numpy(float), cli[num].to_numpy(float)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    assert np.all(np.abs(a[ok] - b[ok]) <= 1e-12 * np.maximum(1.0, np.abs(b[ok])))


def test_streaming_blocks_equal_the_whole_log(est):
    stream = fb.estimate_blocks(RIG, fb.hbu3(), t_end=DUR)
    with pytest.raises(RuntimeError, match="summary"):
        stream.summary
    blocks = list(stream)
    assert len(blocks) > 1 and all(isinstance(b, fb.EstimateChunk) for b in blocks)
    assert np.array_equal(np.concatenate([b.loads for b in blocks]), est.loads)
    assert np.array_equal(np.concatenate([b.covariance for b in blocks]), est.covariance)
    assert stream.summary["accuracy"] == est.summary["accuracy"]
    with pytest.raises(RuntimeError, match="iterated once"):
        list(stream)


def test_errors_name_the_argument(tmp_path):
    with pytest.raises(ValueError, match="estimator must be one of"):
        fb.estimate(RIG, estimator="kalman")
    other = fb.hbu3().replace(name="other")
    with pytest.raises(ValueError, match="recorded for bearing 'HBU3'.*the bearing in use is 'other'"):
        fb.estimate(RIG, other)
    with pytest.raises(TypeError, match="calibration must be"):
        fb.estimate(RIG, calibration=3.0)
    with pytest.raises(fb.replay.LogError, match="missing.mcap: cannot open"):
        fb.estimate(tmp_path / "missing.mcap")


def test_readme_api_example_runs_as_written(ring_fe, tmp_path, monkeypatch):
    """The README's Python example, executed as written from the repository root."""
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    example = [b for b in blocks if "fb.estimate(" in b]
    assert example, "README has no fb.estimate example"
    monkeypatch.chdir(ROOT)
    ns: dict = {}
    exec(compile(example[0], "README.md", "exec"), ns)
    est = ns["est"]
    assert isinstance(est, fb.Estimate) and est.loads.shape[1] == 5
    assert est.summary["calibration"] is not None


def test_own_bearing_through_its_measurement_model(truth_models, tmp_path):
    """A bearing's own strain model (here the test bundle's closed-form one, no FE) through ``measurement=``:
    a twin log (the estimator's own model, noise only) is estimated to within a few noise-limited σ."""
    from flexbearing.estimator import BearingUKFConfig
    from flexbearing.model import StrainMeasurement, ball_set
    from flexbearing.replay import SensorSpec, SimSettings, simulate

    log = tmp_path / "twin.mcap"
    simulate(truth_models, "rig-case-1", 0.4, seed=3, out=log, truth_model="reduced",
             settings=SimSettings(sensor=SensorSpec(noise_rms=2e-6)), progress=False)
    tm = truth_models
    meas = StrainMeasurement(ball_set(tm.bearing), tm.ring, tm.reduced_strain)
    cfg = fb.ReplayConfig(ukf=BearingUKFConfig(shapes=6, position_states=False), model_error_loads=(0.0,) * 5)
    est = fb.estimate(log, tm.bearing, config=cfg, measurement=meas)
    acc = est.summary["accuracy"]
    assert est.summary["acquisitions"] == 1
    for name in ("Fx", "Fy"):  # the radial forces are well observed (docs/observability.md)
        assert acc[name]["rmse"] < 4 * float(np.median(est.sigma[:, "Fx Fy".split().index(name)])) + 50.0, acc
    with pytest.raises(ValueError, match="differs from the measurement model's bearing"):
        fb.estimate(log, tm.bearing.replace(name="other"), config=cfg, measurement=meas)
