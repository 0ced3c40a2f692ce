from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def real_sequence(name: str) -> Path:
    path = SHARED_DATA / name
    if not (path / "rgb.txt").exists():
        pytest.skip(f"real data {path} not present")
    return path


@pytest.fixture(scope="session")
def catalog():
    from slamkit.contract.registry import PluginCatalog

    return PluginCatalog()


@pytest.fixture(scope="session")
def small_tum(tmp_path_factory) -> Path:
    """A 12-frame synthetic TUM folder (320x240) with camera.yaml and exact ground truth."""
    from slamkit.testing import make_tum_folder

    return make_tum_folder(tmp_path_factory.mktemp("tum") / "synthetic_room")
