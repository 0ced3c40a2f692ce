"""Helpers for tests of slamkit and of third-party plugins (pytest-free, so plugin authors can reuse them).

Example, in a plugin package's tests::

    from slamkit.testing import make_catalog, run_synthetic

    def test_my_icp_tracks(tmp_path):
        summary = run_synthetic(tmp_path, ["registration.type=my_icp"], plugins=[my_plugin_module])
        assert summary.lost == 0
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from .config import ResolvedConfig, load_config
from .recording import write_tum_folder
from .registry import PluginCatalog
from .run import RunSummary, run_pipeline

__all__ = ["SMALL_SYNTHETIC", "make_catalog", "make_tum_folder", "resolve", "run_synthetic"]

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
    return load_config(config, list(overrides), make_catalog(plugins))


def run_synthetic(
    out: Path, overrides: Sequence[str] = (), plugins: Iterable[Any] = (), config: Path | None = None
) -> RunSummary:
    """Run the pipeline on :data:`SMALL_SYNTHETIC` (plus ``overrides``) into ``out``."""
    resolved = resolve([*SMALL_SYNTHETIC, *overrides, "pipeline.progress=false"], config, plugins)
    return run_pipeline(resolved, Path(out), progress=False)


def make_tum_folder(out: Path, overrides: Sequence[str] = ()) -> Path:
    """Render the synthetic scene into a TUM-layout folder at ``out`` (with camera.yaml and ground truth)."""
    resolved = resolve([*SMALL_SYNTHETIC, *overrides])
    source = resolved.build_source()
    write_tum_folder(source.frames(), Path(out), source.ground_truth())
    return Path(out)
