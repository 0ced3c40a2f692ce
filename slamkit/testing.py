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

import json
import struct
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .contract.config import ResolvedConfig, load_config
from .contract.registry import PluginCatalog
from .core.geometry import se3_from_vector
from .core.types import BundleProblem, CameraModel, readable
from .io.tum_folder import write_tum_folder
from .session.result import RunResult
from .session.session import Session

__all__ = ["SMALL_SYNTHETIC", "bundle_problem", "foxglove_subscribe", "make_catalog", "make_tum_folder", "resolve",
           "run_synthetic", "session"]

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
        write_tum_folder(readable(source.frames()), Path(out), source.ground_truth(), depth_latency_s=source.known_depth_latency())
    finally:
        source.close()
    return Path(out)


def bundle_problem(
    n_keyframes: int = 5, n_points: int = 300, noise_px: float = 0.5, outliers: int = 0, perturb: float = 0.02,
    seed: int = 0,
) -> tuple[BundleProblem, dict[int, NDArray[np.float64]], NDArray[np.float64]]:
    """A bundle adjustment with a known answer, for testing a ``BundleAdjuster``: keyframes on a 0.1 m step path
    looking at points 1 to 3 m away, every point seen by every keyframe it projects into (pixel noise ``noise_px``,
    depth noise of a Kinect at 1 m times the depth squared), ``outliers`` observations moved 30 pixels, and the
    start of every keyframe but the first (held fixed) and of every point moved by about ``perturb`` (metres and
    radians). Returns the problem, the true poses and the true points."""
    rng = np.random.default_rng(seed)
    cam = CameraModel(640, 480, 525.0, 525.0, 319.5, 239.5)
    truth = {k: se3_from_vector(np.r_[0.0, 0.02 * k, 0.0, 0.1 * k, 0.0, 0.0]) for k in range(n_keyframes)}
    z = rng.uniform(1.0, 3.0, n_points)
    uv = rng.uniform([40, 40], [600, 440], (n_points, 2))
    points = np.column_stack([(uv[:, 0] - cam.cx) / cam.fx * z, (uv[:, 1] - cam.cy) / cam.fy * z, z])
    obs_point, obs_kf, obs_uv, obs_z = [], [], [], []
    for k, T in truth.items():
        p = (points - T[:3, 3]) @ T[:3, :3]
        px = np.column_stack([cam.fx * p[:, 0] / p[:, 2] + cam.cx, cam.fy * p[:, 1] / p[:, 2] + cam.cy])
        seen = np.flatnonzero((p[:, 2] > 0.5) & (px[:, 0] >= 0) & (px[:, 0] < 640) & (px[:, 1] >= 0) & (px[:, 1] < 480))
        obs_point.append(seen)
        obs_kf.append(np.full(len(seen), k))
        obs_uv.append(px[seen] + rng.normal(0, noise_px, (len(seen), 2)))
        obs_z.append(p[seen, 2] + rng.normal(0, 0.002, len(seen)) * p[seen, 2] ** 2)
    uv_all = np.concatenate(obs_uv)
    bad = rng.choice(len(uv_all), outliers, replace=False)
    uv_all[bad] += 30.0
    start = {k: T if k == 0 else T @ se3_from_vector(rng.normal(0, perturb, 6)) for k, T in truth.items()}
    problem = BundleProblem(
        camera=cam, poses=start, fixed=frozenset({0}), points=points + rng.normal(0, perturb, points.shape),
        obs_point=np.concatenate(obs_point).astype(np.int64), obs_kf=np.concatenate(obs_kf).astype(np.int64),
        obs_uv=uv_all, obs_depth=np.concatenate(obs_z),
    )
    return problem, truth, points


def foxglove_subscribe(
    port: int, stop: Any, on_message: Callable[[dict[str, Any], bytes], None],
    on_subscribed: Callable[[dict[int, dict[str, Any]]], None] | None = None,
) -> None:
    """A Foxglove WebSocket client on the loopback ``port``, as Foxglove connects: subscribes to every channel the
    server advertises (``on_subscribed`` with all channels so far) and passes each message's channel and payload to
    ``on_message``, until ``stop`` (an Event) is set or the server closes. Needs ``websockets`` (slamkit[test])."""
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    channels: dict[int, dict[str, Any]] = {}
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v1")], max_size=None) as ws:
        while not stop.is_set():
            try:
                m = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # the server closed
                return
            if isinstance(m, str):
                d = json.loads(m)
                if d["op"] == "advertise":
                    channels.update({c["id"]: c for c in d["channels"]})
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in d["channels"]]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    if on_subscribed is not None:
                        on_subscribed(channels)
            elif m[0] == 1:  # message data: opcode, subscription id (= channel id here), log time, payload
                (sid,) = struct.unpack("<I", m[1:5])
                on_message(channels[sid], bytes(m[13:]))
