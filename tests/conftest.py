from __future__ import annotations

import signal
from pathlib import Path

import pytest

# A test run started in the background by a non-interactive shell (`cmd &`, nohup) inherits SIGINT ignored, and
# Python then leaves it ignored, in this process and in every slamkit it starts: the tests that stop a run or a
# server with Ctrl-C would wait for ever. The tests are of slamkit's handling, so the run starts from Python's own.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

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
def room_recordings(tmp_path_factory) -> dict[str, Path]:
    """Two recordings of one synthetic room in its frame: a loop around it (60 frames) and a sweep from elsewhere
    (30). Tests must not write into them (the map tests and the shared-map tests read both)."""
    from slamkit.testing import make_tum_folder

    base = tmp_path_factory.mktemp("room")
    return {"loop": make_tum_folder(base / "loop", ["source.path=loop", "source.n_frames=60"]),
            "sweep": make_tum_folder(base / "sweep", ["source.path=sweep", "source.n_frames=30"])}


@pytest.fixture(scope="session")
def small_tum(tmp_path_factory) -> Path:
    """A 12-frame synthetic TUM folder (320x240) with camera.yaml and exact ground truth."""
    from slamkit.testing import make_tum_folder

    return make_tum_folder(tmp_path_factory.mktemp("tum") / "synthetic_room")
