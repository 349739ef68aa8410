"""Bearing TOML files: the documented format, round trip, and errors that name the file and key."""

import math

import numpy as np
import pytest

from flexbearing.model import ConfigError, ball_set, ball_state, bearing_to_dict, hbu3, solve_rigid
from flexbearing.replay import load_bearing
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"


def _write(tmp_path, text, name="b.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_hbu3_example_equals_builtin():
    b = load_bearing(EXAMPLES / "hbu3.toml")
    assert b == hbu3()


def test_default_is_hbu3():
    assert load_bearing(None) == hbu3()


def test_roundtrip_to_dict(tmp_path):
    import tomllib

    d = bearing_to_dict(hbu3())
    from flexbearing.model import bearing_from_dict

    b = bearing_from_dict(d, "x")
    assert b.rows[0].ball_phase == hbu3().rows[0].ball_phase
    assert b == hbu3()
    assert tomllib  # the dict form is plain TOML-able data
    assert all(isinstance(v, (int, float, str, dict, list)) for v in d.values())


def test_catalogue_form_solves_like_groove_form():
    """The 209 example (catalogue form) reproduces Harris's Q_max ≈ 4337 N at 8.9 kN."""
    b = ball_set(load_bearing(EXAMPLES / "deep-groove-209.toml"))
    q = ball_state(b, solve_rigid(b, [8900.0, 0, 0, 0, 0]).displacement).Q
    assert q.max() == pytest.approx(4337.0, rel=1e-3)


def test_catalogue_hbu3_equivalent(tmp_path):
    """HBU3 rows in catalogue form (d_m, f, α0, P_d) give the same geometry as the groove-centre form.

    Table 1's groove centres are |d| = 0.62201 mm apart against A = 0.62 mm: a built-in radial
    interference that the catalogue form expresses as a negative diametral clearance 2(A − |d|).
    """
    r = hbu3().rows[0]
    pd = 2 * (r.A - math.hypot(r.inner_groove_center_radius - r.outer_groove_center_radius,
                               r.inner_groove_center_z - r.outer_groove_center_z))
    assert pd == pytest.approx(-4.02e-6, abs=0.01e-6)
    text = f"""
name = "HBU3-cat"
axial_interference = 30e-6
[[rows]]
name = "outboard"
n_balls = 15
ball_diameter = 0.0127
pitch_diameter = {r.pitch_diameter!r}
inner_conformity = {r.inner_conformity!r}
outer_conformity = {r.outer_conformity!r}
contact_angle_deg = {math.degrees(r.free_contact_angle)!r}
diametral_clearance = {pd!r}
z = {r.inner_groove_center_z - (r.inner_groove_radius - r.ball_diameter / 2) * math.sin(r.free_contact_angle)!r}
[[rows]]
name = "inboard"
n_balls = 15
ball_diameter = 0.0127
pitch_diameter = {r.pitch_diameter!r}
inner_conformity = {r.inner_conformity!r}
outer_conformity = {r.outer_conformity!r}
contact_angle_deg = {-math.degrees(r.free_contact_angle)!r}
diametral_clearance = {pd!r}
z = {-(r.inner_groove_center_z - (r.inner_groove_radius - r.ball_diameter / 2) * math.sin(r.free_contact_angle))!r}
"""
    b = load_bearing(_write(tmp_path, text))
    for got, want in zip(b.rows, hbu3().rows):
        for key in ("inner_groove_center_radius", "outer_groove_center_radius",
                    "inner_groove_center_z", "outer_groove_center_z"):
            assert getattr(got, key) == pytest.approx(getattr(want, key), abs=1e-12), key
    q1 = ball_state(ball_set(b), solve_rigid(ball_set(b), [5e3, 0, 0, 0, 0]).displacement).Q
    q0 = ball_state(ball_set(hbu3()), solve_rigid(ball_set(hbu3()), [5e3, 0, 0, 0, 0]).displacement).Q
    np.testing.assert_allclose(q1, q0, rtol=1e-6)


BAD = [
    ("ball_diameter = 0.0127", "ball_diameter = -0.0127", r"rows\[0\]\.ball_diameter"),
    ("inner_conformity = 0.52", "inner_conformity = 0.5", r"rows\[0\]\.inner_conformity.*> 0.5"),
    ("name = \"row\"", "name = \"row\"\ncolour = \"red\"", r"rows\[0\].*unknown key.*colour"),
    ("n_balls = 9", "n_balls = 9.5", r"rows\[0\]\.n_balls"),
    ("E = 207.5e9, nu = 0.3 }\nouter", "E = -1.0, nu = 0.3 }\nouter", r"materials\.inner_ring\.E"),
]


@pytest.mark.parametrize("old,new,pattern", BAD)
def test_bad_values_name_file_and_key(tmp_path, old, new, pattern):
    text = (EXAMPLES / "deep-groove-209.toml").read_text()
    assert old in text
    p = _write(tmp_path, text.replace(old, new, 1))
    with pytest.raises(ConfigError, match=pattern) as e:
        load_bearing(p)
    assert str(p) in str(e.value)


def test_groove_radius_smaller_than_ball(tmp_path):
    text = (EXAMPLES / "hbu3.toml").read_text().replace(
        "inner_groove_radius = 0.00659           # r_i", "inner_groove_radius = 0.006", 1)
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=r"b.toml: rows\[0\]\.inner_groove_radius: groove radius"):
        load_bearing(p)


def test_unknown_top_level_key(tmp_path):
    text = "preload = 3\n" + (EXAMPLES / "hbu3.toml").read_text()
    with pytest.raises(ConfigError, match=r"b.toml: unknown key\(s\) preload"):
        load_bearing(_write(tmp_path, text))


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml: no such file"):
        load_bearing(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="b.toml: not valid TOML"):
        load_bearing(_write(tmp_path, "rows = [[[\n"))
    with pytest.raises(ConfigError, match=r"rows: at least one"):
        load_bearing(_write(tmp_path, "name = 'x'\n"))


def test_hbu3_file_is_the_built_in_instrumented_bearing():
    """docs/examples/hbu3.toml read by ``--bearing`` is the built-in instance: the same FE studies (cache key)."""
    from flexbearing.model import instrumented_hbu3
    from flexbearing.replay import load_instrumented_bearing, ring_study_settings, study_key

    a, b = load_instrumented_bearing(EXAMPLES / "hbu3.toml"), instrumented_hbu3()
    assert a.content_hash == b.content_hash and a.raceways() == b.raceways() and a.ring == b.ring
    assert study_key(a, a.ring, ring_study_settings()) == study_key(b, b.ring, ring_study_settings())
    assert load_instrumented_bearing(None).content_hash == b.content_hash
