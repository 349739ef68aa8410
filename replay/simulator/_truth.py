"""The FE studies behind the models of an instrumented bearing, cached on disk, and the simulator's truth.

Two FE studies of the bearing's outer ring (:class:`~flexbearing.model.InstrumentedBearing`: its ring, its
rows' raceways, its gauges; ``flexbearing.model._fe``, docs/fe-study.md):

* the **ring-model study** (default mesh, Table 2 grids): the ring model is fitted from it
  (:func:`ring_model`), and the estimators' reduced strain model comes from it;
* the **reference study** (finer mesh, direction-resolved loads, extra gauge rows ±1 mm axially): the
  full-compliance reference model that stands in for the paper's BEAST, and the truth of the simulator.

Results are cached as FE-results files (docs/fe-results-format.md) under ``$FLEXBEARING_CACHE`` or
``~/.cache/flexbearing``, keyed by a hash of every input (geometry, raceways, gauges, settings, code
version), so they are computed once per machine per bearing; ``flexbearing fe --reference`` precomputes
them. Fitted ring models are cached beside them; the built-in HBU3's ring model ships as package data,
found by the same key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
from pathlib import Path

import numpy as np

from flexbearing.model import (
    FESettings, FEStudy, GaugeLayout, InstrumentedBearing, RaceCompliance, RingGeometry, RingModel, StrainModel,
    bearing_to_dict, instrumented_hbu3, instrumented_to_dict, run_fe_study)

from ..formats._ringfile import (RING_K, RING_M, FEResults, RingFileError, default_ring_path, load_fe_results,
                                 load_ring_model, save_fe_results, save_ring_model)

log = logging.getLogger("flexbearing.replay.truth")

#: Bump when the FE code changes its results, so stale caches are not reused.
FE_CODE_VERSION = 6
#: Axial offset of the extra gauge rows of the reference study [m] (gauge-position deviations).
GAUGE_DZ = 1.0e-3
#: Bolt-stiffness scales of the sensitivity studies (simulator deviations ±30 %).
BOLT_SCALES = (0.7, 1.3)


def ring_study_settings() -> FESettings:
    """Settings of the ring-model study (the shipped ring model is fitted from it)."""
    return FESettings()


def reference_study_settings() -> FESettings:
    """Settings of the reference study: finer mesh (106 k vs 79 k DOFs), direction-resolved loads."""
    return FESettings(n_azimuth=90, n_radial=3, n_axial=22, direction_resolved=True)


def cache_dir() -> Path:
    """Where FE results are cached."""
    return Path(os.environ.get("FLEXBEARING_CACHE", Path.home() / ".cache" / "flexbearing"))


def _key(*objs) -> str:
    h = hashlib.sha256(f"fe-v{FE_CODE_VERSION}".encode())
    for o in objs:
        h.update(repr(o).encode())
    return h.hexdigest()[:16]


def study_to_results(study: FEStudy, rows, meta: dict) -> FEResults:
    """FE study → FE-results container (file format of docs/fe-results-format.md)."""
    ang = np.arctan2(study.race_normal[:, 1], study.race_normal[:, 0])
    return FEResults(
        rows=tuple(rows), load_azimuth=study.load_azimuth, profile_azimuth=study.profile_azimuth,
        u_ref=study.u_ref, load_angle=ang,
        race_azimuth=study.race_azimuth if study.u_race_rz is not None else None,
        u_race=study.u_race_rz, strain_azimuth=study.strain_azimuth, strain=study.strain,
        gauges=study.gauges, strain_rz=study.strain_rz,
        meta=dict(meta, n_dofs=int(study.n_dofs), n_cells=int(study.n_cells),
                  timings={k: float(v) for k, v in study.timings.items()}, strain_rz=study.strain_rz is not None),
    )


def _ib(ib) -> InstrumentedBearing:
    return instrumented_hbu3() if ib is None else ib


def _settings(ib: InstrumentedBearing, settings: FESettings) -> FESettings:
    """The study's settings with the bearing's reference-profile position."""
    return settings if settings.profile_z == ib.profile_z else dataclasses.replace(settings, profile_z=ib.profile_z)


def study_key(ib: InstrumentedBearing | None, geometry: RingGeometry, settings: FESettings, gauges=None) -> str:
    """The cache key of an FE study of ``ib``'s raceways on ``geometry`` with ``settings`` and ``gauges``."""
    ib = _ib(ib)
    gauges = ib.gauge_points() if gauges is None else np.asarray(gauges, float)
    return _key(geometry, _settings(ib, settings), ib.raceways(), np.round(gauges, 12).tolist())


def run_study(geometry: RingGeometry, settings: FESettings, gauges=None, progress=None,
              cache: bool = True, extra: dict | None = None, study: FEStudy | None = None,
              ib: InstrumentedBearing | None = None) -> tuple[FEResults, np.ndarray | None]:
    """Run (or load from the cache) an FE study of the ring ``geometry`` loaded on ``ib``'s raceways (default
    the built-in HBU3); returns (results, strain_rz).

    ``study``: the same study already run through the model API (:func:`flexbearing.model.run_fe_study` with
    these inputs, e.g. by a caller that keeps the factorised model for its own solves): stored under this
    study's key instead of being computed again. Its gauges and rows are checked against the inputs.
    """
    ib = _ib(ib)
    settings = _settings(ib, settings)
    raceways = ib.raceways()
    gauges = ib.gauge_points() if gauges is None else np.asarray(gauges, float)
    key = study_key(ib, geometry, settings, gauges)
    path = cache_dir() / f"fe-{key}.npz"
    rz_path = cache_dir() / f"fe-{key}-strain_rz.npy"
    if study is not None:
        points = np.array([rw.bore_point(geometry.bore_radius) for rw in raceways])
        if study.gauges.shape != gauges.shape or not np.allclose(study.gauges, gauges, rtol=0, atol=1e-12):
            raise ValueError("run_study: the given study's gauges are not this study's")
        if study.race_point.shape != points.shape or not np.allclose(study.race_point, points, rtol=0, atol=1e-12):
            raise ValueError("run_study: the given study's rows are not this study's")
    elif cache and path.is_file():
        log.info("FE study from cache %s", path)
        res = load_fe_results(path)
        if res.strain_rz is None and rz_path.is_file():  # cached before the results held it
            res = dataclasses.replace(res, strain_rz=np.load(rz_path))
        return res, res.strain_rz
    elif progress is not None:
        study = run_fe_study(geometry, raceways, gauges, settings, progress=progress)
    else:  # first use of this bearing's study: say so, with a bar (stderr, quiet when not a terminal)
        from .. import _progress

        log.info("FE study of %s (%s, key %s): computing, then cached in %s", ib.name, ib.content_hash, key,
                 cache_dir())
        with _progress.bar(None, f"FE study of {ib.name}") as b:
            study = run_fe_study(geometry, raceways, gauges, settings, progress=_progress.stage_callback(b))
    meta = {"tool": "flexbearing.model._fe", "fe_code_version": FE_CODE_VERSION, "key": key,
            "bearing": ib.name, "bearing_dict": bearing_to_dict(ib.bearing),
            "instrumented_hash": ib.content_hash,
            "geometry": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(geometry).items()},
            "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(settings).items()},
            **(extra or {})}
    res = study_to_results(study, [rw.name for rw in raceways], meta)
    if cache:
        save_fe_results(path, res)
    return res, study.strain_rz


_EXTERNAL: dict = {}


def external_results(ib: InstrumentedBearing) -> tuple[FEResults, str]:
    """The external FE results of ``ib`` (``[fe] results``) and their content hash, checked against the
    bearing: its rows (names, order) and, where the file has gauges, its gauges (azimuth, z)."""
    from ..formats._atomic import file_sha256

    path = ib.fe_results
    sha = file_sha256(path)
    if (path, sha) in _EXTERNAL:
        return _EXTERNAL[(path, sha)], sha
    res = load_fe_results(path)
    names = tuple(r.name for r in ib.bearing.rows)
    if res.rows != names:
        raise RingFileError(f"{path}: rows {list(res.rows)} are not the rows {list(names)} of bearing {ib.name!r}")
    if res.gauges is not None:
        g = ib.gauge_points()
        d_az = np.abs((res.gauges[:, 0] - g[:, 0] + np.pi) % (2 * np.pi) - np.pi) if res.gauges.shape == g.shape else None
        if d_az is None or d_az.max() > 1e-6 or np.abs(res.gauges[:, 1] - g[:, 1]).max() > 1e-6:
            raise RingFileError(f"{path}: gauges: the FE results' {res.gauges.shape[0]} gauges are not bearing "
                                f"{ib.name!r}'s {g.shape[0]} ({', '.join(ib.gauges.names)}) at the same azimuths "
                                f"and axial places; the layout disagrees with the FE results")
    _EXTERNAL[(path, sha)] = res
    return res, sha


def _built_in_only(ib: InstrumentedBearing, what: str) -> None:
    if ib.fe_results:
        raise ValueError(f"{ib.fe_results}: {what} needs the built-in FE study's reference (fine mesh, bolt "
                         f"sensitivities) of the bearing's ring; external FE results replace the estimators' "
                         f"ring and strain models only (remove [fe] results to use the built-in study)")


def ring_study(progress=None, cache=True, study: FEStudy | None = None,
               ib: InstrumentedBearing | None = None) -> FEResults:
    """The ring-model study of ``ib`` (default the built-in HBU3; ``study``: see :func:`run_study`); the
    bearing's external FE results (``[fe] results``) where it names them."""
    ib = _ib(ib)
    if ib.fe_results and study is None:
        return external_results(ib)[0]
    return run_study(ib.ring, ring_study_settings(), progress=progress, cache=cache, study=study, ib=ib)[0]


def ring_model(ib: InstrumentedBearing | None = None, progress=None) -> RingModel:
    """The ring model of ``ib`` (eq. 18, M = RING_M, K = RING_K, uniform shape): fitted from its ring-model
    study on first use and cached; the package's shipped ring model when it was fitted from this very study
    (the built-in HBU3's)."""
    ib = _ib(ib)
    key = ("ext-" + external_results(ib)[1][:16]) if ib.fe_results else study_key(ib, ib.ring, ring_study_settings())
    shipped = default_ring_path()
    try:
        ring = load_ring_model(shipped)
        if ring.meta.get("fe", {}).get("key") == key and ring.M == RING_M and ring.K == RING_K:
            return ring
    except RingFileError:
        pass
    path = cache_dir() / f"ring-{key}-M{RING_M}K{RING_K}.npz"
    if path.is_file():
        try:
            return load_ring_model(path)
        except RingFileError as e:
            log.warning("%s; fitting the ring model again", e)
    res = ring_study(progress=progress, ib=ib)
    ring = res.fit(RING_M, RING_K, instrumented_to_dict(ib), m0=True)
    save_ring_model(path, ring)
    return load_ring_model(path)


def estimator_strain_model(progress=None, cache=True, ib: InstrumentedBearing | None = None) -> StrainModel:
    """The estimator's strain observation model: the ring study's gauge strain per unit radial and axial
    ball load (direction-resolved, ε_g = Σ_n G_r,g(ψ_n) Q_r,n + G_z,g(ψ_n) Q_z,n) at the nominal gauge
    positions, and its derivative with respect to the gauges' axial position (central difference over
    ±GAUGE_DZ, from extra gauge rows of the same FE solve) for the gauge-position states.
    ``G`` (the strain per unit load along the row's nominal contact angle) is kept for the simpler model."""
    ib = _ib(ib)
    n = ib.gauges.n
    if ib.fe_results:
        res = external_results(ib)[0]
        for k in ("strain", "strain_rz", "strain_dz"):
            if getattr(res, k) is None:
                raise RingFileError(f"{ib.fe_results}: {k}: missing; the estimators' strain model needs the "
                                    f"direction-resolved gauge strain and its axial derivative "
                                    f"(docs/fe-results-format.md; flexbearing fe --out writes them)")
        return StrainModel(res.strain_azimuth, res.strain, ib.gauges, np.ascontiguousarray(res.strain_rz),
                           {"source": f"external FE results {ib.fe_results}"}, np.ascontiguousarray(res.strain_dz))
    gz = _reference_gauges(ib)
    res, srz = run_study(ib.ring, ring_study_settings(), gauges=gz, progress=progress, cache=cache, ib=ib)
    if srz is None:
        raise ValueError(f"{cache_dir()}: cached ring study without the direction-resolved strain; "
                         f"delete the cache to recompute it")
    layout = ib.gauges
    d_dz = (srz[..., 2 * n:] - srz[..., n:2 * n]) / (2 * GAUGE_DZ)
    return StrainModel(res.strain_azimuth, res.strain[..., :n], layout, np.ascontiguousarray(srz[..., :n]),
                       {"source": "ring study, direction-resolved, axial derivative over ±1 mm"},
                       np.ascontiguousarray(d_dz))


def _reference_gauges(ib: InstrumentedBearing) -> np.ndarray:
    g = ib.gauge_points()
    return np.concatenate([g, g + [0, -GAUGE_DZ], g + [0, GAUGE_DZ]])


def reference_study(bolt_scale: float = 1.0, progress=None, fine: bool = True,
                    ib: InstrumentedBearing | None = None):
    """Reference study of ``ib`` (default the built-in HBU3): fine mesh, direction-resolved, gauges at z and
    z ± 1 mm; ``bolt_scale`` scales the bolt stiffnesses, ``fine=False`` the default mesh."""
    ib = _ib(ib)
    _built_in_only(ib, "the reference study")
    g = ib.ring
    if bolt_scale != 1.0:
        g = dataclasses.replace(g, bolt_k_radial=g.bolt_k_radial * bolt_scale,
                                bolt_k_tangential=g.bolt_k_tangential * bolt_scale,
                                bolt_k_axial=g.bolt_k_axial * bolt_scale)
    s = reference_study_settings() if fine else dataclasses.replace(ring_study_settings(), direction_resolved=True)
    return run_study(g, s, gauges=_reference_gauges(ib), progress=progress, extra={"bolt_scale": bolt_scale},
                     ib=ib)


def default_truth_models(progress=None, ib: InstrumentedBearing | None = None):
    """The simulator's truth bundle for ``ib`` (default the built-in HBU3; see ``replay._simulate.TruthModels``).

    Bolt-stiffness deviations: the fine-mesh Green's function plus the change that the default mesh
    shows between bolt scales 0.7, 1 and 1.3 (quadratic in the scale). Gauge-position deviations:
    the influence functions shifted in azimuth, and interpolated linearly between the gauge rows at
    z − 1 mm, z and z + 1 mm axially.
    """
    from ._simulate import TruthModels

    ib = _ib(ib)
    _built_in_only(ib, "the simulator's truth")
    bearing = ib.bearing
    cached: dict = {}

    def _reference():
        # computed on first use: a twin experiment (--truth-model reduced) never needs it
        if not cached:
            res, srz = reference_study(progress=progress, ib=ib)
            cached["res"], cached["srz"], cached["base"] = res, srz, res.race_compliance()
            cached["sens"] = {s: reference_study(s, progress=progress, fine=False, ib=ib)[0].u_race
                              for s in (1.0, *BOLT_SCALES)}
        return cached

    def race(scale: float) -> RaceCompliance:
        c = _reference()
        base = c["base"]
        if scale == 1.0:
            return base
        # quadratic through (s0, lo), (1, mid), (s1, hi), applied as a correction of the fine mesh
        s0, s1 = BOLT_SCALES
        lo, mid, hi = c["sens"][s0], c["sens"][1.0], c["sens"][s1]
        x = float(scale)
        l0 = (x - 1) * (x - s1) / ((s0 - 1) * (s0 - s1))
        l1 = (x - s0) * (x - s1) / ((1 - s0) * (1 - s1))
        l2 = (x - s0) * (x - 1) / ((s1 - s0) * (s1 - 1))
        dG = l0 * lo + l1 * mid + l2 * hi - mid
        return RaceCompliance(base.azimuth, base.G + dG, dict(base.meta, bolt_scale=x))

    layout = ib.gauges
    n_g = layout.n

    def strain(scale: float, dpsi, dz) -> StrainModel:
        c = _reference()
        res, srz = c["res"], c["srz"]
        dpsi = np.broadcast_to(np.asarray(dpsi, float), (n_g,))
        dz = np.broadcast_to(np.asarray(dz, float), (n_g,))
        t = np.clip(dz / GAUGE_DZ, -1.0, 1.0)
        g0, gm, gp = srz[..., :n_g], srz[..., n_g:2 * n_g], srz[..., 2 * n_g:]  # z, z − 1 mm, z + 1 mm
        Gz = g0 + np.where(t < 0, -t * (gm - g0), t * (gp - g0))
        # the gauge at ψ_g + dψ sees a load at Ψ as the nominal gauge sees one at Ψ − dψ
        az = res.strain_azimuth
        out = np.empty_like(Gz)
        rows = np.repeat(np.arange(Gz.shape[0])[:, None], az.size, axis=1)
        for g in range(n_g):
            for d in range(2):
                one = StrainModel(az, Gz[:, :, d, g:g + 1], _one_gauge(layout, g))
                out[:, :, d, g] = one.influence(rows, az[None, :] - dpsi[g])[..., 0]
        # the bolt-stiffness scale changes the support; its effect on the gauge strain is neglected
        normals = np.stack([np.cos(res.load_angle), np.sin(res.load_angle)], -1)
        G_nom = np.einsum("rsdg,rd->rsg", out, normals)
        return StrainModel(az, G_nom, layout, out, {"bolt_scale": scale})

    reduced = estimator_strain_model(progress=progress, ib=ib)
    return TruthModels(bearing=bearing, layout=layout, race=race, strain=strain,
                       ring=ring_model(ib, progress=progress), reduced_strain=reduced,
                       gauge_radius=ib.ring.outer_radius)


def default_layout_from(gauges: np.ndarray, ib: InstrumentedBearing | None = None) -> GaugeLayout:
    """Gauge layout of an FE study's gauges (azimuth, z) on ``ib`` (default the built-in HBU3): each gauge
    in the row whose outer groove centre is axially nearest, named ``"<row>@<azimuth>"``."""
    b = _ib(ib).bearing
    zo = np.array([r.outer_groove_center_z for r in b.rows])
    row = np.argmin(np.abs(gauges[:, 1][:, None] - zo[None, :]), axis=1)
    names = tuple(f"{b.rows[r].name}@{np.degrees(a):g}" for a, r in zip(gauges[:, 0], row))
    return GaugeLayout(gauges[:, 0].copy(), gauges[:, 1].copy(), row, np.full(len(row), 2.0), names)


def _one_gauge(layout: GaugeLayout, g: int) -> GaugeLayout:
    return GaugeLayout(layout.azimuth[g:g + 1], layout.z[g:g + 1], layout.row[g:g + 1],
                       layout.gauge_factor[g:g + 1], layout.names[g:g + 1])

