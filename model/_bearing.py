"""Bearing description: rows, materials, mounting (paper §2.2, Table 1, Fig. 1–2).

Coordinates (paper §2.1): Cartesian x (vertical radial), y (horizontal radial), z (bearing axis);
cylindrical (r, ψ, z) with ψ measured from x. The origin is the inner-ring reference point, here the
bearing centre between the rows; it is also the reference point of the moments Mx, My.

A row is described in the paper's groove-centre parameterisation (Table 1): the inner and outer groove
curvature radii r_i, r_o, the radii R_i0, R_o0 of the loci of the groove curvature centres, and their axial
positions Z_i0, Z_o0 (signed, in bearing coordinates). The catalogue parameterisation (pitch diameter,
conformities, free contact angle, diametral clearance) converts to it with :func:`row_from_catalogue`.

Axial interference (preload) of a double-row unit is applied, as in the physics notes, by shifting each
row's inner groove-centre locus axially by ``axial_interference / n_rows`` in the direction that increases
the overlap of that row (for the back-to-back HBU3: both inner groove centres move toward the bearing
centre, i.e. the two inner-ring halves are clamped together). A negative interference is axial clearance.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np

from . import _hertz


class ConfigError(ValueError):
    """A bearing description is invalid; the message names the source and the key."""


class _RowError(ConfigError):
    """A row value out of range: ``key`` and ``detail`` apart, so that the caller can prefix its own place
    (``B.toml: rows[0]`` for a file, ``row 'outboard'`` for the Python API)."""

    def __init__(self, key: str, detail: str, where: str = ""):
        super().__init__(f"{where}.{key}: {detail}" if where else f"{key}: {detail}")
        self.key, self.detail = key, detail


def _is_real(v) -> bool:
    """A real number that is not a bool (``True`` is an int in Python; a bool where a number is expected is a
    mistake, not 1)."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


def _finite(key: str, v) -> float:
    """``v`` as a float if it is a finite real number, else a :class:`_RowError` (no coercion of strings)."""
    if not _is_real(v) or not math.isfinite(v):
        raise _RowError(key, f"must be a finite number (got {v!r})")
    return float(v)


def _check_material(m: "Material") -> None:
    """E > 0 and 0 < ν < 0.5: ν = 0.5 is incompressible (Hertz's 1 − ν² terms stay finite, but no bearing
    steel or ceramic is near it) and ν ≤ 0 is not a bearing material."""
    E = _finite("E", m.E)
    nu = _finite("nu", m.nu)
    if not E > 0:
        raise _RowError("E", f"Young's modulus must be > 0 Pa (got {m.E!r})")
    if not 0.0 < nu < 0.5:
        raise _RowError("nu", f"Poisson's ratio must satisfy 0 < nu < 0.5 (got {m.nu!r})")


def max_balls(pitch_diameter: float, ball_diameter: float) -> int:
    """The most balls of diameter D that fit on the pitch circle d_m: the largest Z with the chord between
    neighbouring ball centres d_m sin(π/Z) > D (strict: touching balls are a full-complement limit the cage
    cannot hold). 0 when not even three fit."""
    if not (pitch_diameter > ball_diameter > 0):
        return 0
    z = int(math.floor(math.pi / math.asin(ball_diameter / pitch_diameter)))
    while z >= 3 and not pitch_diameter * math.sin(math.pi / z) > ball_diameter:
        z -= 1
    return z if z >= 3 else 0


def _check_fit(n_balls: int, ball_diameter: float, pitch_diameter: float) -> None:
    """The balls must fit on the pitch circle: Z·D < π·d_m, strictly with the chord d_m sin(π/Z) > D."""
    if not pitch_diameter > ball_diameter:
        raise _RowError("pitch_diameter", f"pitch diameter {pitch_diameter!r} m must exceed the ball diameter "
                        f"{ball_diameter!r} m")
    if not pitch_diameter * math.sin(math.pi / n_balls) > ball_diameter:
        raise _RowError("n_balls", f"{n_balls} balls of D = {ball_diameter:.6g} m do not fit on the pitch circle "
                        f"d_m = {pitch_diameter:.6g} m: must satisfy d_m·sin(π/Z) > D (Z·D < π·d_m); "
                        f"at most {max_balls(pitch_diameter, ball_diameter)} fit")


def _check_row(r: "Row") -> None:
    """Plausibility of one row in the groove-centre form (raises :class:`_RowError`).

    Types first (a string or bool is refused, not coerced), then the bounds: D > 0, r_i, r_o > D/2
    (conformity > 0.5, eq. 3 needs A > 0), R_i0, R_o0 > 0, groove edges in (0°, 90°], a free contact angle
    |α0| < 90° (eq. 5: R_i0 > R_o0, the inner groove centre outside the outer one along the contact line),
    a groove-centre distance below 2A (an overlap larger than A is no mounted bearing), and balls that fit.
    """
    if not isinstance(r.name, str) or not r.name:
        raise _RowError("name", f"must be a non-empty string (got {r.name!r})")
    if not (_is_int(r.n_balls) and r.n_balls >= 3):
        raise _RowError("n_balls", f"must be an integer >= 3 (got {r.n_balls!r})")
    for key in ("ball_diameter", "inner_groove_radius", "outer_groove_radius", "inner_groove_center_radius",
                "outer_groove_center_radius", "inner_groove_center_z", "outer_groove_center_z", "ball_phase",
                "inner_groove_edge", "outer_groove_edge"):
        _finite(key, getattr(r, key))
    D = r.ball_diameter
    for key in ("ball_diameter", "inner_groove_center_radius", "outer_groove_center_radius"):
        v = getattr(r, key)
        if not v > 0:
            raise _RowError(key, f"must be a positive length in metres (got {v!r})")
    for key in ("inner_groove_radius", "outer_groove_radius"):
        v = getattr(r, key)
        if v <= D / 2:
            raise _RowError(key, f"groove radius {v!r} m is not larger than the ball radius {D / 2!r} m "
                            f"(conformity must be > 0.5)")
    for key in ("inner_groove_edge", "outer_groove_edge"):
        v = getattr(r, key)
        if not 0 < v <= math.pi / 2:
            raise _RowError(key, f"must be in (0, 90] degrees (got {math.degrees(v)!r} deg)")
    dr = r.inner_groove_center_radius - r.outer_groove_center_radius
    dz = r.inner_groove_center_z - r.outer_groove_center_z
    if not dr > 0:
        raise _RowError("inner_groove_center_radius", (
            f"R_i0 = {r.inner_groove_center_radius!r} m with R_o0 = {r.outer_groove_center_radius!r} m gives the "
            f"free contact angle atan2(Z_i0 - Z_o0, R_i0 - R_o0) = {math.degrees(math.atan2(dz, dr)):.6g}°: "
            f"must satisfy |angle| < 90° (R_i0 > R_o0)"))
    gap = math.hypot(dr, dz)
    if not gap < 2 * r.A:
        raise _RowError("outer_groove_center_radius", (
            f"groove centres {gap:.6g} m apart, an overlap of {gap - r.A:.6g} m beyond first contact at "
            f"A = r_i + r_o - D = {r.A:.6g} m: must be < 2A (check the groove-centre keys)"))
    _check_fit(r.n_balls, D, r.pitch_diameter)


def _check_catalogue(n_balls, D, dm, fi, fo, alpha_deg, pd, angle_key="contact_angle_deg") -> None:
    """Plausibility of the catalogue values of a row (raises :class:`_RowError` with the catalogue keys).

    |α0| < 90° (signed), f_i, f_o > 0.5, D, d_m > 0, balls that fit, and a diametral clearance with
    |P_d| < D and |P_d| < 2A, A = (f_i + f_o − 1) D: at P_d = 2A the free contact angle of a deep-groove row
    under axial load, cos α_f = 1 − P_d / (2A), reaches 90°; P_d = −2A (interference) puts the groove centres
    2A apart. P_d < 0 is a radial interference (Table 1's HBU3 is P_d = −4.02 µm in this form).
    """
    if not (_is_int(n_balls) and n_balls >= 3):
        raise _RowError("n_balls", f"must be an integer >= 3 (got {n_balls!r})")
    for key, v in (("ball_diameter", D), ("pitch_diameter", dm), ("inner_conformity", fi),
                   ("outer_conformity", fo), (angle_key, alpha_deg), ("diametral_clearance", pd)):
        _finite(key, v)
    for key, v in (("ball_diameter", D), ("pitch_diameter", dm)):
        if not v > 0:
            raise _RowError(key, f"must be a positive length in metres (got {v!r})")
    for key, v in (("inner_conformity", fi), ("outer_conformity", fo)):
        if not v > 0.5:
            raise _RowError(key, f"conformity r/D must be > 0.5 (got {v!r})")
    if not abs(alpha_deg) < 90.0:
        raise _RowError(angle_key, f"must satisfy |angle| < 90° (got {alpha_deg!r}°)")
    A = (fi + fo - 1.0) * D
    bound = min(2 * A, D)
    if not abs(pd) < bound:
        raise _RowError("diametral_clearance", (
            f"must satisfy |P_d| < min(2(f_i + f_o - 1)·D, D) = {bound:.6g} m (got {pd!r} m; "
            f"< 0 is a radial interference)"))
    _check_fit(n_balls, D, dm)


@dataclass(frozen=True)
class Material:
    """Linear elastic material of one bearing body."""

    #: Young's modulus E [Pa].
    E: float = 206e9
    #: Poisson's ratio ν [-].
    nu: float = 0.3

    def __post_init__(self):
        try:
            _check_material(self)
        except _RowError as e:
            raise _RowError(e.key, e.detail, "material") from None


@dataclass(frozen=True)
class Row:
    """One row of balls in the groove-centre parameterisation of the paper's Table 1 (SI units)."""

    #: Row name, e.g. ``"outboard"``.
    name: str
    #: Number of balls Z [-].
    n_balls: int
    #: Ball diameter D [m].
    ball_diameter: float
    #: Inner raceway groove curvature radius r_i [m] (eq. 3).
    inner_groove_radius: float
    #: Outer raceway groove curvature radius r_o [m] (eq. 3).
    outer_groove_radius: float
    #: Radius R_i0 of the locus of the inner groove curvature centres [m] (eq. 7).
    inner_groove_center_radius: float
    #: Radius R_o0 of the locus of the outer groove curvature centres [m] (eq. 9).
    outer_groove_center_radius: float
    #: Axial position Z_i0 of the inner groove curvature centres, bearing coordinates [m] (eq. 8).
    inner_groove_center_z: float
    #: Axial position Z_o0 of the outer groove curvature centres, bearing coordinates [m].
    outer_groove_center_z: float
    #: Azimuth of ball 0 at zero cage angle [rad]; ball n sits at phase + 2πn/Z + cage angle.
    ball_phase: float = 0.0
    #: Angle of the inner groove edge (shoulder) from the radial direction, on the loaded side [rad];
    #: a contact ellipse reaching past it is truncated. Default 80°: shoulder height r(1 − cos 80°) ≈ 0.83 r
    #: (≈ 0.43 D for the HBU3), an assumption: Table 1 does not give it.
    inner_groove_edge: float = math.radians(80.0)
    #: Angle of the outer groove edge (shoulder) from the radial direction, on the loaded side [rad].
    outer_groove_edge: float = math.radians(80.0)

    def __post_init__(self):
        # The Python API is protected as the TOML form is: an impossible row cannot be built.
        try:
            _check_row(self)
        except _RowError as e:
            raise _RowError(e.key, e.detail, f"row {self.name!r}") from None

    @property
    def A(self) -> float:
        """Groove-centre distance at first contact A = r_i + r_o − D [m] (eq. 3)."""
        return self.inner_groove_radius + self.outer_groove_radius - self.ball_diameter

    @property
    def free_contact_angle(self) -> float:
        """Contact angle of the unloaded, unshifted geometry, signed as in eq. (5) [rad]."""
        return math.atan2(
            self.inner_groove_center_z - self.outer_groove_center_z,
            self.inner_groove_center_radius - self.outer_groove_center_radius,
        )

    @property
    def pitch_diameter(self) -> float:
        """Pitch diameter d_m [m]: twice the radius of the ball-centre locus of the unloaded geometry."""
        alpha = self.free_contact_angle
        return 2.0 * (self.inner_groove_center_radius - (self.inner_groove_radius - self.ball_diameter / 2) * math.cos(alpha))

    @property
    def inner_conformity(self) -> float:
        """f_i = r_i / D [-]."""
        return self.inner_groove_radius / self.ball_diameter

    @property
    def outer_conformity(self) -> float:
        """f_o = r_o / D [-]."""
        return self.outer_groove_radius / self.ball_diameter


@dataclass(frozen=True)
class Bearing:
    """A ball bearing with one or more rows, its materials and its mounting."""

    #: Name, e.g. ``"HBU3"``.
    name: str
    #: The rows of balls.
    rows: tuple[Row, ...]
    #: Inner ring material.
    inner_material: Material = field(default_factory=Material)
    #: Outer ring material.
    outer_material: Material = field(default_factory=Material)
    #: Ball material.
    ball_material: Material = field(default_factory=Material)
    #: Total axial interference of the mounted unit [m] (> 0 preload, < 0 axial clearance), split
    #: equally over the rows as an axial shift of each inner groove-centre locus toward more overlap.
    axial_interference: float = 0.0
    #: Hertz solution used for K_n: ``"exact"`` (elliptic integrals) or ``"hamrock-brewe"``.
    hertz: str = "exact"
    #: Static limit of the maximum Hertz contact pressure [Pa] (ISO 76: 4.2 GPa for ball bearings).
    static_pressure_limit: float = 4.2e9

    def __post_init__(self):
        validate(self)

    @property
    def n_balls(self) -> int:
        """Total number of balls over all rows."""
        return sum(r.n_balls for r in self.rows)

    def replace(self, **changes) -> "Bearing":
        """A copy with fields changed (``dataclasses.replace``)."""
        return replace(self, **changes)


def preload_shift(bearing: Bearing, row: Row) -> float:
    """Signed axial shift of the row's inner groove centres due to the axial interference [m]."""
    if bearing.axial_interference == 0.0:
        return 0.0
    dz = row.inner_groove_center_z - row.outer_groove_center_z
    sign = math.copysign(1.0, dz) if dz != 0.0 else 0.0
    return sign * bearing.axial_interference / len(bearing.rows)


def row_from_catalogue(
    name: str,
    n_balls: int,
    ball_diameter: float,
    pitch_diameter: float,
    inner_conformity: float,
    outer_conformity: float,
    contact_angle: float = 0.0,
    diametral_clearance: float = 0.0,
    z: float = 0.0,
    ball_phase: float = 0.0,
    **edges: float,
) -> Row:
    """Row from catalogue data: d_m, f_i, f_o, free contact angle α0 (signed), diametral clearance P_d.

    The ball centre sits at radius d_m/2 and axial position ``z``; the contact normal of the unloaded
    row is n = (cos α0, sin α0) in (r, z). The groove centres lie on that line (physics notes: order
    inner contact point, outer-groove centre, ball centre, inner-groove centre, outer contact point)::

        P_i = ball + (r_i − D/2) n,   P_o = ball + (D/2 − r_o) n   ⇒   |P_i − P_o| = A

    and the diametral clearance reduces the groove-centre distance to ``A − P_d/2`` by moving the outer
    groove centre outward along n (P_d < 0 is a radial interference). Impossible values (|α0| ≥ 90°,
    f ≤ 0.5, |P_d| ≥ min(2A, D), balls that do not fit, …) are a :class:`ConfigError` (``_check_catalogue``).
    """
    try:
        _finite("contact_angle", contact_angle)
        _check_catalogue(n_balls, ball_diameter, pitch_diameter, inner_conformity, outer_conformity,
                         math.degrees(contact_angle), diametral_clearance, "contact_angle")
        _finite("z", z)
    except _RowError as e:
        raise _RowError(e.key, e.detail, f"row {name!r}") from None
    D = ball_diameter
    r_i, r_o = inner_conformity * D, outer_conformity * D
    ca, sa = math.cos(contact_angle), math.sin(contact_angle)
    rb = pitch_diameter / 2.0
    Ri, Zi = rb + (r_i - D / 2) * ca, z + (r_i - D / 2) * sa
    Ro, Zo = rb + (D / 2 - r_o) * ca, z + (D / 2 - r_o) * sa
    Ro += diametral_clearance / 2.0 * ca
    Zo += diametral_clearance / 2.0 * sa
    return Row(name, n_balls, D, r_i, r_o, Ri, Ro, Zi, Zo, ball_phase, **edges)


def hbu3() -> Bearing:
    """The HBU3 wheel-bearing unit of the paper's Table 1 (built-in default).

    2 × 15 balls of 12.70 mm, r_i = 6.59 mm, r_o = 6.73 mm, R_i0 = 33.19 mm, R_o0 = 32.69 mm,
    Z_i0 = ±8.44 mm, Z_o0 = ±8.81 mm (outboard row at +z, inboard at −z; back-to-back), steel
    E = 206 GPa, ν = 0.3, and 30 µm axial interference applied as 15 µm per row (module docstring):
    operating contact angle 37.6° and 404 N per ball of preload at zero load.
    """
    common = dict(
        n_balls=15, ball_diameter=12.70e-3, inner_groove_radius=6.59e-3,
        outer_groove_radius=6.73e-3, inner_groove_center_radius=33.19e-3,
        outer_groove_center_radius=32.69e-3,
    )
    rows = (
        Row("outboard", inner_groove_center_z=8.44e-3, outer_groove_center_z=8.81e-3, **common),
        Row("inboard", inner_groove_center_z=-8.44e-3, outer_groove_center_z=-8.81e-3, **common),
    )
    return Bearing("HBU3", rows, axial_interference=30e-6)


# --------------------------------------------------------------------------------------------------
# Validation and the dictionary (TOML) form
# --------------------------------------------------------------------------------------------------

def validate(b: Bearing, source: str = "bearing") -> None:
    """Raise :class:`ConfigError` naming the offending key if ``b`` is not a usable bearing.

    Rows and materials check themselves on construction (``Row.__post_init__``, ``Material.__post_init__``);
    they are checked again here so that the message names their place (``rows[i]``, ``materials.…``).
    """
    if not isinstance(b.name, str):
        raise ConfigError(f"{source}: name: must be a string (got {b.name!r})")
    if not isinstance(b.rows, tuple) or not b.rows:
        raise ConfigError(f"{source}: rows: at least one row is required (a tuple of Row)")
    for key, mat in (("materials.inner_ring", b.inner_material),
                     ("materials.outer_ring", b.outer_material), ("materials.ball", b.ball_material)):
        if not isinstance(mat, Material):
            raise ConfigError(f"{source}: {key}: must be a Material (got {mat!r})")
        try:
            _check_material(mat)
        except _RowError as e:
            raise ConfigError(f"{source}: {key}.{e.key}: {e.detail}") from None
    if b.hertz not in ("exact", "hamrock-brewe"):
        raise ConfigError(f"{source}: hertz: must be 'exact' or 'hamrock-brewe' (got {b.hertz!r})")
    if not (_is_real(b.static_pressure_limit) and math.isfinite(b.static_pressure_limit)
            and b.static_pressure_limit > 0):
        raise ConfigError(f"{source}: static_pressure_limit: must be a finite number > 0 Pa "
                          f"(got {b.static_pressure_limit!r})")
    for i, r in enumerate(b.rows):
        if not isinstance(r, Row):
            raise ConfigError(f"{source}: rows[{i}]: must be a Row (got {type(r).__name__})")
        try:
            _check_row(r)
        except _RowError as e:
            raise ConfigError(f"{source}: rows[{i}].{e.key}: {e.detail}") from None
    names = [r.name for r in b.rows]
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: rows: row names must be unique (got {names})")
    ai = b.axial_interference
    if not (_is_real(ai) and math.isfinite(ai)):
        raise ConfigError(f"{source}: axial_interference: must be a finite number (got {ai!r})")
    # The shift per row moves the inner groove centres along the axis; one as large as the groove-centre
    # distance A turns the row inside out (or, as clearance, lifts it off by more than its whole groove).
    shift = abs(ai) / len(b.rows)
    for i, r in enumerate(b.rows):
        if not shift < r.A:
            raise ConfigError(
                f"{source}: axial_interference: {ai!r} m ({shift:.6g} m per row) must be smaller in magnitude "
                f"than n_rows·A = {len(b.rows) * r.A:.6g} m (rows[{i}]: A = r_i + r_o - D = {r.A:.6g} m)")
    if len(b.rows) == 1 and ai != 0.0:
        r = b.rows[0]
        if r.inner_groove_center_z == r.outer_groove_center_z:
            raise ConfigError(f"{source}: axial_interference: a single deep-groove row has no axial preload direction")


_UNITS_DOC = "lengths in metres, angles in degrees (keys ending in _deg), moduli in pascals"

#: ``outer_ring``, ``gauges`` and ``fe`` belong to the instrumented bearing (:mod:`._instrumented`); the bearing
#: itself ignores them.
_TOP_KEYS = {"name", "axial_interference", "hertz", "static_pressure_limit", "materials", "rows", "outer_ring",
             "gauges", "fe"}
_MATERIAL_KEYS = {"inner_ring", "outer_ring", "ball"}
_GROOVE_KEYS = {
    "name", "n_balls", "ball_diameter", "inner_groove_radius", "outer_groove_radius",
    "inner_groove_center_radius", "outer_groove_center_radius", "inner_groove_center_z",
    "outer_groove_center_z", "ball_phase_deg", "inner_groove_edge_deg", "outer_groove_edge_deg",
}
_CATALOGUE_KEYS = {
    "name", "n_balls", "ball_diameter", "pitch_diameter", "inner_conformity", "outer_conformity",
    "contact_angle_deg", "diametral_clearance", "z", "ball_phase_deg", "inner_groove_edge_deg",
    "outer_groove_edge_deg",
}


def _num(d: Mapping[str, Any], key: str, where: str, default=None, top: bool = False):
    """``d[key]`` as a float: a finite int or float only (a string, bool or list is refused, not coerced).
    ``where`` is the table's place (``B.toml: rows[0]``), or with ``top`` the file (``B.toml``)."""
    at = f"{where}: {key}" if top else f"{where}.{key}"
    if key not in d:
        if default is None:
            raise ConfigError(f"{at}: missing (units: {_UNITS_DOC})")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{at}: must be a finite number (got {v!r})")
    return float(v)


def _check_keys(d: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")


def bearing_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Bearing:
    """Build and validate a :class:`Bearing` from its dictionary (TOML) form; see docs/bearing-config.md.

    ``source`` (usually the file name) starts every error message, followed by the key path.
    Each row is given either in the groove-centre form of Table 1 or in the catalogue form
    (``pitch_diameter``, ``inner_conformity``, ``outer_conformity``, ``contact_angle_deg``,
    ``diametral_clearance``, ``z``); mixing the two is an error.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: expected a table at the top level")
    _check_keys(data, _TOP_KEYS, source)
    mats = data.get("materials", {})
    if not isinstance(mats, Mapping):
        raise ConfigError(f"{source}: materials: expected a table")
    _check_keys(mats, _MATERIAL_KEYS, f"{source}: materials")
    materials = {}
    for key in _MATERIAL_KEYS:
        m = mats.get(key, {})
        where = f"{source}: materials.{key}"
        if not isinstance(m, Mapping):
            raise ConfigError(f"{where}: expected a table with E and nu")
        _check_keys(m, {"E", "nu"}, where)
        try:
            materials[key] = Material(_num(m, "E", where, 206e9), _num(m, "nu", where, 0.3))
        except _RowError as e:
            raise ConfigError(f"{where}.{e.key}: {e.detail}") from None
    rows_in = data.get("rows")
    if not isinstance(rows_in, list) or not rows_in:
        raise ConfigError(f"{source}: rows: at least one [[rows]] table is required")
    rows = []
    for i, r in enumerate(rows_in):
        where = f"{source}: rows[{i}]"
        if not isinstance(r, Mapping):
            raise ConfigError(f"{where}: expected a table")
        name = r.get("name", f"row{i}")
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{where}.name: must be a non-empty string (got {name!r})")
        nb = r.get("n_balls")
        if not _is_int(nb):
            raise ConfigError(f"{where}.n_balls: must be an integer (got {nb!r})")
        edges = {}
        for k in ("inner_groove_edge", "outer_groove_edge"):
            if k + "_deg" in r:
                edges[k] = math.radians(_num(r, k + "_deg", where))
        phase = math.radians(_num(r, "ball_phase_deg", where, 0.0))
        catalogue = "pitch_diameter" in r or "inner_conformity" in r or "outer_conformity" in r
        try:
            if catalogue:
                _check_keys(r, _CATALOGUE_KEYS, where + " (catalogue form)")
                D, dm, fi, fo = (_num(r, k, where) for k in (
                    "ball_diameter", "pitch_diameter", "inner_conformity", "outer_conformity"))
                alpha_deg = _num(r, "contact_angle_deg", where, 0.0)
                pd = _num(r, "diametral_clearance", where, 0.0)
                _check_catalogue(nb, D, dm, fi, fo, alpha_deg, pd)
                row = row_from_catalogue(name, nb, D, dm, fi, fo, math.radians(alpha_deg), pd,
                                         _num(r, "z", where, 0.0), phase, **edges)
            else:
                _check_keys(r, _GROOVE_KEYS, where)
                vals = {k: _num(r, k, where) for k in (
                    "ball_diameter", "inner_groove_radius", "outer_groove_radius",
                    "inner_groove_center_radius", "outer_groove_center_radius",
                    "inner_groove_center_z", "outer_groove_center_z")}
                row = Row(name, nb, ball_phase=phase, **vals, **edges)
        except _RowError as e:
            key = e.key + ("_deg" if e.key in ("ball_phase", "inner_groove_edge", "outer_groove_edge") else "")
            derived = catalogue and key not in _CATALOGUE_KEYS
            raise ConfigError(f"{where}.{key}: {e.detail}"
                              + (" (derived from the catalogue values)" if derived else "")) from None
        rows.append(row)
    hertz = data.get("hertz", "exact")
    if not isinstance(hertz, str):
        raise ConfigError(f"{source}: hertz: must be 'exact' or 'hamrock-brewe' (got {hertz!r})")
    name = data.get("name", "bearing")
    if not isinstance(name, str):
        raise ConfigError(f"{source}: name: must be a string (got {name!r})")
    interference = _num(data, "axial_interference", source, 0.0, top=True)
    limit = _num(data, "static_pressure_limit", source, 4.2e9, top=True)
    try:
        b = Bearing(
            name=name, rows=tuple(rows), inner_material=materials["inner_ring"],
            outer_material=materials["outer_ring"], ball_material=materials["ball"],
            axial_interference=interference, hertz=hertz, static_pressure_limit=limit,
        )
    except ConfigError as e:  # re-label "bearing: ..." with the source
        raise ConfigError(source + str(e)[len("bearing"):]) from None
    return b


def bearing_to_dict(b: Bearing) -> dict[str, Any]:
    """The dictionary (TOML) form of ``b`` in the groove-centre parameterisation (inverse of
    :func:`bearing_from_dict` up to round-off of the degree conversion)."""
    rows = []
    for r in b.rows:
        rows.append({
            "name": r.name, "n_balls": r.n_balls, "ball_diameter": r.ball_diameter,
            "inner_groove_radius": r.inner_groove_radius, "outer_groove_radius": r.outer_groove_radius,
            "inner_groove_center_radius": r.inner_groove_center_radius,
            "outer_groove_center_radius": r.outer_groove_center_radius,
            "inner_groove_center_z": r.inner_groove_center_z,
            "outer_groove_center_z": r.outer_groove_center_z,
            "ball_phase_deg": math.degrees(r.ball_phase),
            "inner_groove_edge_deg": math.degrees(r.inner_groove_edge),
            "outer_groove_edge_deg": math.degrees(r.outer_groove_edge),
        })
    mat = lambda m: {"E": m.E, "nu": m.nu}  # noqa: E731
    return {
        "name": b.name, "axial_interference": b.axial_interference, "hertz": b.hertz,
        "static_pressure_limit": b.static_pressure_limit,
        "materials": {"inner_ring": mat(b.inner_material), "outer_ring": mat(b.outer_material),
                      "ball": mat(b.ball_material)},
        "rows": rows,
    }



def bearing_hash(b: Bearing) -> str:
    """Content hash of a bearing description (16 hex digits): everything of :func:`bearing_to_dict` but the
    name, numbers to 12 significant digits, so that a bearing built in code and the same bearing read back
    from its TOML (degree conversions) hash alike, and any change of geometry, material or limit does not.
    Logs, ring files and calibrations record it with the name, to refuse use with another bearing."""
    d = bearing_to_dict(b)
    d.pop("name")
    return content_hash(d)


def content_hash(d: Mapping[str, Any]) -> str:
    """16 hex digits of SHA-256 over the JSON of ``d`` with sorted keys and floats to 12 significant digits
    (the same description built in code and read back from TOML hashes alike)."""
    import hashlib
    import json

    def canon(v):
        if isinstance(v, dict):
            return {k: canon(v[k]) for k in sorted(v)}
        if isinstance(v, (list, tuple)):
            return [canon(a) for a in v]
        if isinstance(v, float):
            return format(v, ".12g")
        return v

    return hashlib.sha256(json.dumps(canon(d), sort_keys=True).encode()).hexdigest()[:16]


def check_recorded_bearing(name: str, content_hash: str, bearing: Bearing, what: str, remedy: str,
                           allow_other: bool = False) -> str | None:
    """The one check of a recorded bearing (a log's, a calibration's: ``name`` and ``content_hash``, "" or
    None when not recorded) against the ``bearing`` in use. A recorded name or hash that differs is a
    :class:`ValueError` naming both (``what``: the message's start, e.g. "LOG: recorded"; ``remedy``: what
    to do), or with ``allow_other`` the returned one-line warning; None when they agree."""
    h = bearing_hash(bearing)
    if (not name or name == bearing.name) and (not content_hash or content_hash == h):
        return None
    msg = (f"{what} for bearing {repr(name) if name else '(no name)'} (hash {content_hash or 'not recorded'}), "
           f"but the bearing in use is {bearing.name!r} (hash {h})")
    if not allow_other:
        raise ValueError(f"{msg}; {remedy}, or allow this explicitly (--allow-other-bearing, "
                         f"allow_other_bearing=True)")
    return msg + ": allowed (--allow-other-bearing)"

# --------------------------------------------------------------------------------------------------
# Flattened per-ball arrays used by the vectorised model
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class BallSet:
    """Per-ball constants of a bearing, flattened over rows (ball axis of length N = Σ Z_row).

    Built once by :func:`ball_set`; every array has shape ``(N,)`` and SI units.
    """

    #: The bearing these constants belong to.
    bearing: Bearing
    #: Row index of each ball [-].
    row: np.ndarray
    #: Azimuth of each ball at zero cage angle, phase + 2πn/Z [rad].
    azimuth0: np.ndarray
    #: R_i0 [m].
    R_i: np.ndarray
    #: Z_i0 including the preload shift [m].
    z_i: np.ndarray
    #: R_o0 [m].
    R_o: np.ndarray
    #: Z_o0 [m].
    z_o: np.ndarray
    #: Groove-centre distance at first contact A (eq. 3) [m].
    A: np.ndarray
    #: Load-deflection factor K_n of inner and outer contact in series (eq. 1) [N/m^1.5].
    K_n: np.ndarray
    #: Row start offsets into the ball axis, length n_rows + 1.
    offsets: tuple[int, ...]
    #: Hertz constants of the inner contact, per row.
    inner_contact: tuple[_hertz.Contact, ...]
    #: Hertz constants of the outer contact, per row.
    outer_contact: tuple[_hertz.Contact, ...]

    @property
    def n(self) -> int:
        """Number of balls N."""
        return self.row.size

    def split(self, x: np.ndarray) -> list[np.ndarray]:
        """Split an array ``(..., N)`` into per-row arrays ``(..., Z_row)``."""
        return [x[..., a:b] for a, b in zip(self.offsets[:-1], self.offsets[1:])]


def ball_set(bearing: Bearing) -> BallSet:
    """Flatten the per-ball constants of ``bearing`` (Hertz constants at the free contact angle)."""
    rows = bearing.rows
    az, rowi, Ri, zi, Ro, zo, A, Kn = ([] for _ in range(8))
    inner, outer, offsets = [], [], [0]
    for k, r in enumerate(rows):
        n = np.arange(r.n_balls)
        az.append(r.ball_phase + 2 * np.pi * n / r.n_balls)
        rowi.append(np.full(r.n_balls, k))
        shift = preload_shift(bearing, r)
        Ri.append(np.full(r.n_balls, r.inner_groove_center_radius))
        zi.append(np.full(r.n_balls, r.inner_groove_center_z + shift))
        Ro.append(np.full(r.n_balls, r.outer_groove_center_radius))
        zo.append(np.full(r.n_balls, r.outer_groove_center_z))
        A.append(np.full(r.n_balls, r.A))
        gamma = r.ball_diameter * math.cos(r.free_contact_angle) / r.pitch_diameter
        ci = _hertz.contact(r.ball_diameter, r.inner_conformity, gamma, True,
                            bearing.ball_material.E, bearing.ball_material.nu,
                            bearing.inner_material.E, bearing.inner_material.nu, bearing.hertz)
        co = _hertz.contact(r.ball_diameter, r.outer_conformity, gamma, False,
                            bearing.ball_material.E, bearing.ball_material.nu,
                            bearing.outer_material.E, bearing.outer_material.nu, bearing.hertz)
        inner.append(ci)
        outer.append(co)
        Kn.append(np.full(r.n_balls, _hertz.series(ci.K, co.K)))
        offsets.append(offsets[-1] + r.n_balls)
    cat = np.concatenate
    return BallSet(bearing, cat(rowi), cat(az), cat(Ri), cat(zi), cat(Ro), cat(zo), cat(A), cat(Kn),
                   tuple(offsets), tuple(inner), tuple(outer))
