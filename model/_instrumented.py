r"""An instrumented bearing: the bearing, the outer ring its FE study meshes, and the strain gauges.

One description (docs/bearing-config.md) serves every command: the bearing TOML's ``[materials]`` and
``[[rows]]`` (:class:`~flexbearing.model.Bearing`, paper Table 1) and two optional tables, ``[outer_ring]``
(:class:`RingGeometry`: what the built-in FE study of §4.1.1 needs) and ``[gauges]`` (the gauge layout).
For a double-row bearing without them, both are derived from the rows (:func:`derive_ring_geometry`,
:func:`derive_gauges`): a flanged hub-bearing outer ring sized around the raceways in the proportions of
the built-in HBU3's, and 4 azimuths x 2 rows of circumferential gauges over the outer groove centres (the
paper's layout, §5.2). The built-in HBU3 (:func:`instrumented_hbu3`) is this description of
:func:`~flexbearing.model.hbu3`, with Table 1's nominal contact angle of 36 deg for the FE study's unit loads.

Pure data and arithmetic (no scikit-fem, no files): the FE study itself is :mod:`._fe`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Mapping

import numpy as np

from ._bearing import Bearing, ConfigError, bearing_from_dict, bearing_hash, bearing_to_dict, content_hash, hbu3
from ._strain import GaugeLayout

__all__ = [
    "RingGeometry", "Raceway", "InstrumentedBearing", "plain_ring", "hertz_patch", "hbu3_raceways",
    "default_gauges", "derive_ring_geometry", "derive_gauges", "instrument", "instrumented_hbu3",
    "instrumented_from_dict", "instrumented_to_dict",
]

_DEG = np.pi / 180.0


@dataclass(frozen=True)
class RingGeometry:
    """Outer ring of a wheel-bearing unit with a bolted flange: what the built-in FE study meshes.

    Defaults are the built-in HBU3's ring, a stand-in for the paper's CAD model
    (not public): bore at the groove bottom R_o0 + r_o of Table 1, OD 104 mm,
    length 52 mm, an 8 mm thick flange disc to 110 mm diameter with four lugs
    to 140 mm diameter, bolts on a 124 mm circle at 45, 135, 225, 315 deg.
    :func:`derive_ring_geometry` sizes another double-row bearing's ring in
    these proportions.  The bolt stiffnesses stand for the
    knuckle (§4.1.1: "spring connections at each of the bolt holes"); the
    values are representative, not measured.  Use :func:`plain_ring` for the
    axisymmetric ring on a radial elastic foundation (ring-theory check).
    """

    #: Bore radius [m]; the bore is a cylinder at the groove bottom
    #: R_ref = R_o0 + r_o = 39.42 mm (grooves not resolved).
    bore_radius: float = 39.42e-3
    #: Outer radius of the ring body (gauge surface) [m].
    outer_radius: float = 52.0e-3
    #: Axial start (inboard end) of the ring [m].
    z_min: float = -26.0e-3
    #: Axial end (outboard end) of the ring [m].
    z_max: float = 26.0e-3
    #: Whether the ring carries the bolted flange (False: plain ring).
    flange: bool = True
    #: Axial position of the flange mid-plane [m].
    flange_z: float = -1.0e-3
    #: Axial thickness of flange disc and lugs [m].
    flange_thickness: float = 8.0e-3
    #: Outer radius of the continuous flange disc [m] (= outer_radius: lugs only).
    flange_disc_radius: float = 55.0e-3
    #: Outer radius of the bolt lugs [m].
    lug_radius: float = 70.0e-3
    #: Half of the angular width of each lug [rad].
    lug_half_angle: float = 10.0 * _DEG
    #: Azimuths of the bolts (= lug centres) [rad], psi = 0 along +x.
    bolt_azimuths: tuple = (45.0 * _DEG, 135.0 * _DEG, 225.0 * _DEG, 315.0 * _DEG)
    #: Radius of the bolt circle [m].
    bolt_radius: float = 62.0e-3
    #: Half-size of the square washer patch the bolt spring acts on [m]
    #: (radial half-size; the angular half-size is this over bolt_radius).
    washer_radius: float = 5.0e-3
    #: Bolt spring stiffness, radial (along the bolt's radius vector) [N/m] per bolt.
    bolt_k_radial: float = 2.0e8
    #: Bolt spring stiffness, tangential [N/m] per bolt.
    bolt_k_tangential: float = 2.0e8
    #: Bolt spring stiffness, axial [N/m] per bolt.
    bolt_k_axial: float = 5.0e8
    #: Faces of the lug carrying the washer springs: "inboard" (knuckle side,
    #: z = flange_z - t/2) or "both" (half the stiffness on each face).
    bolt_faces: str = "inboard"
    #: Radial elastic foundation on the outer cylinder [N/m^3] (pressure per
    #: unit radial displacement); 0 for the flanged ring.
    foundation_stiffness: float = 0.0
    #: Tangential and axial foundation stiffness as a fraction of the radial
    #: one [-]; only removes the torsion and axial rigid-body modes.
    foundation_shear_ratio: float = 1.0e-4
    #: Young's modulus [Pa].
    youngs_modulus: float = 206.0e9
    #: Poisson's ratio [-].
    poisson_ratio: float = 0.3

    def __post_init__(self):
        if not self.bore_radius < self.outer_radius:
            raise ValueError("bore_radius must be smaller than outer_radius")
        if not self.z_min < self.z_max:
            raise ValueError("z_min must be smaller than z_max")
        if self.bolt_faces not in ("inboard", "both"):
            raise ValueError("bolt_faces must be 'inboard' or 'both'")
        if self.flange:
            zf0 = self.flange_z - 0.5 * self.flange_thickness
            zf1 = self.flange_z + 0.5 * self.flange_thickness
            if not (self.z_min <= zf0 < zf1 <= self.z_max):
                raise ValueError("flange must lie within [z_min, z_max]")
            if not (self.outer_radius <= self.flange_disc_radius
                    < self.bolt_radius - self.washer_radius
                    and self.bolt_radius + self.washer_radius <= self.lug_radius):
                raise ValueError("need outer_radius <= flange_disc_radius < "
                                 "bolt patch <= lug_radius")
            if self.washer_radius / self.bolt_radius >= self.lug_half_angle:
                raise ValueError("washer patch wider than the lug")
        elif self.foundation_stiffness <= 0.0:
            raise ValueError("a ring without flange needs foundation_stiffness > 0")

    @property
    def length(self) -> float:
        """Axial length of the ring [m]."""
        return self.z_max - self.z_min


def plain_ring(bore_radius: float = 39.42e-3, outer_radius: float = 42.0e-3,
               length: float = 4.0e-3, foundation_stiffness: float = 1.0e9,
               **kwargs) -> RingGeometry:
    """Axisymmetric ring without flange on a uniform radial elastic foundation.

    Parameters
    ----------
    bore_radius, outer_radius, length
        Ring cross-section [m]; the ring spans z in [-length/2, length/2].
    foundation_stiffness
        Radial foundation modulus on the outer cylinder [N/m^3].
    **kwargs
        Further :class:`RingGeometry` fields (E, nu, ...).

    Returns
    -------
    RingGeometry
    """
    return RingGeometry(bore_radius=bore_radius, outer_radius=outer_radius,
                        z_min=-0.5 * length, z_max=0.5 * length, flange=False,
                        foundation_stiffness=foundation_stiffness, **kwargs)


@dataclass(frozen=True)
class Raceway:
    """One outer raceway (row) and the contact patch its unit loads act on.

    The unit load is the force of a ball on the outer ring, 1 N along the
    nominal contact normal ``(cos a, -sin a)`` in (r, z), with ``a`` the signed
    contact angle: positive for the outboard row at z > 0 (normal outward and
    toward the bearing centre, O arrangement), negative for the inboard row.
    """

    #: Row name.
    name: str
    #: Axial position of the outer groove centre Z_o0 [m] (Table 1, signed).
    z_groove: float
    #: Radius of the outer groove-centre locus R_o0 [m] (Table 1).
    groove_radius: float
    #: Outer groove curvature radius r_o [m] (Table 1).
    groove_curvature: float
    #: Signed nominal contact angle [rad] (sign as above).
    contact_angle: float
    #: Circumferential semi-axis of the Hertz ellipse [m].
    a: float = 2.0e-3
    #: Transverse semi-axis of the Hertz ellipse [m].
    b: float = 0.35e-3

    @property
    def normal(self) -> np.ndarray:
        """Unit load direction (n_r, n_z) [-]."""
        return np.array([np.cos(self.contact_angle), -np.sin(self.contact_angle)])

    @property
    def contact_point(self) -> np.ndarray:
        """Raceway contact point (r, z) [m] on the groove circle."""
        return (np.array([self.groove_radius, self.z_groove])
                + self.groove_curvature * self.normal)

    def bore_point(self, bore_radius: float) -> np.ndarray:
        """Where the line of action meets the bore cylinder, (r, z) [m]."""
        c = self.contact_point
        n = self.normal
        s = (bore_radius - c[0]) / n[0]
        return c + s * n


def hertz_patch(load: float = 1000.0, ball_diameter: float = 12.70e-3,
                groove_curvature: float = 6.73e-3, pitch_diameter: float = 65.99e-3,
                contact_angle: float = 36.0 * _DEG, youngs_modulus: float = 206.0e9,
                poisson_ratio: float = 0.3) -> tuple[float, float]:
    """Semi-axes of the ball / outer-raceway Hertz contact ellipse.

    Exact elliptic-integral route (notes "Hertz point contact"): curvature sum
    and difference of the outer contact, ellipticity from
    F = [(k^2+1)E(m) - 2K(m)] / [(k^2-1)E(m)], m = 1 - 1/k^2, then
    a = (6 k^2 E(m) Q R' / (pi E*))^(1/3), b = a / k.

    Parameters
    ----------
    load
        Ball load Q [N].
    ball_diameter, groove_curvature, pitch_diameter
        D, r_o, d_m [m].
    contact_angle
        Contact angle [rad].
    youngs_modulus, poisson_ratio
        Steel for ball and ring [Pa], [-].

    Returns
    -------
    a, b : float
        Semi-axes along the rolling (circumferential) and transverse
        directions [m].  HBU3 outer contact at 1 kN: a = 1.28 mm, b = 0.217 mm
        (a = 2.0 mm would need about 3.8 kN, since a ~ Q^(1/3)).
    """
    from scipy.optimize import brentq
    from scipy.special import ellipe, ellipk

    D = ball_diameter
    f = groove_curvature / D
    g = D * np.cos(contact_angle) / pitch_diameter
    rho_sum = (4.0 - 1.0 / f - 2.0 * g / (1.0 + g)) / D
    F = (1.0 / f - 2.0 * g / (1.0 + g)) / (4.0 - 1.0 / f - 2.0 * g / (1.0 + g))

    def res(k):
        m = 1.0 - 1.0 / k**2
        return ((k**2 + 1) * ellipe(m) - 2 * ellipk(m)) / ((k**2 - 1) * ellipe(m)) - F

    k = brentq(res, 1.0001, 100.0)
    m = 1.0 - 1.0 / k**2
    e_star = youngs_modulus / (2.0 * (1.0 - poisson_ratio**2))
    # effective radius R' = 1 / rho_sum ; a^3 = 3 k^2 E(m) Q / (2 pi E* rho_sum) * 2
    a = (6.0 * k**2 * ellipe(m) * load / (np.pi * 2.0 * e_star * rho_sum)) ** (1.0 / 3.0)
    return float(a), float(a / k)


def hbu3_raceways(patch_load: float = 1000.0) -> tuple[Raceway, ...]:
    """The two outer raceways of the built-in HBU3 (outboard +z, inboard -z): ``instrumented_hbu3().raceways()``.

    Parameters
    ----------
    patch_load
        Ball load [N] whose Hertz ellipse the unit loads are spread over.

    Returns
    -------
    (Raceway, Raceway)
        Outboard row (z = +8.81 mm, angle +36 deg), inboard row (z = -8.81 mm,
        angle -36 deg).
    """
    return instrumented_hbu3().raceways(patch_load)


def default_gauges(raceways=None) -> np.ndarray:
    """Paper layout: 4 azimuths (0, 90, 180, 270 deg) x one ring per row.

    Parameters
    ----------
    raceways
        Rows; gauges sit on the outer surface axially over each groove centre.
        Default :func:`hbu3_raceways`.

    Returns
    -------
    ndarray, shape (4 n_rows, 2)
        (azimuth [rad], z [m]); row-major: row 0 at the four azimuths, then row 1.
    """
    if raceways is None:
        raceways = hbu3_raceways()
    psi = np.arange(4) * 90.0 * _DEG
    return np.array([(p, rw.z_groove) for rw in raceways for p in psi])


# --------------------------------------------------------------------------
# The instrumented bearing
# --------------------------------------------------------------------------

#: The built-in HBU3's ring (the proportions :func:`derive_ring_geometry` scales).
_HBU3_RING = RingGeometry()
#: Its raceway reference: groove-bottom radius R_o0 + r_o [m] and the axial half-spacing of the outer
#: groove centres [m], from Table 1 (:func:`~flexbearing.model.hbu3`).
_HBU3_ROWS = hbu3().rows
_HBU3_BORE = _HBU3_ROWS[0].outer_groove_center_radius + _HBU3_ROWS[0].outer_groove_radius
_HBU3_ZMAX = max(r.outer_groove_center_z for r in _HBU3_ROWS)
#: Azimuths of the default gauges [deg] (the paper's experiment, §5.2).
DEFAULT_GAUGE_AZIMUTHS_DEG = (0.0, 90.0, 180.0, 270.0)
#: Gauge factor of the default gauges [-].
DEFAULT_GAUGE_FACTOR = 2.0
#: Ball load whose Hertz ellipse the FE study's unit loads are spread over [N].
DEFAULT_PATCH_LOAD = 1000.0


def _signed_load_angle(row) -> float:
    """The row's free contact angle in the :class:`Raceway` sign convention: positive when the load of the
    ball on the outer ring points toward -z (the outboard row of a back-to-back unit)."""
    return -row.free_contact_angle


def derive_ring_geometry(bearing: Bearing, source: str = "bearing") -> RingGeometry:
    """A flanged hub-bearing outer ring around ``bearing``'s two rows, in the built-in HBU3's proportions.

    The bore is the groove bottom of the rows (max R_o0 + r_o, as the FE study's bore, module
    :mod:`._fe`); every radial size, the ring's overhang beyond the outer groove centres, the flange and the
    washer patches scale with s = bore / bore_HBU3, the bolt stiffnesses with s E_outer / E_HBU3 (a spring
    of similar shape), the flange sits at the rows' axial centre shifted as the HBU3's. For the HBU3 itself
    s = 1 and this is its ring.
    """
    rows = bearing.rows
    if len(rows) != 2:
        raise ConfigError(
            f"{source}: outer_ring: the built-in FE study's ring is derived for double-row bearings only "
            f"(got {len(rows)} row(s)); give the [outer_ring] table (the ring to mesh) and the [gauges] "
            f"table (docs/bearing-config.md)")
    zo = [r.outer_groove_center_z for r in rows]
    if abs(zo[0] - zo[1]) < 0.5 * min(r.ball_diameter for r in rows):
        raise ConfigError(
            f"{source}: rows: the outer groove centres are {abs(zo[0] - zo[1]):.4g} m apart axially, not a "
            f"double-row unit the ring can be derived for; give [outer_ring] and [gauges]")
    bore = max(r.outer_groove_center_radius + r.outer_groove_radius for r in rows)
    s = bore / _HBU3_BORE
    if abs(s - 1.0) < 1e-12:
        s = 1.0
    g0 = _HBU3_RING
    zc = 0.5 * (zo[0] + zo[1])
    e = bearing.outer_material.E / g0.youngs_modulus
    return RingGeometry(
        bore_radius=bore, outer_radius=g0.outer_radius * s,
        z_min=g0.z_min * s + (min(zo) + _HBU3_ZMAX * s), z_max=g0.z_max * s + (max(zo) - _HBU3_ZMAX * s),
        flange=True, flange_z=zc + g0.flange_z * s, flange_thickness=g0.flange_thickness * s,
        flange_disc_radius=g0.flange_disc_radius * s, lug_radius=g0.lug_radius * s,
        lug_half_angle=g0.lug_half_angle, bolt_azimuths=g0.bolt_azimuths, bolt_radius=g0.bolt_radius * s,
        washer_radius=g0.washer_radius * s, bolt_k_radial=g0.bolt_k_radial * s * e,
        bolt_k_tangential=g0.bolt_k_tangential * s * e, bolt_k_axial=g0.bolt_k_axial * s * e,
        bolt_faces=g0.bolt_faces, youngs_modulus=bearing.outer_material.E,
        poisson_ratio=bearing.outer_material.nu)


def derive_gauges(bearing: Bearing, azimuths_deg=DEFAULT_GAUGE_AZIMUTHS_DEG, rows=None, z=None,
                  gauge_factor: float = DEFAULT_GAUGE_FACTOR) -> GaugeLayout:
    """Circumferential gauges at ``azimuths_deg`` on the outer surface over each of ``rows`` (row names,
    default all), axially at ``z`` (one per row [m], default over the row's outer groove centre); names
    ``"<row>@<azimuth>"``, row-major (the paper's 4 x 2 layout by default)."""
    names_all = [r.name for r in bearing.rows]
    rows = names_all if rows is None else list(rows)
    az, zz, ri, names = [], [], [], []
    for j, name in enumerate(rows):
        k = names_all.index(name)
        zk = bearing.rows[k].outer_groove_center_z if z is None else float(z[j])
        for a in azimuths_deg:
            az.append(math.radians(a))
            zz.append(zk)
            ri.append(k)
            names.append(f"{name}@{a:g}")
    n = len(az)
    return GaugeLayout(np.array(az), np.array(zz), np.array(ri, dtype=np.int64),
                       np.full(n, float(gauge_factor)), tuple(names))


@dataclass(frozen=True, eq=False)
class InstrumentedBearing:
    """A bearing with the outer ring its FE study meshes and the strain gauges on that ring.

    Everything downstream of the description (FE studies, ring model, strain tables, reference and truth
    models) is derived from it and keyed by :attr:`content_hash`. Build with :func:`instrument`,
    :func:`instrumented_from_dict` (the TOML form) or :func:`instrumented_hbu3`.
    """

    #: The bearing (rows, materials, mounting; paper §2.2, Table 1).
    bearing: Bearing
    #: The outer ring of the FE study (§4.1.1) [m, Pa, N/m].
    ring: RingGeometry
    #: The strain gauges on the ring's outer surface (azimuth [rad], z [m], row, gauge factor, names).
    gauges: GaugeLayout
    #: Signed contact angle of the FE study's unit loads per row [rad] (:class:`Raceway` convention);
    #: default the rows' free contact angles.
    load_angles: tuple[float, ...]
    #: Ball load whose Hertz ellipse the unit loads are spread over [N].
    patch_load: float = DEFAULT_PATCH_LOAD
    #: Axial position of the reference profile u_ref (§4.1.1: between the rows) [m].
    profile_z: float = 0.0
    #: Path of external FE results (docs/fe-results-format.md) that replace the built-in FE study for the
    #: estimators' ring and strain models ("" = the built-in study); read by ``flexbearing.replay``.
    fe_results: str = ""

    def __post_init__(self):
        n_rows = len(self.bearing.rows)
        if len(self.load_angles) != n_rows:
            raise ConfigError(f"{self.bearing.name}: outer_ring.load_angles_deg: one angle per row "
                              f"({n_rows}), got {len(self.load_angles)}")
        g = self.gauges
        if g.n == 0:
            raise ConfigError(f"{self.bearing.name}: gauges: at least one gauge is required")
        if np.any(g.row < 0) or np.any(g.row >= n_rows):
            raise ConfigError(f"{self.bearing.name}: gauges: a gauge's row index is outside 0..{n_rows - 1}")
        if np.any(g.z < self.ring.z_min) or np.any(g.z > self.ring.z_max):
            raise ConfigError(f"{self.bearing.name}: gauges.z: gauges must sit on the ring, within "
                              f"[{self.ring.z_min:.6g}, {self.ring.z_max:.6g}] m")
        if len(set(g.names)) != g.n:
            raise ConfigError(f"{self.bearing.name}: gauges: gauge names must be unique")

    @property
    def name(self) -> str:
        """The bearing's name."""
        return self.bearing.name

    def raceways(self, patch_load: float | None = None) -> tuple[Raceway, ...]:
        """The outer raceways the FE study loads: each row's outer groove (R_o0, r_o, Z_o0) and the unit load
        along :attr:`load_angles`, spread over the Hertz ellipse of ``patch_load`` (default
        :attr:`patch_load`) on that groove (:func:`hertz_patch`)."""
        q = self.patch_load if patch_load is None else patch_load
        m = self.bearing.outer_material
        out = []
        for r, ang in zip(self.bearing.rows, self.load_angles):
            a, b = hertz_patch(q, r.ball_diameter, r.outer_groove_radius, r.pitch_diameter, abs(ang), m.E, m.nu)
            out.append(Raceway(r.name, r.outer_groove_center_z, r.outer_groove_center_radius,
                               r.outer_groove_radius, ang, a, b))
        return tuple(out)

    def gauge_points(self) -> np.ndarray:
        """(n_gauges, 2) (azimuth [rad], z [m]) of the gauges, the FE study's gauge input."""
        return np.column_stack([self.gauges.azimuth, self.gauges.z]).astype(float)

    @property
    def content_hash(self) -> str:
        """16 hex digits over what determines the derived models: the bearing (:func:`bearing_hash`), the
        ring, the gauges, the load angles, the patch load and the profile position, numbers to 12
        significant digits; not the name."""
        return content_hash({**instrumented_to_dict(self), "name": None, "bearing_hash": bearing_hash(self.bearing)})


def instrument(bearing: Bearing, ring: RingGeometry | None = None, gauges: GaugeLayout | None = None,
               load_angles=None, patch_load: float = DEFAULT_PATCH_LOAD, profile_z: float | None = None,
               source: str = "bearing") -> InstrumentedBearing:
    """``bearing`` with its outer ring and gauges; what is not given is derived from the rows
    (:func:`derive_ring_geometry`, :func:`derive_gauges`, the rows' free contact angles, the reference
    profile midway between the outer groove centres)."""
    ring = derive_ring_geometry(bearing, source) if ring is None else ring
    gauges = derive_gauges(bearing) if gauges is None else gauges
    if load_angles is None:
        load_angles = tuple(_signed_load_angle(r) for r in bearing.rows)
    if profile_z is None:
        zo = [r.outer_groove_center_z for r in bearing.rows]
        profile_z = 0.5 * (min(zo) + max(zo))
    return InstrumentedBearing(bearing, ring, gauges, tuple(float(a) for a in load_angles), float(patch_load),
                               float(profile_z))


def instrumented_hbu3() -> InstrumentedBearing:
    """The built-in HBU3 (:func:`~flexbearing.model.hbu3`, Table 1) with its ring and the paper's 8 gauges;
    the FE study's unit loads along Table 1's nominal contact angle of 36 deg."""
    b = hbu3()
    return instrument(b, load_angles=tuple(math.copysign(36.0 * _DEG, _signed_load_angle(r)) for r in b.rows))


# --------------------------------------------------------------------------
# TOML form: the bearing's keys plus [outer_ring] and [gauges]
# --------------------------------------------------------------------------

_ANGLE_FIELDS = {"lug_half_angle": "lug_half_angle_deg", "bolt_azimuths": "bolt_azimuths_deg"}
_RING_KEYS = ({f.name for f in fields(RingGeometry)} - set(_ANGLE_FIELDS)) | set(_ANGLE_FIELDS.values()) | {
    "load_angles_deg", "patch_load", "profile_z"}
_GAUGE_KEYS = {"azimuths_deg", "rows", "z", "gauge_factor"}
_FE_KEYS = {"results"}


def _number(v, where):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{where}: must be a finite number (got {v!r})")
    return float(v)


def _numbers(v, where):
    if not isinstance(v, list) or not v:
        raise ConfigError(f"{where}: must be a non-empty list of numbers (got {v!r})")
    return [_number(a, f"{where}[{i}]") for i, a in enumerate(v)]


def _table(d, name: str, allowed: set, source: str) -> str:
    """Check the optional table ``name`` (a mapping of ``allowed`` keys); its error prefix."""
    where = f"{source}: {name}"
    if not isinstance(d, Mapping):
        raise ConfigError(f"{where}: expected a table")
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")
    return where


def instrumented_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> InstrumentedBearing:
    """The instrumented bearing of a bearing TOML's dictionary (docs/bearing-config.md): the bearing
    (:func:`~flexbearing.model.bearing_from_dict`), ``[outer_ring]`` and ``[gauges]`` (each optional, each
    key optional: what is missing is derived from the rows). Errors name ``source`` and the key."""
    bearing = bearing_from_dict(data, source)
    ring_d = data.get("outer_ring")
    gauges_d = data.get("gauges")
    if len(bearing.rows) != 2 and (ring_d is None or gauges_d is None):
        missing = " and ".join(t for t, d in (("[outer_ring]", ring_d), ("[gauges]", gauges_d)) if d is None)
        raise ConfigError(f"{source}: {missing}: a bearing with {len(bearing.rows)} row(s) needs the "
                          f"[outer_ring] and [gauges] tables (the ring and gauge defaults are derived for "
                          f"double-row hub bearings only; docs/bearing-config.md)")
    load_angles, patch_load, profile_z, ring = None, DEFAULT_PATCH_LOAD, None, None
    if ring_d is not None:
        where = _table(ring_d, "outer_ring", _RING_KEYS, source)
        base = derive_ring_geometry(bearing, source) if len(bearing.rows) == 2 else None
        kw: dict[str, Any] = {}
        for k, v in ring_d.items():
            w = f"{where}.{k}"
            if k == "flange":
                if not isinstance(v, bool):
                    raise ConfigError(f"{w}: must be true or false (got {v!r})")
                kw[k] = v
            elif k == "bolt_faces":
                kw[k] = v
            elif k == "lug_half_angle_deg":
                kw["lug_half_angle"] = math.radians(_number(v, w))
            elif k == "bolt_azimuths_deg":
                kw["bolt_azimuths"] = tuple(math.radians(a) for a in _numbers(v, w))
            elif k == "load_angles_deg":
                load_angles = tuple(math.radians(a) for a in _numbers(v, w))
            elif k == "patch_load":
                patch_load = _number(v, w)
                if patch_load <= 0:
                    raise ConfigError(f"{w}: must be > 0 N (got {patch_load})")
            elif k == "profile_z":
                profile_z = _number(v, w)
            else:
                kw[k] = _number(v, w)
        try:
            ring = replace(base, **kw) if base is not None else RingGeometry(**kw)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{where}: {e}") from None
    gauges = None
    if gauges_d is not None:
        where = _table(gauges_d, "gauges", _GAUGE_KEYS, source)
        names = [r.name for r in bearing.rows]
        rows = gauges_d.get("rows", names)
        if not isinstance(rows, list) or not rows or not all(isinstance(r, str) for r in rows):
            raise ConfigError(f"{where}.rows: must be a non-empty list of row names (got {rows!r})")
        for r in rows:
            if r not in names:
                raise ConfigError(f"{where}.rows: unknown row {r!r}; the rows are {names}")
        az = _numbers(gauges_d.get("azimuths_deg", list(DEFAULT_GAUGE_AZIMUTHS_DEG)), f"{where}.azimuths_deg")
        z = None
        if "z" in gauges_d:
            z = _numbers(gauges_d["z"], f"{where}.z")
            if len(z) != len(rows):
                raise ConfigError(f"{where}.z: one axial place per gauged row ({len(rows)}), got {len(z)}")
        k = _number(gauges_d.get("gauge_factor", DEFAULT_GAUGE_FACTOR), f"{where}.gauge_factor")
        if k <= 0:
            raise ConfigError(f"{where}.gauge_factor: must be > 0 (got {k})")
        gauges = derive_gauges(bearing, az, rows, z, k)
    if load_angles is not None and len(load_angles) != len(bearing.rows):
        raise ConfigError(f"{source}: outer_ring.load_angles_deg: one angle per row ({len(bearing.rows)}), "
                          f"got {len(load_angles)}")
    fe_results = ""
    fe_d = data.get("fe")
    if fe_d is not None:
        where = _table(fe_d, "fe", _FE_KEYS, source)
        fe_results = fe_d.get("results", "")
        if not isinstance(fe_results, str) or not fe_results:
            raise ConfigError(f"{where}.results: must be the path of an FE results file (.npz)")
    ib = instrument(bearing, ring, gauges, load_angles, patch_load, profile_z, source)
    return replace(ib, fe_results=fe_results) if fe_results else ib


def instrumented_to_dict(ib: InstrumentedBearing) -> dict[str, Any]:
    """The record of ``ib`` that files keep (JSON): :func:`~flexbearing.model.bearing_to_dict`, the
    ``outer_ring`` table in full (the TOML keys) and the gauges one entry per gauge (``azimuth_deg``, ``z``,
    ``row``, ``gauge_factor``, ``names`` lists), which describes any layout, also one built in code."""
    d = bearing_to_dict(ib.bearing)
    ring = {}
    for k, v in asdict(ib.ring).items():
        if k in _ANGLE_FIELDS:
            ring[_ANGLE_FIELDS[k]] = ([math.degrees(a) for a in v] if isinstance(v, tuple) else math.degrees(v))
        else:
            ring[k] = v
    ring["load_angles_deg"] = [math.degrees(a) for a in ib.load_angles]
    ring["patch_load"] = ib.patch_load
    ring["profile_z"] = ib.profile_z
    g = ib.gauges
    d["outer_ring"] = ring
    if ib.fe_results:
        d["fe"] = {"results": ib.fe_results}
    d["gauges"] = {"azimuth_deg": [math.degrees(a) for a in g.azimuth], "z": [float(v) for v in g.z],
                   "row": [int(r) for r in g.row], "gauge_factor": [float(k) for k in g.gauge_factor],
                   "names": list(g.names)}
    return d
