"""The instrumented bearing (model/_instrumented.py): one description of bearing, outer ring and gauges; the
ring and the gauges derived from the rows in the HBU3's proportions; the HBU3 as its built-in instance."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from flexbearing.model import (ConfigError, RingGeometry, bearing_to_dict, derive_ring_geometry, hbu3, hertz_patch,
                               instrument, instrumented_from_dict, instrumented_hbu3, row_from_catalogue)
from flexbearing.model import Bearing, Material


def _own(scale: float = 1.0, n_balls=(13, 13), angle_deg=32.0, E=208e9) -> Bearing:
    """A double-row hub bearing in catalogue form, all lengths times ``scale``."""
    D, dm, z = 13.494e-3 * scale, 70e-3 * scale, 9.8e-3 * scale
    rows = (row_from_catalogue("outboard", n_balls[0], D, dm, 0.515, 0.525, math.radians(-angle_deg), 0.0, z),
            row_from_catalogue("inboard", n_balls[1], D, dm, 0.515, 0.525, math.radians(angle_deg), 0.0, -z))
    m = Material(E, 0.3)
    return Bearing("own", rows, m, m, m, axial_interference=40e-6 * scale)


def _rows_toml(rows) -> list[dict]:
    return [{"name": r.name, "n_balls": r.n_balls, "ball_diameter": r.ball_diameter,
             "inner_groove_radius": r.inner_groove_radius, "outer_groove_radius": r.outer_groove_radius,
             "inner_groove_center_radius": r.inner_groove_center_radius,
             "outer_groove_center_radius": r.outer_groove_center_radius,
             "inner_groove_center_z": r.inner_groove_center_z, "outer_groove_center_z": r.outer_groove_center_z}
            for r in rows]


def test_hbu3_is_the_built_in_instance_of_table_1():
    """The HBU3's derived ring is the FE study's default ring; its raceways are Table 1's outer grooves with the
    nominal contact angle 36 deg; its gauges are the paper's 4 x 2 over the groove centres."""
    ib = instrumented_hbu3()
    assert ib.ring == RingGeometry()
    assert ib.ring.bore_radius == pytest.approx(32.69e-3 + 6.73e-3, abs=1e-15)  # R_ref = R_o0 + r_o (Table 1)
    rw = ib.raceways()
    assert [r.name for r in rw] == ["outboard", "inboard"]
    assert [r.z_groove for r in rw] == [8.81e-3, -8.81e-3]
    assert all(r.groove_radius == 32.69e-3 and r.groove_curvature == 6.73e-3 for r in rw)
    assert [math.degrees(r.contact_angle) for r in rw] == pytest.approx([36.0, -36.0], abs=1e-12)
    # the Hertz patch of the unit loads: the 1 kN outer contact, a = 1.28 mm, b = 0.217 mm (within 1e-5 of the
    # function's Table 1 defaults; the row's own pitch diameter is 65.994 mm against 65.99 mm)
    a, b = hertz_patch(1000.0)
    assert rw[0].a == pytest.approx(a, rel=1e-5) and rw[0].b == pytest.approx(b, rel=1e-5)
    g = ib.gauges
    assert g.names == ("outboard@0", "outboard@90", "outboard@180", "outboard@270",
                       "inboard@0", "inboard@90", "inboard@180", "inboard@270")
    assert np.allclose(np.degrees(g.azimuth), [0, 90, 180, 270] * 2)
    assert np.array_equal(g.z, [8.81e-3] * 4 + [-8.81e-3] * 4) and np.array_equal(g.row, [0] * 4 + [1] * 4)
    assert ib.profile_z == 0.0 and ib.bearing == hbu3()


def test_derived_ring_scales_with_the_bearing():
    """A bearing with every length times s gets the ring with every length times s, bolt springs times s (same
    material), the same angles; a stiffer outer-ring material scales the springs and sets the ring's E, nu."""
    base, big = derive_ring_geometry(_own(1.0)), derive_ring_geometry(_own(1.3))
    for f in dataclasses.fields(RingGeometry):
        a, b = getattr(base, f.name), getattr(big, f.name)
        if f.name in ("bore_radius", "outer_radius", "z_min", "z_max", "flange_z", "flange_thickness",
                      "flange_disc_radius", "lug_radius", "bolt_radius", "washer_radius", "bolt_k_radial",
                      "bolt_k_tangential", "bolt_k_axial"):
            assert b == pytest.approx(1.3 * a, rel=1e-12), f.name
        else:
            assert b == a, f.name
    # the ring sits around the raceways: bore at the groove bottom, rows inside the ring, flange between them
    b = _own()
    r = b.rows[0]
    assert base.bore_radius == pytest.approx(r.outer_groove_center_radius + r.outer_groove_radius, rel=1e-15)
    assert base.z_min < -abs(r.outer_groove_center_z) and base.z_max > abs(r.outer_groove_center_z)
    stiff = derive_ring_geometry(dataclasses.replace(b, outer_material=Material(2 * 208e9, 0.28)))
    assert stiff.bolt_k_axial == pytest.approx(2 * base.bolt_k_axial, rel=1e-12)
    assert stiff.youngs_modulus == 2 * 208e9 and stiff.poisson_ratio == 0.28


def test_a_file_with_materials_and_rows_only_is_a_complete_instrumented_bearing():
    b = _own(n_balls=(13, 14))  # rows may differ
    d = bearing_to_dict(b)
    ib = instrumented_from_dict(d, "own.toml")
    assert ib.bearing == instrument(b).bearing
    assert ib.ring == derive_ring_geometry(b)
    assert ib.gauges.n == 8 and ib.gauges.names[0] == "outboard@0"
    assert np.allclose(ib.gauges.z[:4], b.rows[0].outer_groove_center_z)
    # the FE study's unit loads along each row's free contact angle, signed as Raceway (+ for the outboard row)
    assert [math.degrees(a) for a in ib.load_angles] == pytest.approx([32.0, -32.0], abs=1e-9)
    assert ib.profile_z == pytest.approx(0.0, abs=1e-15)
    # the hash: of the content, not the name; stable through the TOML form; changed by the gauges
    assert instrumented_from_dict(dict(d, name="x")).content_hash == ib.content_hash
    moved = instrumented_from_dict(dict(d, gauges={"azimuths_deg": [0, 120, 240]}))
    assert moved.gauges.n == 6 and moved.content_hash != ib.content_hash


def test_optional_tables_override_single_keys():
    d = bearing_to_dict(_own())
    d["outer_ring"] = {"outer_radius": 0.057, "bolt_azimuths_deg": [0, 90, 180, 270], "load_angles_deg": [30, -30]}
    d["gauges"] = {"rows": ["inboard"], "azimuths_deg": [10, 100], "z": [-0.011], "gauge_factor": 2.1}
    ib = instrumented_from_dict(d, "own.toml")
    derived = derive_ring_geometry(_own())
    assert ib.ring.outer_radius == 0.057 and ib.ring.bore_radius == derived.bore_radius
    assert np.degrees(ib.ring.bolt_azimuths) == pytest.approx([0, 90, 180, 270])
    assert [math.degrees(a) for a in ib.load_angles] == pytest.approx([30, -30])
    assert ib.gauges.names == ("inboard@10", "inboard@100")
    assert np.array_equal(ib.gauges.row, [1, 1]) and np.allclose(ib.gauges.z, -0.011)
    assert np.allclose(ib.gauges.gauge_factor, 2.1)


@pytest.mark.parametrize("change,match", [
    ({"outer_ring": {"flange_radius": 0.05}}, r"own.toml: outer_ring: unknown key\(s\) flange_radius"),
    ({"outer_ring": {"outer_radius": 0.03}}, r"own.toml: outer_ring: bore_radius must be smaller"),
    ({"gauges": {"rows": ["middle"]}}, r"own.toml: gauges.rows: unknown row 'middle'"),
    ({"gauges": {"z": [0.01]}}, r"own.toml: gauges.z: one axial place per gauged row \(2\), got 1"),
    ({"gauges": {"z": [0.5, -0.01]}}, r"gauges.z: gauges must sit on the ring"),
    ({"gauges": {"gauge_factor": -2}}, r"own.toml: gauges.gauge_factor: must be > 0"),
    ({"outer_ring": {"load_angles_deg": [30]}}, r"outer_ring.load_angles_deg: one angle per row \(2\), got 1"),
    ({"fe": {"results": 3}}, r"own.toml: fe.results: must be the path"),
])
def test_bad_tables_name_the_file_and_the_key(change, match):
    with pytest.raises(ConfigError, match=match):
        instrumented_from_dict({**bearing_to_dict(_own()), **change}, "own.toml")


def test_other_bearing_types_are_told_which_tables_they_need():
    single = bearing_to_dict(_own())
    single["rows"] = single["rows"][:1]
    with pytest.raises(ConfigError, match=r"one.toml: \[outer_ring\] and \[gauges\]: a bearing with 1 row\(s\) "
                                          r"needs the \[outer_ring\] and \[gauges\] tables"):
        instrumented_from_dict(single, "one.toml")
    # with both tables it is described
    single["outer_ring"] = {"bore_radius": 0.042, "outer_radius": 0.052, "z_min": -0.01, "z_max": 0.01}
    single["gauges"] = {}
    ib = instrumented_from_dict(single, "one.toml")
    assert ib.gauges.n == 4 and ib.ring.flange
