"""Packaging: what `pip install .` (not editable) ships is the whole package."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    tomllib = pytest.importorskip("tomli")


def _setuptools() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_subpackage_is_listed():
    """A package missing from the list installs fine editable and breaks a real install."""
    listed = set(_setuptools()["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts)
             for p in (ROOT / "abs_sitl").rglob("__init__.py")}
    assert found <= listed, f"not in pyproject's packages: {sorted(found - listed)}"


def test_data_directories_ship():
    cfg = _setuptools()
    dirs = cfg["package-dir"]
    assert (ROOT / dirs["abs_sitl.scenarios"]).is_dir()
    assert (ROOT / dirs["abs_sitl.mavlink_dialect"] / "abs_sitl.xml").is_file()
    assert list((ROOT / dirs["abs_sitl.scenarios"]).glob("*.yaml"))
    assert cfg["package-data"]["abs_sitl.scenarios"] == ["*.yaml"]
