"""Helpers for tests of slamkit and of third-party plugins (pytest-free, so plugin authors can reuse them).

Example, in a plugin package's tests:

```python
import acme_slam
from slamkit.testing import run_synthetic

def test_my_icp_tracks(tmp_path):
    result = run_synthetic(tmp_path, ["registration.type=my_icp"], plugins=[acme_slam])
    assert result.lost == 0
```

``plugins`` are added to the installed ones; a plugin that is installed already is not added twice.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from .contract.config import ResolvedConfig, load_config
from .contract.registry import PluginCatalog
from .core.types import readable
from .io.tum_folder import write_tum_folder
from .session.result import RunResult
from .session.session import Session

__all__ = ["SMALL_SYNTHETIC", "make_catalog", "make_tum_folder", "resolve", "run_synthetic", "session"]

#: a short, small synthetic recording that registers in well under a second per frame
SMALL_SYNTHETIC = (
    "source.type=synthetic",
    "source.width=320",
    "source.height=240",
    "source.n_frames=12",
)


def make_catalog(plugins: Iterable[Any] = ()) -> PluginCatalog:
    """The installed plugins plus ``plugins`` (modules or objects with ``@slamkit.hookimpl`` functions)."""
    return PluginCatalog(extra_plugins=plugins)


def resolve(overrides: Sequence[str] = (), config: Path | None = None, plugins: Iterable[Any] = ()) -> ResolvedConfig:
    """A resolved pipeline configuration: defaults <- ``config`` <- ``overrides``."""
    return load_config(config, list(overrides), make_catalog(plugins))


def session(overrides: Sequence[str] = (), config: Path | None = None, plugins: Iterable[Any] = ()) -> Session:
    """A session on ``SMALL_SYNTHETIC`` plus ``overrides``."""
    return Session(resolve([*SMALL_SYNTHETIC, *overrides], config, plugins))


def run_synthetic(
    out: Path, overrides: Sequence[str] = (), plugins: Iterable[Any] = (), config: Path | None = None
) -> RunResult:
    """Run the pipeline on ``SMALL_SYNTHETIC`` (plus ``overrides``) into ``out``."""
    return session([*overrides, "pipeline.progress=false"], config, plugins).run(Path(out), progress=False)


def make_tum_folder(out: Path, overrides: Sequence[str] = ()) -> Path:
    """Render the synthetic scene into a TUM-layout folder at ``out`` (with camera.yaml and ground truth)."""
    source = resolve([*SMALL_SYNTHETIC, *overrides]).build_source()
    try:
        write_tum_folder(readable(source.frames()), Path(out), source.ground_truth())
    finally:
        source.close()
    return Path(out)
