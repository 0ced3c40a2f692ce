"""The plugin author's kit as documented: the example package in docs/examples/acme-slam installed into this
environment (editable, by pip), then used as a user would: listed, run through YAML and ``--set``, compared with a
built-in variant, and its own tests run while it is installed."""

from __future__ import annotations

import importlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "acme-slam"
SMALL = ["--set", "source.type=synthetic", "--set", "source.width=320", "--set", "source.height=240",
         "--set", "source.n_frames=12"]


def _pip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pip", *args], capture_output=True, text=True)


def _slamkit(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "slamkit.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    """The example package, installed; uninstalled afterwards (and first, should a killed run have left it)."""
    _pip("uninstall", "-y", "-q", "acme-slam")
    pkg = tmp_path_factory.mktemp("plugin") / "acme-slam"
    shutil.copytree(EXAMPLE, pkg, ignore=shutil.ignore_patterns("*.egg-info", "__pycache__"))
    done = _pip("install", "-q", "--no-deps", "--no-build-isolation", "-e", str(pkg))
    assert done.returncode == 0, done.stderr[-2000:]
    # this process sees the new entry point now: let it import the module too, as a fresh process would
    sys.path.insert(0, str(pkg))
    importlib.invalidate_caches()
    yield pkg
    _pip("uninstall", "-y", "-q", "acme-slam")
    sys.path.remove(str(pkg))
    sys.modules.pop("acme_slam", None)


def test_the_installed_plugins_are_listed_with_their_package(package):
    out = _slamkit("plugins", "--kind", "preprocess").stdout
    assert "median_depth" in out and "[acme-slam]" in out
    out = json.loads(_slamkit("plugins", "--kind", "registration", "--json").stdout)
    acme = next(p for p in out if p["name"] == "acme_icp")
    assert acme["origin"] == "acme-slam" and "pixel_stride" in acme["config"]  # the shared ICP settings


def test_a_yaml_config_uses_the_plugins(package, tmp_path):
    config = tmp_path / "acme.yaml"
    config.write_text("preprocess:\n  - {type: median_depth, kernel: 3}\nregistration:\n  type: acme_icp\n  voxel_m: 0.03\n")
    done = _slamkit("run", "--config", str(config), *SMALL, "-q", "-o", str(tmp_path / "run"))
    assert done.returncode == 0, done.stderr
    stats = json.loads((tmp_path / "run" / "stats.json").read_text())
    assert stats["lost"] == 0 and stats["evaluation"]["ate"]["rmse_m"] < 0.02
    resolved = (tmp_path / "run" / "config.yaml").read_text()
    assert "type: median_depth" in resolved and "kernel: 3" in resolved and "type: acme_icp" in resolved


def test_set_uses_the_plugin_and_its_config_is_checked(package, tmp_path):
    done = _slamkit("run", *SMALL, "--set", "preprocess=[{type: median_depth}]", "-q", "-o", str(tmp_path / "run"))
    assert done.returncode == 0, done.stderr
    bad = _slamkit("run", *SMALL, "--set", "preprocess=[{type: median_depth, kernel: 7}]", "-q", "-o", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "preprocess.0.kernel" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_compare_sets_the_plugin_beside_a_built_in_variant(package, small_tum, tmp_path):
    done = _slamkit("compare", str(small_tum), "--vary", "registration.type=gicp,acme_icp", "-o", str(tmp_path / "cmp"))
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "cmp" / "results.json").read_text())
    assert {r["variant"] for r in rows} == {"registration.type=gicp", "registration.type=acme_icp"}
    assert all(r["status"] == "ok" and r["lost"] == 0 for r in rows), rows


@pytest.mark.slow
def test_the_packages_own_tests_pass_while_it_is_installed(package):
    """Its tests hand the module to slamkit.testing although the entry point registers it too."""
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"], cwd=package,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:]
