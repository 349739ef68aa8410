"""Bearing plausibility (issue 17 item 6): every value of a bearing description is range- and type-checked,
in the TOML form (one-line error naming the file, the row and key, the value and the bound) and in the Python
dataclasses; ``solve`` reports ``converged`` only when the residual meets the tolerance."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexbearing.model import (
    Bearing,
    ConfigError,
    Material,
    Row,
    ball_set,
    bearing_from_dict,
    bearing_to_dict,
    hbu3,
    row_from_catalogue,
    solve,
    solve_rigid,
)
from flexbearing.replay import load_bearing
from flexbearing.replay.cli import main

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"


def _cat(**row):
    """Harris's 209 in the catalogue form (docs/examples/deep-groove-209.toml) with ``row`` changed."""
    base = dict(name="row", n_balls=9, ball_diameter=0.0127, pitch_diameter=0.065, inner_conformity=0.52,
                outer_conformity=0.52, contact_angle_deg=0.0, diametral_clearance=0.0)
    base.update(row)
    mat = {"E": 207.5e9, "nu": 0.3}
    return {"name": "209", "materials": {"inner_ring": dict(mat), "outer_ring": dict(mat), "ball": dict(mat)},
            "rows": [base]}


def _refused(data, *fragments):
    with pytest.raises(ConfigError) as e:
        bearing_from_dict(data, "B.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("B.toml: ")
    for f in fragments:
        assert f in msg, (f, msg)
    return msg


# ---------------------------------------------------------------------------------------------- contact angle

@pytest.mark.parametrize("angle", [95.0, 360.0, 90.0, -90.0, -120.0])
def test_contact_angle_at_or_beyond_90_is_refused(angle):
    _refused(_cat(contact_angle_deg=angle), "rows[0].contact_angle_deg", "|angle| < 90°", repr(angle))


@pytest.mark.parametrize("angle", [0.0, 40.0, -40.0, 89.0, -89.0])
def test_contact_angle_within_90_is_accepted_signed(angle):
    """Deep groove 0° and the signed catalogue form (a back-to-back pair has ±α0)."""
    row = bearing_from_dict(_cat(contact_angle_deg=angle), "B.toml").rows[0]
    assert math.degrees(row.free_contact_angle) == pytest.approx(angle, abs=1e-9)


def test_groove_centre_form_contact_angle_beyond_90_is_refused():
    """R_i0 < R_o0 puts the contact normal past 90° (eq. 5): refused, naming the key and the angle."""
    d = bearing_to_dict(hbu3())
    d["rows"][0]["inner_groove_center_radius"] = 32.60e-3  # R_o0 = 32.69 mm
    msg = _refused(d, "rows[0].inner_groove_center_radius", "|angle| < 90°", "R_i0 > R_o0")
    # atan2(Z_i0 − Z_o0, R_i0 − R_o0) = atan2(−0.37 mm, −0.09 mm) = −103.7°
    assert "-103.67" in msg


# ----------------------------------------------------------------------------------------- balls on the circle

def test_balls_that_do_not_fit_are_refused():
    msg = _refused(_cat(n_balls=100000), "rows[0].n_balls", "100000", "d_m·sin(π/Z) > D", "at most 15 fit")
    assert "do not fit" in msg


def test_ball_fit_is_the_chord_not_the_circumference():
    """Z = 16 passes Z·D < π·d_m (203.2 < 204.2 mm) but the chord 65 sin(π/16) = 12.68 mm < D = 12.7 mm:
    neighbouring balls would overlap. Z = 15 (chord 13.51 mm) fits."""
    assert 16 * 12.7 < math.pi * 65
    _refused(_cat(n_balls=16), "rows[0].n_balls", "16 balls")
    assert bearing_from_dict(_cat(n_balls=15), "B.toml").rows[0].n_balls == 15


# ---------------------------------------------------------------------------------------------- ranges

@pytest.mark.parametrize("key,value,fragment", [
    ("inner_conformity", 0.5, "> 0.5"),
    ("outer_conformity", 0.3, "> 0.5"),
    ("ball_diameter", 0.0, "positive length"),
    ("ball_diameter", -0.0127, "positive length"),
    ("pitch_diameter", 0.0127, "must exceed the ball diameter"),
    ("pitch_diameter", -0.065, "positive length"),
    ("diametral_clearance", 0.0127, "|P_d| <"),            # = D
    ("diametral_clearance", 1.02e-3, "|P_d| <"),           # > 2A = 2 (f_i + f_o − 1) D = 1.016 mm: α_f > 90°
    ("diametral_clearance", -1.1e-3, "|P_d| <"),           # interference beyond 2A
    ("ball_diameter", float("nan"), "finite number"),
    ("diametral_clearance", float("inf"), "finite number"),
])
def test_catalogue_values_out_of_range(key, value, fragment):
    _refused(_cat(**{key: value}), f"rows[0].{key}", fragment)


def test_clearance_bound_is_the_90_degree_free_angle():
    """cos α_f = 1 − P_d / (2 (f_i + f_o − 1) D): just below 2A the row is still a bearing."""
    row = bearing_from_dict(_cat(diametral_clearance=1.0e-3), "B.toml").rows[0]
    A = 0.04 * 0.0127
    assert row.A == pytest.approx(A, rel=1e-12)
    # a radial interference (P_d < 0, as Table 1's HBU3 is in this form: −4.02 µm) is accepted
    assert bearing_from_dict(_cat(diametral_clearance=-4.02e-6), "B.toml").rows[0].A == pytest.approx(A)


@pytest.mark.parametrize("key,value", [("E", 0.0), ("E", -1.0), ("nu", 0.5), ("nu", 0.0), ("nu", -0.2),
                                       ("nu", 0.7), ("E", float("inf"))])
def test_material_values_out_of_range(key, value):
    d = _cat()
    d["materials"]["ball"][key] = value
    _refused(d, f"materials.ball.{key}")


@pytest.mark.parametrize("key,value,fragment", [
    ("axial_interference", 1.0, "axial_interference"),
    ("static_pressure_limit", -1.0, "static_pressure_limit"),
    ("static_pressure_limit", float("inf"), "static_pressure_limit"),
])
def test_top_level_values_out_of_range(key, value, fragment):
    d = bearing_to_dict(hbu3())
    d[key] = value
    _refused(d, fragment, repr(value))


def test_groove_centres_too_far_apart_are_refused():
    d = bearing_to_dict(hbu3())
    d["rows"][1]["outer_groove_center_radius"] = 31.0e-3   # |d| 2.26 mm against 2A = 1.24 mm
    _refused(d, "rows[1].outer_groove_center_radius", "must be < 2A")


# ---------------------------------------------------------------------------------------------- types

@pytest.mark.parametrize("key,value", [
    ("n_balls", "9"), ("n_balls", True), ("n_balls", 9.0), ("n_balls", [9]),
    ("ball_diameter", "0.0127"), ("inner_conformity", True), ("contact_angle_deg", [0.0]),
    ("diametral_clearance", "0"), ("pitch_diameter", None),
])
def test_wrong_types_are_refused_not_coerced(key, value):
    _refused(_cat(**{key: value}), f"rows[0].{key}")


def test_wrong_types_in_the_groove_form_and_materials():
    d = bearing_to_dict(hbu3())
    d["rows"][0]["inner_groove_center_z"] = True
    _refused(d, "rows[0].inner_groove_center_z", "finite number", "True")
    d = _cat()
    d["materials"]["inner_ring"]["E"] = "206e9"
    _refused(d, "materials.inner_ring.E", "'206e9'")
    d = _cat()
    d["hertz"] = 3
    _refused(d, "hertz")


# ---------------------------------------------------------------------------------------------- the Python API

def test_dataclasses_refuse_impossible_bearings():
    r = hbu3().rows[0]
    with pytest.raises(ConfigError, match=r"row 'outboard'\.n_balls: 100000 balls .* do not fit"):
        Row("outboard", 100000, r.ball_diameter, r.inner_groove_radius, r.outer_groove_radius,
            r.inner_groove_center_radius, r.outer_groove_center_radius, r.inner_groove_center_z,
            r.outer_groove_center_z)
    with pytest.raises(ConfigError, match=r"inner_groove_center_radius: .*\|angle\| < 90°"):
        r.__class__(**{**r.__dict__, "inner_groove_center_radius": r.outer_groove_center_radius - 1e-4})
    with pytest.raises(ConfigError, match=r"n_balls: must be an integer"):
        r.__class__(**{**r.__dict__, "n_balls": 15.0})
    with pytest.raises(ConfigError, match=r"row 'x'\.contact_angle: must satisfy \|angle\| < 90°"):
        row_from_catalogue("x", 9, 12.7e-3, 65e-3, 0.52, 0.52, math.radians(95.0))
    with pytest.raises(ConfigError, match=r"row 'x'\.n_balls"):
        row_from_catalogue("x", "9", 12.7e-3, 65e-3, 0.52, 0.52)
    with pytest.raises(ConfigError, match=r"material\.nu: .*0 < nu < 0.5"):
        Material(206e9, 0.5)
    with pytest.raises(ConfigError, match=r"material\.E"):
        Material(True, 0.3)
    with pytest.raises(ConfigError, match=r"bearing: axial_interference: 1\.0 m"):
        Bearing("x", hbu3().rows, axial_interference=1.0)
    with pytest.raises(ConfigError, match=r"bearing: rows\[0\]: must be a Row"):
        Bearing("x", ("row",))
    # replace() re-validates
    with pytest.raises(ConfigError, match=r"n_balls"):
        hbu3().rows[0].__class__(**{**hbu3().rows[0].__dict__, "n_balls": 2})


def test_valid_bearings_still_load():
    """The built-in HBU3, the documented examples, and the catalogue HBU3 with its −4.02 µm interference."""
    assert hbu3().rows[0].pitch_diameter == pytest.approx(65.99e-3, abs=0.01e-3)
    for f, n in (("hbu3.toml", 2), ("deep-groove-209.toml", 1)):
        assert len(load_bearing(EXAMPLES / f).rows) == n
    back = bearing_from_dict(bearing_to_dict(hbu3()), "round-trip")
    assert back == hbu3()


# ---------------------------------------------------------------------------------------------- honest convergence

def test_solve_converged_means_residual_within_tolerance():
    """``Solution.converged`` follows the final residual: one Newton step is not enough for 5 kN on the HBU3
    (residual of order 100 N), and a model that returns NaN never converges."""
    b = ball_set(hbu3())
    sol = solve_rigid(b, [5e3, 0, 0, 0, 0], check=False, max_iter=1)
    assert not sol.converged and np.abs(sol.residual).max() > 1.0

    def nan_model(d):
        return np.full(d.shape, np.nan), np.broadcast_to(np.eye(5), d.shape + (5,)).copy()

    sol = solve(nan_model, [1e3, 0, 0, 0, 0], radius=0.033)
    assert not sol.converged


def test_single_row_moment_is_a_reaction_not_a_residual(tmp_path, capsys):
    """The 95° probe's "converged with an unbalanced My": a single row has its tilts held at zero, and the
    moment the balls transmit on them was printed as residual though the solve never balances it. Now it is
    the mounting's reaction, named as such, and ``loads = requested + reactions + residual``."""
    p = tmp_path / "ac40.toml"
    p.write_text((EXAMPLES / "deep-groove-209.toml").read_text().replace(
        "contact_angle_deg = 0.0", "contact_angle_deg = 40.0"))
    assert main(["solve", "--bearing", str(p), "--load", "Fx=8900", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["converged"] and d["fixed_dofs"] == ["gx", "gy"]
    assert d["reactions"]["My"] == pytest.approx(1.453, abs=0.01)      # N m
    for n in ("Fx", "Fy", "Fz", "Mx", "My"):
        total = d["requested"][n] + d.get("reactions", {}).get(n, 0.0) + d["residual"][n]
        assert d["loads"][n] == pytest.approx(total, abs=1e-9)
    assert d["residual"]["My"] == 0.0 and abs(d["residual"]["Fx"]) < 1e-6
    assert main(["solve", "--bearing", str(p), "--load", "Fx=8900"]) == 0
    assert "reactions on the fixed DOFs (gx, gy held at zero)" in capsys.readouterr().out


@pytest.mark.parametrize("change,fragment", [
    ("contact_angle_deg = 95.0", "rows[0].contact_angle_deg: must satisfy |angle| < 90° (got 95.0°)"),
    ("contact_angle_deg = 360.0", "rows[0].contact_angle_deg: must satisfy |angle| < 90° (got 360.0°)"),
    ("n_balls = 100000", "rows[0].n_balls: 100000 balls"),
])
def test_probe_rows_exit_2_with_one_line(tmp_path, capsys, change, fragment):
    """Issue 17's probe table, item 6: each a one-line error naming file and key, exit 2, nothing on stdout."""
    key = change.split(" = ")[0]
    text = (EXAMPLES / "deep-groove-209.toml").read_text()
    old = next(line for line in text.splitlines() if line.startswith(key + " = "))
    p = tmp_path / "B.toml"
    p.write_text(text.replace(old, change))
    assert main(["solve", "--bearing", str(p), "--load", "Fx=8900"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and str(p) in err and fragment in err
