"""`flexbearing validate`: Tables 3 and 4 against the full-compliance reference (the issue's criteria)."""

import json

import pytest

from flexbearing.replay.cli import main


@pytest.fixture(scope="module")
def report(reference_fe, tmp_path_factory):
    import contextlib
    import io

    plots = tmp_path_factory.mktemp("plots")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["validate", "--json", "--plots", str(plots)])
    assert rc == 0
    return json.loads(buf.getvalue())


def _case(report, name):
    return next(c for c in report["cases"] if c["name"] == name)


def test_schema(report):
    assert len(report["cases"]) == 8
    for c in report["cases"]:
        assert set(c["loads"]) == {"Fx", "Fy", "Fz", "Mx", "My"}
        assert set(c["rmse"]) == {"rigid", "M1", "M2", "M3", "M4", "M6", "M10"}


def test_radial_5kN_criteria(report):
    c = _case(report, "radial 5 kN")
    r = c["rmse"]
    assert 15.0 <= r["rigid"] <= 60.0  # the paper's order (30 N), within a factor of two
    assert r["M6"] <= 0.5 * r["rigid"]
    assert c["peak"]["M6"] < c["peak"]["rigid"]
    assert abs(c["peak"]["M6"] - c["peak"]["reference"]) < abs(c["peak"]["rigid"] - c["peak"]["reference"])


def test_shapes_improve_every_case(report):
    for c in report["cases"]:
        r = c["rmse"]
        assert r["M3"] < 0.5 * r["rigid"], c["name"]
        assert r["M10"] <= r["M3"] * 1.05, c["name"]
        # the cage-averaged figure tells the same story
        assert c["rmse_cage_avg"]["M6"] < 0.5 * c["rmse_cage_avg"]["rigid"], c["name"]


def test_reference_interpolation_small_against_truncation(report):
    ic = report["reference_interpolation"]
    m6 = _case(report, "radial 5 kN")["rmse"]["M6"]
    assert ic["rmse_N"] < 0.05 * m6


def test_plots_written(report):
    from pathlib import Path

    for p in report["plots"]:
        data = Path(p).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
