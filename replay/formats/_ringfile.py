"""Files of the ring model: FE results (ours or external) and fitted ring models.

FE results file (``.npz``, docs/fe-results-format.md): the arrays of an outer-ring FE study — azimuth
grids, u_ref per row, optionally the full raceway compliance and the gauge strain influence — so that a
user with COMSOL, Abaqus or ANSYS results can bring their own. Ring model file: ``NAME.npz`` with the
Fourier coefficients and ``NAME.json`` beside it with the metadata (bearing, FE settings and their hash,
M, K, provenance, fit report); the JSON records the SHA-256 of the arrays so a mismatched pair is caught.
Both are written to a temporary name and renamed when complete.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from flexbearing.model import FitError, RaceCompliance, RingModel, fit_report, fit_ring_model

from ._atomic import AtomicFile

FE_FORMAT = "flexbearing-fe-results"
RING_FORMAT = "flexbearing-ring-model"
VERSION = 1
#: Shape orders M and Fourier order K of the ring models fitted from the built-in FE study (the shipped
#: replay/data/hbu3_ring.*, and every other bearing's; docs/fe-study.md), uniform shape on.
RING_M, RING_K = 10, 24


class RingFileError(ValueError):
    """A malformed FE-results or ring-model file; the message names the file and the field."""


@dataclass(frozen=True, eq=False)
class FEResults:
    """The contents of an FE results file (SI units; shapes as in docs/fe-results-format.md)."""

    #: Row names, in the bearing's row order.
    rows: tuple[str, ...]
    #: (N_L,) uniform load azimuths of the u_ref study [rad].
    load_azimuth: np.ndarray
    #: (N_P,) uniform reference-profile azimuths [rad].
    profile_azimuth: np.ndarray
    #: (n_rows, N_L, N_P) radial reference-profile displacement per unit load on each row [m/N].
    u_ref: np.ndarray
    #: (n_rows,) signed angle of each row's unit load from the radial direction [rad] (nominal α0).
    load_angle: np.ndarray
    #: (N_R,) uniform raceway azimuths of the full compliance [rad], or None.
    race_azimuth: np.ndarray | None = None
    #: (n_rows, N_R, 2, n_rows, N_R, 2) raceway Green's function [m/N] (see RaceCompliance), or None.
    u_race: np.ndarray | None = None
    #: (N_S,) load azimuths of the strain influence functions [rad], or None.
    strain_azimuth: np.ndarray | None = None
    #: (n_rows, N_S, n_gauges) gauge hoop strain per unit load along each row's load angle [1/N], or None.
    strain: np.ndarray | None = None
    #: (n_gauges, 2) gauge azimuth [rad] and axial position [m], or None.
    gauges: np.ndarray | None = None
    #: (n_rows, N_S, 2, n_gauges) gauge hoop strain per unit radial (index 0) and unit axial (1) load on each
    #: row [1/N], or None: what the estimators' strain model needs (balls load the ring along their actual
    #: contact angles). Needs ``strain``.
    strain_rz: np.ndarray | None = None
    #: (n_rows, N_S, 2, n_gauges) derivative of ``strain_rz`` with respect to the gauges' axial position
    #: [1/(N m)], or None: what the calibration of the gauge places and the gauge-position states need.
    #: Needs ``strain_rz``.
    strain_dz: np.ndarray | None = None
    #: Provenance and settings; JSON-serialisable.
    meta: dict[str, Any] = field(default_factory=dict)

    def race_compliance(self) -> RaceCompliance:
        """The full raceway compliance for the reference model."""
        if self.u_race is None:
            raise RingFileError("FE results hold no u_race (full raceway compliance)")
        return RaceCompliance(self.race_azimuth, self.u_race, dict(self.meta))

    def fit(self, M: int, K: int, bearing_meta: dict | None = None, m0: bool = True) -> RingModel:
        """Fit the paper's ring model (eq. 18) from u_ref: M shape orders, Fourier order K, with the
        uniform shape unless ``m0`` is false (docs/fe-study.md explains why it is on by default)."""
        meta = {
            "format": RING_FORMAT, "version": VERSION, "M": M, "K": K, "rows": list(self.rows),
            "fe": self.meta, "fe_sha256": self.sha256(), "bearing": bearing_meta or {},
            "fit_report": fit_report(self.load_azimuth, self.profile_azimuth, self.u_ref, self.rows,
                                     np.cos(self.load_angle), m0=m0),
        }
        return fit_ring_model(self.load_azimuth, self.profile_azimuth, self.u_ref, M, K, self.rows,
                              np.cos(self.load_angle), meta, m0=m0)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"rows": np.array(self.rows), "load_azimuth": self.load_azimuth,
               "profile_azimuth": self.profile_azimuth, "u_ref": self.u_ref, "load_angle": self.load_angle}
        for k in ("race_azimuth", "u_race", "strain_azimuth", "strain", "gauges", "strain_rz", "strain_dz"):
            v = getattr(self, k)
            if v is not None:
                out[k] = v
        return out

    def sha256(self) -> str:
        """Hash of the arrays (not the metadata)."""
        return _hash_arrays(self.arrays())


def _hash_arrays(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_fe_results(path, fe: FEResults) -> None:
    """Write ``fe`` as an FE results ``.npz`` (atomically)."""
    arrays = fe.arrays()
    arrays["format"] = np.array(FE_FORMAT)
    arrays["version"] = np.array(VERSION)
    arrays["meta_json"] = np.array(json.dumps(fe.meta, sort_keys=True))

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with AtomicFile(path, "wb") as f:
        np.savez_compressed(f.file, **arrays)


def _uniform(name: str, x: np.ndarray, where: str) -> None:
    if x.ndim != 1 or x.size < 4:
        raise RingFileError(f"{where}: {name}: expected a 1-D azimuth grid of at least 4 points, got shape {x.shape}")
    step = 2 * np.pi / x.size
    if not np.allclose(np.diff(x), step, rtol=1e-6, atol=1e-9):
        raise RingFileError(
            f"{where}: {name}: must be a uniform grid over the full circle ({x.size} points "
            f"{np.degrees(step):.4g} deg apart, in radians); got steps "
            f"{np.degrees(np.diff(x).min()):.4g} to {np.degrees(np.diff(x).max()):.4g} deg")


def load_fe_results(path) -> FEResults:
    """Read and validate an FE results ``.npz``; errors name the file and the field."""
    where = str(path)
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise RingFileError(f"{where}: no such file") from None
    except (ValueError, OSError) as e:
        raise RingFileError(f"{where}: not an .npz file: {e}") from None
    with z:
        keys = set(z.files)
        if "format" in keys and str(z["format"]) != FE_FORMAT:
            raise RingFileError(f"{where}: format: expected {FE_FORMAT!r}, got {str(z['format'])!r}")
        missing = [k for k in ("rows", "load_azimuth", "profile_azimuth", "u_ref", "load_angle") if k not in keys]
        if missing:
            raise RingFileError(f"{where}: missing field(s) {', '.join(missing)} (docs/fe-results-format.md)")
        rows = tuple(str(r) for r in np.atleast_1d(z["rows"]))
        nr = len(rows)
        L = np.asarray(z["load_azimuth"], float)
        P = np.asarray(z["profile_azimuth"], float)
        _uniform("load_azimuth", L, where)
        _uniform("profile_azimuth", P, where)
        u = np.asarray(z["u_ref"], float)
        if u.shape != (nr, L.size, P.size):
            raise RingFileError(
                f"{where}: u_ref: expected shape (n_rows={nr}, N_L={L.size}, N_P={P.size}), got {u.shape}"
                + (" (a row missing?)" if u.ndim == 3 and u.shape[0] != nr else ""))
        ang = np.asarray(z["load_angle"], float)
        if ang.shape != (nr,):
            raise RingFileError(f"{where}: load_angle: expected one angle per row ({nr}), got shape {ang.shape}")
        for k, a in (("u_ref", u), ("load_angle", ang)):
            if not np.all(np.isfinite(a)):
                raise RingFileError(f"{where}: {k}: contains NaN or infinite values")
        opt = {}
        if ("race_azimuth" in keys) != ("u_race" in keys):
            raise RingFileError(f"{where}: race_azimuth and u_race come together")
        if "u_race" in keys:
            R = np.asarray(z["race_azimuth"], float)
            _uniform("race_azimuth", R, where)
            G = np.asarray(z["u_race"], float)
            if G.shape != (nr, R.size, 2, nr, R.size, 2):
                raise RingFileError(
                    f"{where}: u_race: expected shape ({nr}, {R.size}, 2, {nr}, {R.size}, 2), got {G.shape}")
            opt.update(race_azimuth=R, u_race=G)
        if any(k in keys for k in ("strain", "strain_azimuth", "gauges")):
            for k in ("strain", "strain_azimuth", "gauges"):
                if k not in keys:
                    raise RingFileError(f"{where}: {k}: missing (strain, strain_azimuth and gauges come together)")
            S = np.asarray(z["strain_azimuth"], float)
            _uniform("strain_azimuth", S, where)
            g = np.asarray(z["gauges"], float)
            if g.ndim != 2 or g.shape[1] != 2:
                raise RingFileError(f"{where}: gauges: expected shape (n_gauges, 2), got {g.shape}")
            st = np.asarray(z["strain"], float)
            if st.shape != (nr, S.size, g.shape[0]):
                raise RingFileError(
                    f"{where}: strain: expected shape ({nr}, {S.size}, {g.shape[0]}), got {st.shape}")
            opt.update(strain_azimuth=S, strain=st, gauges=g)
            for k in ("strain_rz", "strain_dz"):
                if k not in keys:
                    continue
                if k == "strain_dz" and "strain_rz" not in keys:
                    raise RingFileError(f"{where}: strain_dz: needs strain_rz")
                a = np.asarray(z[k], float)
                if a.shape != (nr, S.size, 2, g.shape[0]):
                    raise RingFileError(f"{where}: {k}: expected shape ({nr}, {S.size}, 2, {g.shape[0]}) (rows, "
                                        f"load azimuths, radial/axial load, gauges), got {a.shape}")
                if not np.all(np.isfinite(a)):
                    raise RingFileError(f"{where}: {k}: contains NaN or infinite values")
                opt[k] = a
        elif "strain_rz" in keys or "strain_dz" in keys:
            raise RingFileError(f"{where}: strain_rz/strain_dz need strain, strain_azimuth and gauges")
        meta = json.loads(str(z["meta_json"])) if "meta_json" in keys else {}
    return FEResults(rows, L, P, u, ang, meta=meta, **opt)


def save_ring_model(path, ring: RingModel) -> tuple[Path, Path]:
    """Write ``NAME.npz`` (coefficients) and ``NAME.json`` (metadata) atomically; returns both paths."""
    path = Path(path)
    npz = path.with_suffix(".npz")
    js = path.with_suffix(".json")
    arrays = {"coef": ring.coef, "rows": np.array(ring.rows), "M": np.array(ring.M), "K": np.array(ring.K),
              "channels": np.array(ring.channels, dtype=np.int64).reshape(-1, 2), "m0": np.array(ring.m0),
              "drive": ring.drive}
    meta = dict(ring.meta, format=RING_FORMAT, version=VERSION, M=ring.M, K=ring.K, rows=list(ring.rows),
                m0=ring.m0, arrays_sha256=_hash_arrays(arrays))

    path.parent.mkdir(parents=True, exist_ok=True)
    with AtomicFile(npz, "wb") as f:
        np.savez(f.file, **arrays)
    with AtomicFile(js, "w") as f:
        f.write(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return npz, js


def load_ring_model(path) -> RingModel:
    """Read a ring model (``.npz`` with its ``.json``); errors name the file and the field."""
    path = Path(path)
    npz, js = path.with_suffix(".npz"), path.with_suffix(".json")
    for p in (npz, js):
        if not p.is_file():
            raise RingFileError(f"{p}: no such file (a ring model is NAME.npz plus NAME.json)")
    try:
        meta = json.loads(js.read_text())
    except json.JSONDecodeError as e:
        raise RingFileError(f"{js}: not valid JSON: {e}") from None
    if meta.get("format") != RING_FORMAT:
        raise RingFileError(f"{js}: format: expected {RING_FORMAT!r}, got {meta.get('format')!r}")
    try:
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("coef", "rows", "M", "K", "channels", "m0", "drive")}
    except KeyError as e:
        raise RingFileError(f"{npz}: missing field {e}") from None
    except (ValueError, OSError) as e:
        raise RingFileError(f"{npz}: not an .npz file: {e}") from None
    if _hash_arrays(arrays) != meta.get("arrays_sha256"):
        raise RingFileError(f"{js}: arrays_sha256 does not match {npz.name}: the pair was mixed up or edited")
    try:
        return RingModel(int(arrays["M"]), int(arrays["K"]), arrays["coef"],
                         tuple(str(r) for r in arrays["rows"]),
                         tuple(tuple(int(v) for v in ch) for ch in arrays["channels"]),
                         bool(arrays["m0"]), arrays["drive"], meta)
    except FitError as e:
        raise RingFileError(f"{npz}: {e}") from None


def default_ring_path() -> Path:
    """The shipped HBU3 ring model (package data)."""
    return Path(str(resources.files("flexbearing.replay") / "data" / "hbu3_ring.npz"))


def default_ring_model() -> RingModel:
    """The shipped HBU3 ring model, fitted from the built-in FE study (docs/fe-study.md)."""
    return load_ring_model(default_ring_path())
