"""Monte-Carlo consistency of the UKF on the twin experiment (``flexbearing consistency``, small version).

The twin's truth is the filter's own model with white noise only, so the load NEES must be χ²(5): with 3
runs of 1 s the time-averaged ANEES has a tight band around 5 (steps are correlated, so the band is wider
than χ² of all samples; we assert [3.5, 7.0], measured 4.6) and most per-step ANEES lie in χ²(15)/3's
95 % band. NIS per gauge must be near 1 (measured 0.94: the unscented S is slightly conservative).
"""

from __future__ import annotations

import json

import pytest

from flexbearing.replay.cli import main


def test_twin_consistency(fe_cache, tmp_path, capsys):
    assert main(["consistency", "--runs", "3", "--duration", "1.0", "--keep", str(tmp_path), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["truth_model"] == "reduced" and res["runs"] == 3
    assert 3.5 < res["anees"] < 7.0, res["anees"]
    assert res["anees_steps_inside_band"] > 0.8
    assert 0.8 < res["anis_per_dof"] < 1.1
    assert all(0.7 <= c <= 1.0 for c in res["coverage_2sigma"].values())
    assert res["anees_band_95"][0] == pytest.approx(2.0875, abs=1e-3)  # chi2.ppf(0.025, 15) / 3
