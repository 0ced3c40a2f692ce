"""What a wheel ships: every package of the source tree (pyproject.toml lists them by hand), and the data files."""

from __future__ import annotations

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_is_listed_for_the_wheel() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(project["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "slamkit").rglob("__init__.py")}
    found |= {".".join(("slamkit_plugins", *p.parent.relative_to(ROOT / "plugins" / "slamkit_plugins").parts)).rstrip(".")
              for p in (ROOT / "plugins" / "slamkit_plugins").rglob("__init__.py")}
    assert found - listed == set(), "add these to [tool.setuptools] packages in pyproject.toml"
    data = project["tool"]["setuptools"]["package-data"]["slamkit_plugins"]
    assert "mapping/vocabularies/*.npz" in data and list((ROOT / "plugins" / "slamkit_plugins" / "mapping" / "vocabularies").glob("*.npz"))
