"""Bearing physics over arrays (no file I/O, no CLI, no Rerun).

Rigid model (paper §2): :func:`ball_set` flattens a :class:`Bearing` into per-ball constants,
:func:`ball_state` evaluates eqs. (1)–(12) for batched displacements, :func:`solve_rigid` inverts them.
"""

from ._bearing import (
    BallSet,
    Bearing,
    ConfigError,
    Material,
    Row,
    ball_set,
    bearing_from_dict,
    bearing_to_dict,
    hbu3,
    row_from_catalogue,
)
from ._hertz import Contact, contact, series
from ._inverse import (
    EquilibriumError,
    Solution,
    default_free,
    raise_unconverged,
    reference_radius,
    solve,
)
from ._rigid import (
    DISPLACEMENT_NAMES,
    LOAD_NAMES,
    BallState,
    Capacity,
    ball_state,
    capacity,
    kinematics,
)


def solve_rigid(balls: BallSet, loads, cage_angle=0.0, check: bool = True, **kwargs) -> Solution:
    """Displacement δ_D of the rigid model (eqs. 1–12) that carries ``loads`` (..., 5) [N, N m].

    Keyword arguments go to :func:`flexbearing.model._inverse.solve` (``free``, ``x0``, ``rtol``, ...);
    ``free`` defaults to :func:`default_free`. With ``check`` (default) a problem that does not converge
    raises :class:`EquilibriumError`; otherwise inspect ``Solution.converged``.
    """
    kwargs.setdefault("free", default_free(balls, loads))

    def evaluate(d):
        st, K = ball_state(balls, d, cage_angle, stiffness=True)
        return st.loads, K

    sol = solve(evaluate, loads, radius=reference_radius(balls), **kwargs)
    if check:
        raise_unconverged(sol, loads)
    return sol


__all__ = [
    "BallSet", "BallState", "Bearing", "Capacity", "ConfigError", "Contact", "DISPLACEMENT_NAMES",
    "EquilibriumError", "LOAD_NAMES", "Material", "Row", "Solution", "ball_set", "ball_state",
    "bearing_from_dict", "bearing_to_dict", "capacity", "contact", "default_free", "hbu3",
    "kinematics", "reference_radius", "row_from_catalogue", "series", "solve", "solve_rigid",
]
