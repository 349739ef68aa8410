"""The package layout contract: setuptools' explicit package list matches the folders on disk."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOP = {"model": "flexbearing.model", "estimator": "flexbearing.estimator", "replay": "flexbearing.replay"}


def _config():
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _packages_on_disk():
    found = {"flexbearing"}
    for folder, pkg in TOP.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            if "__pycache__" in rel.parts:
                continue
            found.add(".".join((pkg, *rel.parts)))
    return found


def test_package_list_matches_folders():
    listed = set(_config()["packages"])
    assert listed == _packages_on_disk()


def test_package_dir_maps_prescribed_folders():
    pdir = _config()["package-dir"]
    for folder, pkg in TOP.items():
        assert pdir[pkg] == folder
    # Every listed nested package resolves to an existing folder through package-dir.
    for pkg in _config()["packages"]:
        parts = pkg.split(".")
        for i in range(len(parts), 0, -1):
            if ".".join(parts[:i]) in pdir:
                base = ROOT / pdir[".".join(parts[:i])]
                folder = base.joinpath(*parts[i:])
                break
        assert (folder / "__init__.py").is_file(), pkg


def test_model_free_of_io_cli_rerun():
    """model/ is pure physics: no rerun, mcap, argparse or file reading in it."""
    banned = ("import rerun", "import mcap", "import argparse", "open(", "tomllib", "print(")
    for f in (ROOT / "model").rglob("*.py"):
        text = f.read_text()
        for b in banned:
            assert b not in text, f"{f.name} contains {b!r}"


def test_tests_import_flexbearing_only():
    for f in (ROOT / "tests").rglob("*.py"):
        for line in f.read_text().splitlines():
            s = line.strip()
            for top in TOP:
                assert not s.startswith(f"from {top}") and not s.startswith(f"import {top}"), (f, s)
