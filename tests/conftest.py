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
def ring_fe(fe_cache):
    """The ring-model FE study of the built-in HBU3 (default mesh, ~40 s)."""
    from flexbearing.replay import ring_study

    return ring_study()


@pytest.fixture(scope="session")
def reference_fe(fe_cache):
    """The reference FE study (fine mesh, direction-resolved, ~80 s) and its direction-resolved strain."""
    from flexbearing.replay import reference_study

    return reference_study()
