"""The FE studies behind the models, cached on disk, and the truth models of the simulator.

Two FE studies of the built-in HBU3 outer ring (``flexbearing.model._fe``, docs/fe-study.md):

* the **ring-model study** (default mesh, Table 2 grids): the ring model shipped as package data is
  fitted from it, and the estimators' reduced strain model comes from it;
* the **reference study** (finer mesh, direction-resolved loads, extra gauge rows ±1 mm axially): the
  full-compliance reference model that stands in for the paper's BEAST, and the truth of the simulator.

Results are cached as FE-results files (docs/fe-results-format.md) under ``$FLEXBEARING_CACHE`` or
``~/.cache/flexbearing``, keyed by a hash of every input (geometry, raceways, gauges, settings, code
version), so they are computed once per machine; ``flexbearing fe --reference`` precomputes them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
from pathlib import Path

import numpy as np

from flexbearing.model import (
    FESettings, FEStudy, GaugeLayout, RaceCompliance, RingGeometry, StrainModel, default_gauges, hbu3,
    hbu3_raceways, run_fe_study)

from ..formats._atomic import AtomicFile
from ..formats._ringfile import FEResults, load_fe_results, save_fe_results

log = logging.getLogger("flexbearing.replay.truth")

#: Bump when the FE code changes its results, so stale caches are not reused.
FE_CODE_VERSION = 5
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
        gauges=study.gauges, meta=dict(meta, n_dofs=int(study.n_dofs), n_cells=int(study.n_cells),
                                       timings={k: float(v) for k, v in study.timings.items()},
                                       strain_rz=study.strain_rz is not None),
    )


def run_study(geometry: RingGeometry, settings: FESettings, gauges=None, progress=None,
              cache: bool = True, extra: dict | None = None, study: FEStudy | None = None
              ) -> tuple[FEResults, np.ndarray | None]:
    """Run (or load from the cache) an FE study of the HBU3 ring; returns (results, strain_rz).

    ``study``: the same study already run through the model API (:func:`flexbearing.model.run_fe_study` with
    these inputs, e.g. by a caller that keeps the factorised model for its own solves): stored under this
    study's key instead of being computed again. Its gauges and rows are checked against the inputs.
    """
    raceways = hbu3_raceways()
    gauges = default_gauges(raceways) if gauges is None else np.asarray(gauges, float)
    key = _key(geometry, settings, raceways, np.round(gauges, 12).tolist())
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
        return res, (np.load(rz_path) if rz_path.is_file() else None)
    else:
        study = run_fe_study(geometry, raceways, gauges, settings, progress=progress)
    meta = {"tool": "flexbearing.model._fe", "fe_code_version": FE_CODE_VERSION, "key": key,
            "geometry": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(geometry).items()},
            "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(settings).items()},
            **(extra or {})}
    res = study_to_results(study, [rw.name for rw in raceways], meta)
    if cache:
        save_fe_results(path, res)
        if study.strain_rz is not None:
            with AtomicFile(rz_path, "wb") as f:
                np.save(f.file, study.strain_rz)
    return res, study.strain_rz


def ring_study(progress=None, cache=True, study: FEStudy | None = None) -> FEResults:
    """The ring-model study of the built-in geometry (``study``: see :func:`run_study`)."""
    return run_study(RingGeometry(), ring_study_settings(), progress=progress, cache=cache, study=study)[0]


def estimator_strain_model(progress=None, cache=True) -> StrainModel:
    """The estimator's strain observation model: the ring study's gauge strain per unit radial and axial
    ball load (direction-resolved, ε_g = Σ_n G_r,g(ψ_n) Q_r,n + G_z,g(ψ_n) Q_z,n) at the nominal gauge
    positions, and its derivative with respect to the gauges' axial position (central difference over
    ±GAUGE_DZ, from extra gauge rows of the same FE solve) for the gauge-position states.
    ``G`` (the strain per unit load along the row's nominal contact angle) is kept for the simpler model."""
    g = default_gauges(hbu3_raceways())
    n = g.shape[0]
    gz = np.concatenate([g, g + [0, -GAUGE_DZ], g + [0, GAUGE_DZ]])
    res, srz = run_study(RingGeometry(), ring_study_settings(), gauges=gz, progress=progress, cache=cache)
    if srz is None:
        raise ValueError(f"{cache_dir()}: cached ring study without the direction-resolved strain; "
                         f"delete the cache to recompute it")
    layout = default_layout_from(res.gauges[:n])
    d_dz = (srz[..., 2 * n:] - srz[..., n:2 * n]) / (2 * GAUGE_DZ)
    return StrainModel(res.strain_azimuth, res.strain[..., :n], layout, np.ascontiguousarray(srz[..., :n]),
                       {"source": "ring study, direction-resolved, axial derivative over ±1 mm"},
                       np.ascontiguousarray(d_dz))


def _reference_gauges() -> np.ndarray:
    g = default_gauges(hbu3_raceways())
    return np.concatenate([g, g + [0, -GAUGE_DZ], g + [0, GAUGE_DZ]])


def reference_study(bolt_scale: float = 1.0, progress=None, fine: bool = True):
    """Reference study (fine mesh, direction-resolved, gauges at z and z ± 1 mm)."""
    g = RingGeometry()
    if bolt_scale != 1.0:
        g = dataclasses.replace(g, bolt_k_radial=g.bolt_k_radial * bolt_scale,
                                bolt_k_tangential=g.bolt_k_tangential * bolt_scale,
                                bolt_k_axial=g.bolt_k_axial * bolt_scale)
    s = reference_study_settings() if fine else dataclasses.replace(ring_study_settings(), direction_resolved=True)
    return run_study(g, s, gauges=_reference_gauges(), progress=progress, extra={"bolt_scale": bolt_scale})


def default_truth_models(progress=None):
    """The simulator's truth bundle for the built-in HBU3 (see ``replay._simulate.TruthModels``).

    Bolt-stiffness deviations: the fine-mesh Green's function plus the change that the default mesh
    shows between bolt scales 0.7, 1 and 1.3 (quadratic in the scale). Gauge-position deviations:
    the influence functions shifted in azimuth, and interpolated linearly between the gauge rows at
    z − 1 mm, z and z + 1 mm axially.
    """
    from ..formats._ringfile import default_ring_model
    from ._simulate import TruthModels

    bearing = hbu3()
    cached: dict = {}

    def _reference():
        # computed on first use: a twin experiment (--truth-model reduced) never needs it
        if not cached:
            res, srz = reference_study(progress=progress)
            cached["res"], cached["srz"], cached["base"] = res, srz, res.race_compliance()
            cached["sens"] = {s: reference_study(s, progress=progress, fine=False)[0].u_race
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

    ring_res = ring_study(progress=progress)
    layout = default_layout_from(ring_res.gauges)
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

    reduced = estimator_strain_model(progress=progress)
    return TruthModels(bearing=bearing, layout=layout, race=race, strain=strain,
                       ring=default_ring_model(), reduced_strain=reduced,
                       gauge_radius=RingGeometry().outer_radius)


def default_layout_from(gauges: np.ndarray) -> GaugeLayout:
    """Gauge layout of an FE study's gauges (azimuth, z); rows by the sign of z (outboard at +z)."""
    b = hbu3()
    row = np.where(gauges[:, 1] >= 0, 0, 1)
    names = tuple(f"{b.rows[r].name}@{np.degrees(a):g}" for a, r in zip(gauges[:, 0], row))
    return GaugeLayout(gauges[:, 0].copy(), gauges[:, 1].copy(), row, np.full(len(row), 2.0), names)


def _one_gauge(layout: GaugeLayout, g: int) -> GaugeLayout:
    return GaugeLayout(layout.azimuth[g:g + 1], layout.z[g:g + 1], layout.row[g:g + 1],
                       layout.gauge_factor[g:g + 1], layout.names[g:g + 1])

