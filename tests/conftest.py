"""Session fixtures shared across the test packages: the FE studies, computed once per test run.

The cache goes to a temporary folder (``FLEXBEARING_CACHE``), so a test run never depends on what an
earlier run or a user left in ``~/.cache/flexbearing``.
"""

import os

import pytest


@pytest.fixture(scope="session")
def fe_cache(tmp_path_factory):
    path = tmp_path_factory.mktemp("fe-cache")
    old = os.environ.get("FLEXBEARING_CACHE")
    os.environ["FLEXBEARING_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("FLEXBEARING_CACHE", None)
    else:
        os.environ["FLEXBEARING_CACHE"] = old


@pytest.fixture(scope="session")
def ring_fe_study(fe_cache):
    """The ring-model FE study of the built-in HBU3 through the model API, with its factorised model:
    (geometry, raceways, gauges, settings, model, FEStudy). Default mesh, ~55 s idle; the one solve of this
    study in a test run (``ring_fe`` stores it in the session's cache, where ``ring_study()`` and the CLI find
    it)."""
    from flexbearing.model import (
        FESettings,
        RingGeometry,
        build_ring_model,
        default_gauges,
        hbu3_raceways,
        run_fe_study,
    )

    g, s, rws = RingGeometry(), FESettings(), hbu3_raceways()
    gg = default_gauges(rws)
    model = build_ring_model(g, s, rws, gg)
    return g, rws, gg, s, model, run_fe_study(g, rws, gg, s, model=model)


@pytest.fixture(scope="session")
def ring_fe(ring_fe_study):
    """The ring-model FE study of the built-in HBU3 as FE results (stored in the session's cache)."""
    from flexbearing.replay import ring_study, ring_study_settings

    assert ring_study_settings() == ring_fe_study[3], "the ring study's settings are no longer the defaults"
    return ring_study(study=ring_fe_study[-1])


@pytest.fixture(scope="session")
def reference_fe(fe_cache):
    """The reference FE study (fine mesh, direction-resolved, ~80 s) and its direction-resolved strain."""
    from flexbearing.replay import reference_study

    return reference_study()
