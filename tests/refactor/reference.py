"""Reference trajectories for the architecture refactor (issue 18): run each case with `slamkit run` and keep
its trajectories and per-frame records, so the refactored code can be checked bit for bit against them.

    python tests/refactor/reference.py make [CASE...]    # write tests/refactor/ref/CASE/
    python tests/refactor/reference.py check [CASE...]   # rerun and compare
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SHARED = REPO.parent / "shared" / "data"
SAMPLE = REPO / "recordings" / "sample_room"
XYZ = SHARED / "tum_fr1_xyz_head150"
RPY = SHARED / "tum_fr1_rpy_head150"

CASES: dict[str, tuple[Path, list[str]]] = {
    "sample_default": (SAMPLE, []),
    "xyz_default": (XYZ, []),
    "rpy_default": (RPY, []),
    "rpy_thesis": (RPY, ["--config", "configs/thesis.yaml"]),
    "xyz_noflow": (XYZ, ["--set", "pipeline.flow_tracking=false"]),
    "sample_thesis": (SAMPLE, ["--config", "configs/thesis.yaml"]),
    "sample_fast": (SAMPLE, ["--config", "configs/fast.yaml"]),
    "sample_accurate": (SAMPLE, ["--config", "configs/accurate.yaml"]),
    "sample_orb_gicp": (SAMPLE, ["--config", "configs/orb_gicp.yaml"]),
    **{f"sample_{t}": (SAMPLE, ["--set", f"registration.type={t}"]) for t in (
        "irls", "point_to_plane", "point_to_point_kdtree", "point_to_point_random", "point_to_point_matched",
        "kiss_icp", "rgbd_odometry")},
    "sample_pnp": (SAMPLE, ["--set", "estimator.type=pnp_ransac"]),
    "sample_homography": (SAMPLE, ["--set", "estimator.type=homography_ransac"]),
    "sample_every_frame_none": (SAMPLE, ["--set", "keyframes.type=every_frame", "--set", "backend.type=none"]),
    "sample_no_icp": (SAMPLE, ["--set", "registration=null"]),
    "sample_no_features": (SAMPLE, ["--set", "features=null"]),
}


def canonical(run: Path) -> dict:
    stats = json.loads((run / "stats.json").read_text())
    records = []
    for r in stats["per_frame"]:
        records.append({k: v for k, v in r.items() if k != "timings_ms"})
    mapping = stats.get("mapping") or {}
    mapping = {k: v for k, v in mapping.items() if k not in ("keyframe_ms",)}
    return {"per_frame": records, "mapping": mapping, "evaluation": stats.get("evaluation"),
            "lost_frames": stats["lost_frames"], "fallbacks": stats["fallbacks"]}


def _close(a: object, b: object) -> bool:
    """Equal, floats to 1e-9 relative (evo's alignment and GTSAM's batch solve differ in the last digits run to
    run; the trajectories themselves are compared byte for byte)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= 1e-9 * max(abs(a), abs(b)) + 1e-12
    return a == b


def _same(name: str, ref: str, new: str) -> bool:
    if name != "records.json":
        return ref == new
    a, b = json.loads(ref), json.loads(new)
    return a["per_frame"] == b["per_frame"] and _close({k: v for k, v in a.items() if k != "per_frame"},
                                                      {k: v for k, v in b.items() if k != "per_frame"})


def run_case(name: str, out: Path) -> None:
    rec, args = CASES[name]
    cmd = [sys.executable, "-m", "slamkit.cli", "run", str(rec), "-q", "-o", str(out), *args]
    subprocess.run(cmd, check=True, cwd=REPO, stdout=subprocess.DEVNULL)


def main() -> int:
    mode, names = sys.argv[1], sys.argv[2:] or list(CASES)
    bad = 0
    for name in names:
        rec, _ = CASES[name]
        if not rec.exists():
            print(f"{name}: skipped ({rec} absent)")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            run_case(name, out)
            ref = HERE / "ref" / name
            files = {"trajectory.txt": (out / "trajectory.txt").read_text(),
                     "trajectory_odometry.txt": (out / "trajectory_odometry.txt").read_text(),
                     "records.json": json.dumps(canonical(out), indent=1, sort_keys=True)}
            if mode == "make":
                ref.mkdir(parents=True, exist_ok=True)
                for f, text in files.items():
                    (ref / f).write_text(text)
                print(f"{name}: written")
            else:
                diff = [f for f, text in files.items() if not _same(f, (ref / f).read_text(), text)]
                bad += bool(diff)
                print(f"{name}: {'differs in ' + ', '.join(diff) if diff else 'identical'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
