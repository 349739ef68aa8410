"""A frozen settings dataclass read from and written to a TOML table (unknown keys rejected)."""

from __future__ import annotations

from dataclasses import fields, replace


class TomlTable:
    """Mixin for frozen dataclasses of settings: :meth:`from_dict` (TOML arrays become tuples, unknown keys
    are errors naming the key and ``where``), :meth:`to_dict` (tuples back to lists) and :meth:`replace`.
    ``_TABLE`` names the TOML table in messages."""

    _TABLE = "[settings]"

    @classmethod
    def from_dict(cls, d: dict, where: str | None = None):
        """From a TOML table; unknown keys are rejected with their name."""
        where = cls._TABLE if where is None else where
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"{where}: unknown key(s) {bad}; known: {sorted(known)}")
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
        try:
            return cls(**kw)
        except TypeError as e:
            raise ValueError(f"{where}: {e}") from None

    def to_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}

    def replace(self, **kw):
        return replace(self, **kw)
