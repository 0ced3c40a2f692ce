#!/usr/bin/env python3
"""Registration benchmark: every feature extractor x matcher x estimator, and every ICP variant, on frame
pairs with ground truth (real TUM excerpts in ../shared/data when present, and the synthetic scene).

Prints three tables:
  1. front end (features -> matches -> estimator): translation/rotation error of the initial motion,
     success rate (claimed, and correct: < 5 cm and < 3 deg), milliseconds;
  2. ICP variants seeded by the default front end (SIFT, ratio test, 3D RANSAC) and unseeded (identity);
  3. equal-work timing: k-d tree point-to-point / point-to-plane against small-gicp at 2 cm voxels,
     the same correspondence distance and a fixed iteration count, on 640x480 pairs.

    python benchmarks/registration.py [--gaps 1 5 10] [--pairs 6] [--quick] [--write docs/benchmarks/registration.md]
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from _tables import Tables

from slamkit.contract.registry import PluginCatalog
from slamkit.core.geometry import rotation_angle_deg, se3_inverse
from slamkit.core.types import readable
from slamkit.session.session import Session
from slamkit.testing import resolve

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"

ABOUT = """Frame pairs 1, 5 and 10 frames apart (six per sequence and gap) of the real excerpts and the synthetic scene,
against their ground truth. A pair is correct under 5 cm and 3 degrees of error. Milliseconds are medians (and
95th percentiles) per call on this machine, single process."""

Echo = Callable[[str], None]


def load_pairs(gaps: list[int], n_pairs: int) -> dict[str, list[tuple]]:
    """{dataset: [(frame_a, frame_b, T_a_b true), ...]} for each gap."""
    out: dict[str, list[tuple]] = {}
    seqs = sorted(p for p in SHARED.glob("*") if (p / "rgb.txt").exists()) if SHARED.exists() else []
    sources = [(p.name, Session.open(p).source()) for p in seqs]
    sources.append(("synthetic", resolve(["source.type=synthetic", "source.n_frames=120"]).build_source()))
    for name, src in sources:
        frames = list(readable(src.frames()))
        gt = src.ground_truth()
        t_gt = np.array([g.timestamp for g in gt])
        poses = []
        for f in frames:
            k = int(np.argmin(np.abs(t_gt - f.timestamp)))
            poses.append(gt[k].T_world_cam if abs(t_gt[k] - f.timestamp) < 0.02 else None)
        for gap in gaps:
            starts = np.linspace(0, len(frames) - gap - 1, n_pairs).astype(int)
            pairs = []
            for i in starts:
                j = i + gap
                if poses[i] is None or poses[j] is None:
                    continue
                pairs.append((frames[i], frames[j], se3_inverse(poses[i]) @ poses[j]))
            out[f"{name} gap {gap}"] = pairs
    return out


def errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    D = se3_inverse(T_true) @ T_est
    return float(np.linalg.norm(D[:3, 3])), rotation_angle_deg(D[:3, :3])


def build(section: str, name: str, *extra: str):
    return resolve(["source.type=synthetic", f"{section}.type={name}", *extra]).stage(section).build()


def row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def pct(values, q) -> str:
    return f"{np.percentile(values, q):.1f}" if len(values) else "-"


def front_end_table(echo: Echo, pairs: dict[str, list[tuple]], features: list[str], matchers: list[str],
                    estimators: list[str]) -> None:
    echo("")
    echo("### Front end: features x matcher x estimator (all datasets and gaps pooled)")
    echo("")
    echo(row(["features", "matcher", "estimator", "pairs", "claimed ok %", "correct %", "t err cm (median)",
               "r err deg (median)", "inliers (median)", "extract ms (median)", "match+estimate ms median", "p95"]))
    echo(row(["---"] * 12))
    for feat in features:
        ext = build("features", feat)
        cache, t_extract = {}, []
        for plist in pairs.values():
            for a, b, _ in plist:
                for f in (a, b):
                    key = (id(f.color), f.index)
                    if key not in cache:
                        t0 = time.perf_counter()
                        cache[key] = ext.extract(f)
                        t_extract.append((time.perf_counter() - t0) * 1e3)
        for mname, ename in itertools.product(matchers, estimators):
            matcher, est = build("matcher", mname), build("estimator", ename)
            claimed = correct = n = 0
            terr, rerr, inl, ms = [], [], [], []
            for plist in pairs.values():
                for a, b, T_true in plist:
                    fa, fb = cache[(id(a.color), a.index)], cache[(id(b.color), b.index)]
                    t0 = time.perf_counter()
                    m = matcher.match(fb, fa)  # query: later frame, train: earlier frame -> T_a_b
                    e = est.estimate(fb, fa, m, b)
                    ms.append((time.perf_counter() - t0) * 1e3)
                    n += 1
                    if e.success:
                        claimed += 1
                        te, re_ = errors(e.T_target_source, T_true)
                        terr.append(te * 100)
                        rerr.append(re_)
                        inl.append(e.n_inliers)
                        correct += te < 0.05 and re_ < 3.0
            echo(row([feat, mname, ename, n, f"{100 * claimed / n:.0f}", f"{100 * correct / n:.0f}",
                       pct(terr, 50), f"{np.median(rerr):.2f}" if rerr else "-", pct(inl, 50),
                       pct(t_extract, 50), pct(ms, 50), pct(ms, 95)]))


def icp_table(echo: Echo, pairs: dict[str, list[tuple]], variants: list[str]) -> None:
    sift, matcher, est = build("features", "sift"), build("matcher", "bf_ratio"), build("estimator", "ransac_3d")
    seeds = {}
    for key, plist in pairs.items():
        for a, b, _ in plist:
            fa, fb = sift.extract(a), sift.extract(b)
            m = matcher.match(fb, fa)
            e = est.estimate(fb, fa, m, b)
            corr = None
            if e.success:
                mi = m.subset(e.inliers)
                corr = (fb.points_cam[mi.query_idx].astype(float), fa.points_cam[mi.train_idx].astype(float))
            seeds[(key, a.index)] = (e, corr)
    echo("")
    echo("### ICP variants (2 cm voxels), per dataset and gap")
    echo("")
    echo(row(["dataset", "variant", "guess", "pairs", "ok %", "t err cm (median)", "t err p95", "r err deg (median)",
               "iterations (median)", "prepare ms", "register ms median", "p95"]))
    echo(row(["---"] * 12))
    for key, plist in pairs.items():
        for vname in variants:
            icp = build("registration", vname)
            for guess in ("features", "identity"):
                if guess == "identity" and vname == "point_to_point_matched":
                    continue
                terr, rerr, its, ms, prep = [], [], [], [], []
                ok = 0
                for a, b, T_true in plist:
                    t0 = time.perf_counter()
                    pa, pb = icp.prepare(a), icp.prepare(b)
                    prep.append((time.perf_counter() - t0) * 1e3 / 2)
                    e, corr = seeds[(key, a.index)]
                    T0 = e.T_target_source if (guess == "features" and e.success) else np.eye(4)
                    t0 = time.perf_counter()
                    r = icp.register(pb, pa, T0, corr if guess == "features" else None)
                    ms.append((time.perf_counter() - t0) * 1e3)
                    te, re_ = errors(r.T_target_source, T_true)
                    terr.append(te * 100)
                    rerr.append(re_)
                    its.append(r.iterations)
                    ok += r.success and te < 0.05 and re_ < 3.0
                echo(row([key, vname, guess, len(plist), f"{100 * ok / max(len(plist), 1):.0f}", pct(terr, 50),
                           pct(terr, 95), f"{np.median(rerr):.2f}", f"{np.median(its):.0f}", pct(prep, 50),
                           pct(ms, 50), pct(ms, 95)]))


def equal_work_table(echo: Echo, pairs: dict[str, list[tuple]], iterations: int = 10) -> None:
    import small_gicp
    from slamkit_plugins.registration.dense import IcpConfig  # noqa: F401  documents where the defaults live

    echo("")
    echo(f"### Equal work: {iterations} iterations, 2 cm voxels, 5 cm correspondence distance, 2 threads")
    echo("")
    echo(row(["implementation", "pairs", "median ms", "p95 ms", "points (median)"]))
    echo(row(["---"] * 5))
    eq = [f"registration.max_iterations={iterations}", "registration.translation_eps_m=1e-12",
          "registration.rotation_eps_rad=1e-12", "registration.voxel_m=0.02", "registration.max_correspondence_m=0.05"]
    big = [p for key, plist in pairs.items() for p in plist if p[0].camera.width == 640]
    ours = {"point_to_point_kdtree": build("registration", "point_to_point_kdtree", *eq),
            "point_to_plane": build("registration", "point_to_plane", *eq)}
    prepared = [(ours["point_to_plane"].prepare(a), ours["point_to_plane"].prepare(b)) for a, b, _ in big]
    for name, icp in ours.items():
        ms = []
        for pa, pb in prepared:
            t0 = time.perf_counter()
            icp._align(pb.finest, pa.finest, np.eye(4), 0.05, None, 0)
            ms.append((time.perf_counter() - t0) * 1e3)
        echo(row([f"slamkit {name}", len(ms), pct(ms, 50), pct(ms, 95), int(np.median([len(p[1].finest.points) for p in prepared]))]))
    for method in ("ICP", "PLANE_ICP", "GICP"):
        ms = []
        for pa, pb in prepared:
            src, tgt = small_gicp.PointCloud(pb.finest.points), small_gicp.PointCloud(pa.finest.points)
            tree = small_gicp.KdTree(tgt, 2)
            if method != "ICP":
                small_gicp.estimate_normals_covariances(tgt, tree, 10, 2)
                small_gicp.estimate_normals_covariances(src, small_gicp.KdTree(src, 2), 10, 2)
            t0 = time.perf_counter()
            small_gicp.align(tgt, src, tree, registration_type=method, max_correspondence_distance=0.05, num_threads=2,
                             max_iterations=iterations, rotation_epsilon=1e-12, translation_epsilon=1e-12)
            ms.append((time.perf_counter() - t0) * 1e3)
        echo(row([f"small-gicp {method}", len(ms), pct(ms, 50), pct(ms, 95), "same"]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gaps", type=int, nargs="+", default=[1, 5, 10])
    ap.add_argument("--pairs", type=int, default=6, help="pairs per dataset and gap")
    ap.add_argument("--quick", action="store_true", help="SIFT/ORB, one matcher, 2 pairs (smoke test)")
    ap.add_argument("--write", type=Path, help="also write the tables as a dated Markdown page")
    args = ap.parse_args()
    echo = Tables("Registration benchmark", ABOUT, args.write)
    catalog = PluginCatalog()
    pairs = load_pairs(args.gaps, 2 if args.quick else args.pairs)
    features = ["sift", "orb"] if args.quick else catalog.registry("features").names()
    matchers = ["bf_ratio"] if args.quick else catalog.registry("matcher").names()
    estimators = catalog.registry("estimator").names()
    front_end_table(echo, pairs, features, matchers, estimators)
    icp_table(echo, pairs, catalog.registry("registration").names())
    equal_work_table(echo, pairs)
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
