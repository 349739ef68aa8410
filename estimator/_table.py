"""A frozen settings dataclass read from and written to a TOML table (unknown keys rejected).

Why the value checks: a config value of the wrong type (``harmonics = "3"``) used to pass ``from_dict``
and end in a traceback deep inside the filter, and a negative σ was taken as given. :meth:`TomlTable.from_dict`
now checks every value against the field's annotated type (strictly: a string, a bool or a list where a
number is expected is refused, never coerced) and against the plain physical bounds of :data:`BOUNDS`,
each error one line naming the table (``where``: the file and table), the key, the value and what was
expected. The Python constructors keep their own checks (``__post_init__``) and are not made stricter.
"""

from __future__ import annotations

import json
import math
import numbers
import types
import typing
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

import numpy as np

from flexbearing.model import ConfigError

__all__ = ["TomlTable", "Bound", "BOUNDS", "show_value"]


def show_value(v: Any, limit: int = 80) -> str:
    """``v`` as it would read in TOML (strings quoted, ``true``/``false``, arrays), on one line, cut to
    about ``limit`` characters: error messages quote the value the user wrote."""
    if isinstance(v, str):
        s = json.dumps(v, ensure_ascii=False)
    elif isinstance(v, (bool, np.bool_)):
        s = "true" if v else "false"
    elif isinstance(v, numbers.Integral):
        s = str(int(v))
    elif isinstance(v, numbers.Real):
        s = repr(float(v))
    elif isinstance(v, Mapping):
        s = "{" + ", ".join(f"{k} = {show_value(x, limit)}" for k, x in v.items()) + "}"
    elif isinstance(v, (list, tuple)) or hasattr(v, "tolist"):
        v = v.tolist() if hasattr(v, "tolist") else v
        s = show_value(v, limit) if not isinstance(v, (list, tuple)) else \
            "[" + ", ".join(show_value(x, limit) for x in v) + "]"
    elif v is None:
        s = "None"
    else:
        s = f"<{type(v).__name__}>"
    s = " ".join(s.split())  # one line whatever the value holds
    return s if len(s) <= limit else s[:limit - 3] + "..."


def is_number(v: Any) -> bool:
    """A real number that is not a bool (TOML integers count; strings, bools and arrays do not)."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def is_integer(v: Any) -> bool:
    """An integer that is not a bool."""
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


@dataclass(frozen=True)
class Bound:
    """A closed or open interval for a number, or for every element of an array of ``n`` numbers."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    #: Array length (None: a scalar, or an array of any length).
    n: int | None = None
    #: Why, for the message (e.g. "a 1σ").
    why: str = ""

    def ok(self, x: float) -> bool:
        if self.lo is not None and not (x > self.lo if self.lo_open else x >= self.lo):
            return False
        return self.hi is None or (x < self.hi if self.hi_open else x <= self.hi)

    def text(self) -> str:
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            return f"in {'(' if self.lo_open else '['}{lo:g}, {hi:g}{')' if self.hi_open else ']'}"
        if lo is not None:
            return f"{'>' if self.lo_open else '>='} {lo:g}"
        return f"{'<' if self.hi_open else '<='} {hi:g}"


def _ge(lo, why="", n=None):
    return Bound(lo, n=n, why=why)


def _gt(lo, why="", n=None):
    return Bound(lo, lo_open=True, n=n, why=why)


_SIGMA, _DENSITY, _COUNT = "a 1σ", "a noise density", "a count"

#: Physical or obvious bounds of the settings tables, by class name (a class may instead carry its own
#: ``_BOUNDS`` mapping). Only what is plainly wrong is refused: a negative σ, density or tolerance, a
#: probability or fraction outside [0, 1], a window or iteration count < 1; tuning values without such a
#: bound (β, κ, speed) are only checked to be finite numbers.
BOUNDS: dict[str, dict[str, Bound]] = {
    "BearingUKFConfig": {
        "shapes": _ge(0, "a number of ring shapes"), "harmonics": _ge(0, "a number of harmonics"),
        "alpha": _gt(0), "q_loads": _ge(0, _DENSITY, 5), "q_cage": _ge(0, _DENSITY),
        "q_ratio": _ge(0, _DENSITY), "q_bias": _ge(0, _DENSITY), "q_gain": _ge(0, _DENSITY),
        "q_position": _ge(0, _DENSITY), "sigma0_loads": _ge(0, _SIGMA, 5), "sigma0_ratio": _ge(0, _SIGMA),
        "sigma0_bias": _ge(0, _SIGMA), "sigma0_gain": _ge(0, _SIGMA), "sigma0_position": _ge(0, _SIGMA),
        "noise_rms": _ge(0, "an rms"), "model_error_rms": _ge(0, "an rms"),
        "gate_probability": Bound(0, 1, True, True, why="a probability"),
        "maneuver_fraction": Bound(0, 1, why="a fraction"), "reject_run_max": _ge(1, _COUNT),
        "maneuver_boost": _gt(0, "a multiplier"), "ambiguity_nis": _ge(0), "ambiguity_window": _ge(4),
        "ambiguity_ratio": Bound(0, 1, lo_open=True, why="a fraction"), "ambiguity_holdoff": _ge(0, _COUNT),
        "ambiguity_backoff": _ge(1, "a factor"), "tol": _ge(0, "a tolerance"), "max_iter": _ge(1, _COUNT),
        "chord_max": _ge(0, _COUNT), "n_phase": _ge(1, _COUNT), "acquire_s": _gt(0, "a duration"),
        "refine_s": _ge(0, "a duration"), "reacquire_gated": _ge(1, _COUNT),
        "reacquire_gap_s": _gt(0, "a duration"), "burn_in_revolutions": _ge(0),
        "eig_floor": Bound(0, 1, hi_open=True, why="relative to the largest eigenvalue"),
    },
    "BearingMHEConfig": {
        "window": _ge(2, "samples"), "stride": _ge(1, "samples"), "huber": _ge(0, "0: quadratic"),
        "huber_process": _ge(0, "0: quadratic"), "q_loads": _gt(0, _DENSITY, 5), "noise_rms": _ge(0, _SIGMA),
        "model_error_rms": _ge(0, _SIGMA), "load_limit": _gt(0, "a load bound", 5), "max_iter": _ge(1, _COUNT),
        "tol": _ge(0, "a tolerance"), "inverse_tol": _gt(0, "a tolerance"), "lost_nis": _ge(0),
        "lost_segments": _ge(1, _COUNT), "relin_threshold": _ge(0, "a load change", 5),
    },
}


def _kind(tp) -> tuple[str, bool]:
    """(``"bool"``, ``"int"``, ``"float"``, ``"str"``, ``"tuple"`` or ``""`` for anything else, None allowed)."""
    args = typing.get_args(tp)
    optional = False
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        optional = type(None) in args
        rest = [a for a in args if a is not type(None)]
        if len(rest) != 1:
            return "", optional
        tp = rest[0]
    base = typing.get_origin(tp) or tp
    for name, t in (("bool", bool), ("int", int), ("float", float), ("str", str), ("tuple", tuple)):
        if base is t:
            return name, optional
    return "", optional


_EXPECT = {"bool": "true or false", "int": "an integer", "float": "a number", "str": "a string",
           "tuple": "an array of numbers"}


def check_value(where: str, key: str, kind: str, v: Any, bound: Bound | None) -> Any:
    """``v`` checked against the field kind and ``bound``; returns it as the dataclass takes it (arrays as
    tuples). Raises :class:`ConfigError` (one line: ``where``, the key, the value, what was expected)."""
    def fail(what, got=None):
        raise ConfigError(f"{where} {key}: expected {what}, got {show_value(v) if got is None else got}")

    if kind == "bool":
        if not isinstance(v, (bool, np.bool_)):
            fail("true or false")
        return v
    if kind == "str":
        if not isinstance(v, str):
            fail("a string")
        return v
    if kind == "tuple":
        a = v.tolist() if isinstance(v, np.ndarray) else v
        if not isinstance(a, (list, tuple)):
            fail(f"an array of {bound.n} numbers" if bound and bound.n else "an array of numbers")
        v = list(a)
        if bound and bound.n is not None and len(v) != bound.n:
            fail(f"an array of {bound.n} numbers", f"{len(v)} values: {show_value(v)}")
        for i, x in enumerate(v):
            check_value(where, f"{key}[{i}]", "float", x, bound)
        return tuple(v)
    if kind in ("int", "float"):
        if not (is_integer(v) if kind == "int" else is_number(v)):
            fail(_EXPECT[kind])
        if not math.isfinite(v):
            fail("a finite number")
        if bound is not None and not bound.ok(v):
            fail(f"a value {bound.text()}" + (f" ({bound.why})" if bound.why else ""))
        return v
    return v


class TomlTable:
    """Mixin for frozen dataclasses of settings: :meth:`from_dict` (TOML arrays become tuples, unknown keys
    are errors naming the key and ``where``; values checked for type and :data:`BOUNDS`), :meth:`to_dict`
    (tuples back to lists) and :meth:`replace`. ``_TABLE`` names the TOML table in messages."""

    _TABLE = "[settings]"

    @classmethod
    def bounds(cls) -> dict[str, Bound]:
        """The value bounds :meth:`from_dict` checks: the class's own ``_BOUNDS`` or :data:`BOUNDS`."""
        own = getattr(cls, "_BOUNDS", None)
        return dict(own) if own is not None else BOUNDS.get(cls.__name__, {})

    @classmethod
    def from_dict(cls, d: dict, where: str | None = None):
        """From a TOML table; unknown keys are rejected with their name, a value of the wrong type or out of
        its bound with the key, the value and what was expected (:class:`ConfigError`, one line)."""
        where = cls._TABLE if where is None else where
        if not isinstance(d, Mapping):
            raise ConfigError(f"{where}: expected a table of settings, got {show_value(d)}")
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise ConfigError(f"{where}: unknown key(s) {bad}; known: {sorted(known)}")
        try:
            hints = typing.get_type_hints(cls)
        except Exception:  # an annotation that does not resolve: check no types rather than fail
            hints = {}
        bounds = cls.bounds()
        kw = {}
        for k, v in d.items():
            kind, optional = _kind(hints.get(k, Any))
            if v is None and optional:
                kw[k] = v
                continue
            v = check_value(where, k, kind, v, bounds.get(k))
            kw[k] = tuple(v) if isinstance(v, list) else v
        try:
            return cls(**kw)
        except TypeError as e:
            raise ConfigError(f"{where}: {e}") from None
        except ValueError as e:  # the class's own checks: name the table too
            msg = " ".join(str(e).split())
            if msg.startswith(where):
                raise ConfigError(msg) from None
            if msg.startswith(cls._TABLE):
                raise ConfigError(f"{where}{msg[len(cls._TABLE):]}") from None
            raise ConfigError(f"{where}: {msg}") from None

    def to_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}

    def replace(self, **kw):
        return replace(self, **kw)
