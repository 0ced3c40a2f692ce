"""The ``slamkit`` command line. Known errors become one line and a non-zero exit (``--debug`` for more)."""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ._version import __version__
from .errors import SlamkitError, SourceError

EXIT_USER = 2
EXIT_INTERRUPT = 130

SAMPLE = "sample_room"


def sample_recording() -> Path:
    """The built-in sample recording shipped in the source tree's ``recordings/``."""
    root = Path(__file__).resolve().parent.parent / "recordings"
    path = root / SAMPLE
    if not path.exists():
        raise SourceError(
            f"the built-in sample {path} is missing (install slamkit from its source tree with "
            "`pip install -e .`, or pass a RECORDING path)"
        )
    return path


def _version_text() -> str:
    from importlib.metadata import PackageNotFoundError, version

    parts = [f"slamkit {__version__}"]
    for mod, dist in (("cv2", "opencv-python-headless"), ("gtsam", "gtsam"), ("small_gicp", "small-gicp"),
                      ("kiss_icp", "kiss-icp"), ("numpy", "numpy")):
        __import__(mod)  # proves the native library loads
        try:
            parts.append(f"{dist} {version(dist)}")
        except PackageNotFoundError:
            parts.append(f"{dist} (version unknown)")
    return ", ".join(parts)


def cmd_run(args: argparse.Namespace) -> int:
    from .config import load_config
    from .registry import PluginCatalog
    from .run import default_output_dir, detect_source, run_pipeline

    catalog = PluginCatalog()
    overrides = list(args.set or [])
    recording = Path(args.recording) if args.recording else None
    explicit_source = any(o.startswith("source.type=") for o in overrides)
    if recording is None and args.config is None and not explicit_source:
        recording = sample_recording()
    if recording is not None:
        if not explicit_source:
            overrides.insert(0, f"source.type={detect_source(catalog, recording)}")
        elif not recording.exists():
            raise SourceError(f"recording {recording} does not exist")
        overrides.insert(1 if not explicit_source else 0, f"source.path={json.dumps(str(recording))}")
    config = load_config(Path(args.config) if args.config else None, overrides, catalog)
    out = Path(args.output) if args.output else default_output_dir()
    print(f"slamkit {__version__}: {config.stage('source').info.name} source -> {out}")  # type: ignore[union-attr]
    summary = run_pipeline(config, out, progress=False if args.quiet else None)
    for line in summary.lines():
        print(line)
    if summary.interrupted:
        return EXIT_INTERRUPT
    return 1 if summary.mapping and "error" in summary.mapping else 0  # the odometry is kept; the map is not there


def cmd_record(args: argparse.Namespace) -> int:
    from .config import load_config
    from .recording import write_tum_folder
    from .registry import PluginCatalog
    from .run import detect_source

    catalog = PluginCatalog()
    overrides = list(args.set or [])
    if getattr(args, "synthetic", False):
        overrides.insert(0, "source.type=synthetic")
    if args.recording:
        recording = Path(args.recording)
        if not any(o.startswith("source.type=") for o in overrides):
            overrides.insert(0, f"source.type={detect_source(catalog, recording)}")
        overrides.append(f"source.path={json.dumps(str(recording))}")
    elif not any(o.startswith("source.type=") for o in overrides):
        raise SlamkitError("record needs a RECORDING or --set source.type=NAME (see `slamkit plugins --kind source`)")
    config = load_config(Path(args.config) if args.config else None, overrides, catalog)
    source = config.build_source()
    try:
        from tqdm import tqdm

        frames = tqdm(source.frames(), total=len(source) or None, unit="frame", file=sys.stderr, leave=False,
                      disable=args.quiet)
        out = Path(args.out)
        if out.suffix.lower() == ".mcap":
            from .mcap_format import write_mcap

            rec = write_mcap(frames, out, source.ground_truth(), color_format=args.color_format,
                             depth_format=args.depth_format, source_name=config.stage("source").info.name)  # type: ignore[union-attr]
            n = rec.frames
        else:
            n = write_tum_folder(frames, out, source.ground_truth())
    finally:
        source.close()
    print(f"wrote {n} frames to {args.out}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from .evaluation import evaluate, scan_time_offset
    from .trajectory import read_tum

    t_est, T_est = read_tum(Path(args.estimate))
    t_gt, T_gt = read_tum(Path(args.groundtruth))
    t_est = t_est + args.offset
    result = evaluate(t_est, T_est, t_gt, T_gt, max_dt=args.max_dt, with_scale=args.sim3)
    result["offset_s"] = args.offset
    if args.scan_offset:
        scan = scan_time_offset(t_est, T_est, t_gt, T_gt, args.scan_offset, max_dt=args.max_dt)
        result["offset_scan"] = [{"offset_s": round(o, 4), "ate_rmse_m": e} for o, e in scan]
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    a = result["ate"]
    print(f"ATE ({result['alignment']} aligned, {a['n_pairs']} of {a['n_estimated']} poses matched within "
          f"{args.max_dt} s): RMSE {a['rmse_m'] * 100:.2f} cm, mean {a['mean_m'] * 100:.2f}, "
          f"median {a['median_m'] * 100:.2f}, max {a['max_m'] * 100:.2f} cm")
    for key, s in result["rpe"].items():
        if "error" in s:
            print(f"RPE {key}: {s['error']}")
            continue
        scale, unit = (100.0, "cm") if key.endswith("_m") else (1.0, "deg")
        print(f"RPE {key.replace('_', ' ')}: RMSE {s['rmse'] * scale:.3f} {unit}, median {s['median'] * scale:.3f} {unit}")
    if args.scan_offset:
        best = min(scan, key=lambda oe: oe[1])
        print("ATE RMSE (cm) with the estimate's stamps shifted (s): "
              + ", ".join(f"{o:+.3f}: {e * 100:.2f}" for o, e in scan))
        print(f"lowest at {best[0]:+.3f} s ({best[1] * 100:.2f} cm): a sensor-latency diagnostic; the ATE above "
              f"(offset {args.offset:+.3f} s) is the score")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from .compare import compare, load_study, parse_vary

    variants = parse_vary(args.vary or [])
    if args.study:
        study = load_study(Path(args.study))
        variants = study if not args.vary else [
            type(v)(f"{s.name} {v.name}", s.overrides + v.overrides) for s in study for v in variants]
    rows = compare(list(args.recordings) or [str(sample_recording())], variants, Path(args.output), args.config, args.repeat, args.jobs)
    failed = sum(1 for r in rows if r["status"] != "ok")
    print(f"{len(rows)} rows ({failed} failed): {args.output}/results.csv, results.json, report.html")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import bench

    recordings = [Path(r) for r in args.recordings] or [sample_recording()]
    for r in recordings:
        if not r.exists():
            raise SourceError(f"recording {r} does not exist")
    configs = list(args.config or []) or [None]
    variants = [(Path(c).stem if c else "default", c, list(args.set or [])) for c in configs]
    rows = bench(recordings, variants, echo=lambda s: print(s, flush=True))
    return 0 if rows else EXIT_USER


def _recording_config(recording: Path, overrides: Sequence[str], config: str | None = None) -> Any:
    """The resolved config that reads ``recording`` with its detected source (plus a YAML and overrides)."""
    from .config import load_config
    from .registry import PluginCatalog
    from .run import detect_source

    catalog = PluginCatalog()
    return load_config(Path(config) if config else None, [f"source.type={detect_source(catalog, recording)}",
                       f"source.path={json.dumps(str(recording))}", *overrides], catalog)


def _frames_by_index(recording: Path, indices: list[int], overrides: list[str]) -> list[Any]:
    from .geometry import apply_depth_model

    source = _recording_config(recording, overrides).build_source()
    found: dict[int, Any] = {}
    try:
        for f in source.frames():
            if f.index in indices:
                found[f.index] = apply_depth_model(f)
            if len(found) == len(set(indices)) or f.index > max(indices):
                break
    finally:
        source.close()
    missing = [i for i in indices if i not in found]
    if missing:
        raise SourceError(f"{recording} has no frame {missing[0]} (it has {len(source) or 'fewer'} frames)")
    return [found[i] for i in indices]


def cmd_relpose(args: argparse.Namespace) -> int:
    """The thesis's angle between two images, from the registration pipeline."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from .pipeline import Odometry, failure_reason

    recording = Path(args.recording)
    a, b = _frames_by_index(recording, [args.frame_a, args.frame_b], list(args.set or []))
    odo = Odometry(_recording_config(recording, args.set or [], args.config))
    rec: dict[str, Any] = {}
    first = odo.process(a)
    assert first.new_keyframe is not None
    frame, feats, prepared = odo.observe(b, rec)
    out = odo.register(frame, feats, prepared, first.new_keyframe, np.eye(4), rec)
    if out is None:
        raise SlamkitError(f"frames {args.frame_a} and {args.frame_b} could not be registered: {failure_reason(rec)}")
    T = out.T
    rv = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    angle = float(np.degrees(np.linalg.norm(rv)))
    axis = rv / np.linalg.norm(rv) if angle > 1e-9 else np.array([0.0, 0.0, 1.0])
    print(f"rotation: {angle:.3f} deg about axis ({axis[0]:+.3f}, {axis[1]:+.3f}, {axis[2]:+.3f}) (camera frame of {args.frame_a})")
    print(f"translation: ({T[0, 3]:+.4f}, {T[1, 3]:+.4f}, {T[2, 3]:+.4f}) m, {np.linalg.norm(T[:3, 3]):.4f} m")
    print(f"method: {rec.get('method')}, {rec.get('n_inliers', 0)} feature inliers")
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np
    import yaml

    from . import calibration as cal
    from .camera import camera_to_dict

    if args.what == "intrinsics":
        board = args.board.lower()
        charuco = None
        try:
            if board.startswith("charuco:"):
                cols, rows = (int(v) for v in board.split(":", 1)[1].split("x"))
                if args.marker is None:
                    raise SlamkitError("a ChArUco board needs --marker METRES (the marker side)")
                charuco = cal.Charuco(cols, rows, args.square, args.marker, args.dictionary)
            else:
                cols, rows = (int(v) for v in board.split("x"))
        except ValueError:
            raise SlamkitError(f"--board {args.board!r}: expected COLSxROWS inner corners (9x6) or "
                               "charuco:SQUARESxSQUARES (charuco:5x7)") from None
        images = {}
        for p in args.images:
            img = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise SourceError(f"{p}: missing or not a readable image")
            images[p] = img
        res = cal.calibrate_intrinsics(images, cols, rows, args.square, distortion=not args.no_distortion, charuco=charuco)
        for name, err in res.per_image_px.items():
            print(f"{name}: reprojection RMS {err:.3f} px")
        for name in res.rejected:
            print(f"{name}: board not found, not used")
        c = res.camera
        print(f"overall RMS {res.rms_px:.3f} px from {len(res.per_image_px)} images: fx {c.fx:.2f} fy {c.fy:.2f} "
              f"cx {c.cx:.2f} cy {c.cy:.2f} distortion {[round(d, 5) for d in c.distortion]}")
        data = camera_to_dict(c)
        data["depth_scale"] = args.depth_scale
        Path(args.out).write_text(yaml.safe_dump(data, sort_keys=False))
        print(f"wrote {args.out} (use it with --set source.camera={args.out})")
        return 0
    if args.what == "depth":
        if args.table:
            measured, true = cal.load_table(Path(args.table))
        elif args.recording:
            measured, true = _board_depth_pairs(Path(args.recording), args, cal)
        else:
            raise SlamkitError("calibrate depth needs --table FILE or a RECORDING of a checkerboard")
        fit = cal.fit_depth_correction(measured, true, args.max_degree, degree=args.degree)
        print(f"{len(measured)} measurements, {len(np.unique(np.round(measured, 3)))} distances, "
              f"{measured.min():.3f}-{measured.max():.3f} m")
        print(f"thesis linear model z = S (d + MinD): S {fit.thesis_S:.5f}, MinD {fit.thesis_MinD:+.4f} m")
        for deg, err in fit.candidates.items():
            print(f"degree {deg}: cross-validated RMSE {err * 1000:.2f} mm")
        print(f"chosen: degree {fit.degree}, coefficients {[round(x, 7) for x in fit.coefficients]}, "
              f"fit RMSE {fit.rmse_m * 1000:.2f} mm")
        if args.camera_file:
            path = Path(args.camera_file)
            data = yaml.safe_load(path.read_text()) if path.exists() else {}
            data["depth_correction"] = fit.as_dict()
            path.write_text(yaml.safe_dump(data, sort_keys=False))
            print(f"wrote depth_correction into {path}; apply it with "
                  f"preprocess: [{{type: depth_correction, camera_file: {path}}}]")
        return 0
    if args.what == "latency":
        return _calibrate_latency(args)
    if args.what == "disparity":
        return _calibrate_disparity(args)
    # registration check
    frames = _frames_by_index(Path(args.recording), list(range(args.frames)), list(args.set or []))
    vals = [cal.edge_alignment_px(f.gray, f.depth_m) for f in frames]
    px = float(np.median([v[0] for v in vals]))
    dx, dy = (int(np.median([v[2][k] for v in vals])) for k in (0, 1))
    verdict = "good" if px <= 1.5 else "check the extrinsics or the depth registration" if px > 3 else "fair"
    print(f"depth edges sit {px:.1f} px from the colour edges (median over {len(frames)} frames; best shift "
          f"dx {dx:+d}, dy {dy:+d} px): {verdict}")
    return 0


def _calibrate_latency(args: argparse.Namespace) -> int:
    """The depth stream's latency relative to colour, from the first frames of a recording."""
    from itertools import islice

    import numpy as np

    from .latency import estimate_depth_latency
    from .pipeline import Odometry

    cfg = _recording_config(Path(args.recording), args.set or [], args.config)
    odo = Odometry(cfg)
    if odo.features is None or odo.matcher is None or odo.registration is None:
        raise SlamkitError("calibrate latency needs features, a matcher and a registration stage in the config")
    source = cfg.build_source()
    cameras = []  # the recording's camera, for a camera file written from scratch

    def observed() -> Any:
        for f in islice(source.frames(), args.frames):
            if not cameras:
                cameras.append(f.camera)
            yield odo.observe(f, {})

    try:
        est = estimate_depth_latency(observed(), odo.matcher, odo.registration, step=args.step)
    finally:
        source.close()
    lo, hi = est.interval_s
    at_zero = float(est.cost_deg[np.argmin(np.abs(est.offsets_s))])
    print(f"depth latency {est.latency_s * 1000:+.1f} ms (bootstrap 16-84 %: {lo * 1000:+.1f} to {hi * 1000:+.1f} ms) "
          f"from {est.n_pairs} colour frame pairs; rotation mismatch {at_zero:.3f} deg at 0 ms, "
          f"{est.cost_deg.min():.3f} deg at the minimum")
    if not est.determined:
        print("not determined: the colour and depth motions fit about equally well over a wide range of latencies "
              "(too little rotation, or too few frames); record a turning motion or use more --frames")
        return 1
    print(f"depth images were taken {est.latency_s * 1000:.1f} ms before their stamps, relative to the colour images; "
          f"use it with --set source.depth_latency_s={est.latency_s:.4f}")
    if args.camera_file:
        path = _write_camera_key(Path(args.camera_file), "depth_latency_s", round(est.latency_s, 4), cameras[0])
        print(f"wrote depth_latency_s into {path}: the TUM and MCAP sources use it when it is their camera file")
    return 0


def _write_camera_key(path: Path, key: str, value: Any, camera: Any) -> Path:
    """Set ``key`` in the camera file ``path``, creating it from ``camera`` (the recording's) if it is not there."""
    import yaml

    from .camera import camera_to_dict

    data = yaml.safe_load(path.read_text()) if path.exists() else camera_to_dict(camera)
    data[key] = value
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _calibrate_disparity(args: argparse.Namespace) -> int:
    """The depth sensor's disparity gradient, from the first frames of a recording (ICP against the colour's PnP)."""
    from itertools import islice

    from .disparity import estimate_disparity_gradient
    from .pipeline import Odometry

    cfg = _recording_config(Path(args.recording), args.set or [], args.config)
    odo = Odometry(cfg)
    if odo.features is None or odo.matcher is None or odo.estimator is None or odo.registration is None:
        raise SlamkitError("calibrate disparity needs features, a matcher, an estimator and a registration stage")
    source = cfg.build_source()
    cameras = []  # the recording's camera (with the gradient it already has)

    def frames() -> Any:
        for f in islice(source.frames(), args.frames):
            if not cameras:
                cameras.append(f.camera)
            yield odo.preprocess(f)

    try:
        est = estimate_disparity_gradient(frames(), odo.features, odo.matcher, odo.estimator, odo.registration,
                                          gap=args.gap)
    finally:
        source.close()
    had = cameras[0].disparity_gradient
    total = (had[0] + est.gradient[0], had[1] + est.gradient[1])
    for axis, costs, determined in (("gx", est.cost_x, est.determined[0]), ("gy", est.cost_y, est.determined[1])):
        curve = "  ".join(f"{g:+.2f}:{c * 1e4:.1f}" for g, c in zip(est.grid, costs))
        print(f"{axis} (1/m): truncated squared ICP-colour translation difference (cm^2) {curve}"
              f"{'' if determined else '  (not determined: left at 0)'}")
    print(f"disparity gradient gx {est.gradient[0]:+.4f}, gy {est.gradient[1]:+.4f} 1/m from {est.n_pairs} frame pairs "
          f"{args.gap} apart" + (f", on top of the camera's {had[0]:+.4f}, {had[1]:+.4f}" if any(had) else ""))
    if not any(est.determined):
        print("not determined: ICP and the colour agree about equally well over the whole range (too little "
              "rotation, or too few frames); record a turning motion or use more --frames")
        return 1
    if args.camera_file:
        path = _write_camera_key(Path(args.camera_file), "disparity_gradient", [round(total[0], 4), round(total[1], 4)],
                                 cameras[0])
        print(f"wrote disparity_gradient into {path}: every source applies it when it is their camera file")
    else:
        print(f"use it with a camera file holding disparity_gradient: [{total[0]:.4f}, {total[1]:.4f}] (--camera-file)")
    return 0


def _board_depth_pairs(recording: Path, args: argparse.Namespace, cal: Any) -> tuple[Any, Any]:
    """(measured, true) depth at the board's inner corners, true from the board pose (solvePnP)."""
    import cv2
    import numpy as np

    from .geometry import apply_depth_model

    cols, rows = (int(v) for v in args.board.lower().split("x"))
    obj = cal.board_points(cols, rows, args.square)
    measured, true = [], []
    source = _recording_config(recording, args.set or []).build_source()
    try:
        for f in map(apply_depth_model, source.frames()):
            corners = cal.detect_board(f.gray, cols, rows)
            if corners is None:
                continue
            cam = f.camera
            dist = np.asarray(cam.distortion) if cam.has_distortion else None
            ok, rvec, tvec = cv2.solvePnP(obj, corners, cam.K, dist)
            if not ok:
                continue
            p = (cv2.Rodrigues(rvec)[0] @ obj.T.astype(np.float64) + tvec).T
            uv = np.rint(corners.reshape(-1, 2)).astype(int)
            z = f.depth_m[uv[:, 1], uv[:, 0]]
            good = z > 0
            measured += list(z[good])
            true += list(p[good, 2])
    finally:
        source.close()
    if not measured:
        raise SlamkitError(f"no {cols}x{rows} board found in {recording} with depth at its corners")
    return np.asarray(measured, np.float64), np.asarray(true, np.float64)


def cmd_measure(args: argparse.Namespace) -> int:
    from .measure import measure

    for line in measure(Path(args.run_dir), args.length, args.pixels, args.area, args.study):
        print(line)
    return 0


def cmd_plugins(args: argparse.Namespace) -> int:
    from .registry import KINDS, PluginCatalog

    catalog = PluginCatalog()
    infos = catalog.all()
    if args.kind:
        if args.kind not in KINDS:
            from .registry import unknown_message

            raise SlamkitError(unknown_message("plugin kind", args.kind, KINDS))
        infos = [i for i in infos if i.kind == args.kind]
    if args.json:
        print(json.dumps([i.describe() for i in infos], indent=2))
        return 0
    for kind in KINDS:
        group = [i for i in infos if i.kind == kind]
        if not group:
            continue
        print(f"{kind}:")
        for info in group:
            d = info.describe()
            print(f"  {info.name:<24} {d['description']}  [{info.origin}]")
            for fname, f in d["config"].items():
                default = "required" if f["required"] else f"= {f['default']!r}"
                print(f"      {fname}: {f['type']} {default}")
    return 0



def _motion_calibration(casub: Any, name: str, help: str, frames: int, key: str) -> argparse.ArgumentParser:
    """A `calibrate` subcommand measuring a sensor property from a moving recording's own frames."""
    p: argparse.ArgumentParser = casub.add_parser(name, help=help)
    p.add_argument("recording")
    p.add_argument("--frames", type=int, default=frames, help="first frames to use")
    p.add_argument("--camera-file", help=f"write {key} into this camera file (RECORDING/camera.yaml is the TUM "
                   "folder's own)")
    p.add_argument("--config", "-c", help="pipeline YAML for the feature, matcher, estimator and registration stages")
    p.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", help="config overrides")
    p.set_defaults(func=cmd_calibrate)
    return p


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="slamkit", description="RGB-D mapping without odometry.")
    p.add_argument("--version", action="store_true", help="print versions (and check native libraries load)")
    p.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    sub = p.add_subparsers(dest="command")

    r = sub.add_parser("run", help="run the pipeline on a recording (default: the built-in sample)")
    r.add_argument("recording", nargs="?", help="TUM-layout folder (or another recording a source accepts)")
    r.add_argument("--config", "-c", help="pipeline YAML (defaults fill what it omits)")
    r.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", help="override a config value")
    r.add_argument("--output", "-o", help="output folder (default: runs/<timestamp>)")
    r.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)

    rec = sub.add_parser("record", help="write a recording (or a rendered synthetic scene) as a TUM folder")
    rec.add_argument("recording", nargs="?", help="input recording (omit with --set source.type=synthetic)")
    rec.add_argument("--out", required=True, help="output: FILE.mcap, or a folder (TUM layout)")
    rec.add_argument("--color-format", choices=["jpeg", "png"], default="jpeg", help="MCAP colour encoding")
    rec.add_argument("--depth-format", choices=["png", "raw"], default="png", help="MCAP depth: 16-bit PNG or 16UC1")
    rec.add_argument("--config", "-c", help="pipeline YAML whose source section is used")
    rec.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", help="override a source value")
    rec.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    rec.set_defaults(func=cmd_record)

    ev = sub.add_parser("eval", help="ATE and RPE of a TUM trajectory against ground truth (evo)")
    ev.add_argument("estimate", help="estimated trajectory (TUM format)")
    ev.add_argument("groundtruth", help="ground-truth trajectory (TUM format)")
    ev.add_argument("--max-dt", type=float, default=0.02, help="timestamp association tolerance (s); TUM: 0.02")
    ev.add_argument("--sim3", action="store_true", help="align with scale (monocular-style)")
    ev.add_argument("--offset", type=float, default=0.0,
                    help="seconds added to the estimate's stamps before association (TUM evaluate_ate.py --offset)")
    ev.add_argument("--scan-offset", type=float, metavar="MAX_S", default=0.0,
                    help="also print the ATE with the stamps shifted by -MAX_S..MAX_S in 5 ms steps: where it is "
                         "lowest tells the lag between the camera's and the ground truth's clocks")
    ev.add_argument("--json", action="store_true", help="machine-readable output")
    ev.set_defaults(func=cmd_eval)

    co = sub.add_parser("compare", help="run variants side by side on recordings; tables, plots and a report")
    co.add_argument("recordings", nargs="*", help="recordings (default: the built-in sample)")
    co.add_argument("--config", "-c", help="base pipeline YAML")
    co.add_argument("--vary", action="append", metavar="KEY=V1,V2", help="one axis of variants (product of all)")
    co.add_argument("--study", help="YAML file of named variants (see configs/studies/)")
    co.add_argument("--repeat", type=int, default=1, help="runs per variant and recording")
    co.add_argument("--jobs", "-j", type=int, default=1, help="parallel processes")
    co.add_argument("--output", "-o", required=True, help="output folder (rerun with the same one to resume)")
    co.set_defaults(func=cmd_compare)

    be = sub.add_parser("bench", help="frames per second, ms per stage, ATE and memory of configs on recordings")
    be.add_argument("recordings", nargs="*", help="recordings (default: the built-in sample)")
    be.add_argument("--config", "-c", action="append", help="pipeline YAML (repeat for several rows)")
    be.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", help="override for every row")
    be.set_defaults(func=cmd_bench)

    ca = sub.add_parser("calibrate", help="camera intrinsics, depth correction, colour-depth registration check, depth latency, "
                         "disparity gradient")
    casub = ca.add_subparsers(dest="what", required=True)
    ci = casub.add_parser("intrinsics", help="intrinsics and distortion from checkerboard or ChArUco images (colour or IR)")
    ci.add_argument("images", nargs="+")
    ci.add_argument("--board", required=True, help="checkerboard inner corners COLSxROWS (9x6), or charuco:SQUARESxSQUARES")
    ci.add_argument("--marker", type=float, help="ChArUco marker side in metres")
    ci.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco ArUco dictionary")
    ci.add_argument("--square", type=float, required=True, help="square size in metres")
    ci.add_argument("--out", default="camera.yaml", help="camera file to write")
    ci.add_argument("--depth-scale", type=float, default=1000.0, help="raw depth units per metre of the sensor")
    ci.add_argument("--no-distortion", action="store_true", help="fit a pure pinhole")
    ci.set_defaults(func=cmd_calibrate)
    cd = casub.add_parser("depth", help="fit a depth correction (the thesis's S/MinD and polynomials)")
    cd.add_argument("recording", nargs="?", help="RGB-D frames of a checkerboard at several distances")
    cd.add_argument("--table", help="two columns: measured true (metres)")
    cd.add_argument("--board", default="9x6")
    cd.add_argument("--square", type=float, default=0.025)
    cd.add_argument("--max-degree", type=int, default=3)
    cd.add_argument("--degree", type=int, help="force this polynomial degree")
    cd.add_argument("--camera-file", help="write the fit into this camera file")
    cd.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", help="source options")
    cd.set_defaults(func=cmd_calibrate)
    cr = casub.add_parser("registration", help="how well depth edges align with colour edges (pixels)")
    cr.add_argument("recording")
    cr.add_argument("--frames", type=int, default=5, help="frames to measure")
    cr.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", help="source options (e.g. source.camera=FILE)")
    cr.set_defaults(func=cmd_calibrate)
    cl = _motion_calibration(casub, "latency", "the depth stream's latency relative to colour, from a moving recording",
                             150, "depth_latency_s")
    cl.add_argument("--step", type=int, default=2, help="colour rotations between frames this far apart")
    cdp = _motion_calibration(casub, "disparity", "a structured-light depth sensor's disparity gradient across the "
                              "image, from a turning recording (no ground truth)", 300, "disparity_gradient")
    cdp.add_argument("--gap", type=int, default=6, help="compare the motions between frames this far apart")

    rp = sub.add_parser("relpose", help="rotation angle, axis and translation between two frames of a recording")
    rp.add_argument("recording")
    rp.add_argument("frame_a", type=int)
    rp.add_argument("frame_b", type=int)
    rp.add_argument("--config", "-c", help="pipeline YAML for the registration stages")
    rp.add_argument("--set", "-s", action="append", metavar="KEY=VALUE")
    rp.set_defaults(func=cmd_relpose)

    me = sub.add_parser("measure", help="lengths and areas on a run's map (the thesis's map accuracy)")
    me.add_argument("run_dir", help="a run folder written by `slamkit run`")
    me.add_argument("--length", nargs=2, metavar="X,Y,Z", help="distance between two world points (metres)")
    me.add_argument("--pixels", nargs=3, metavar=("FRAME", "U1,V1", "U2,V2"),
                    help="distance between two pixels of a frame (by index), lifted with its depth")
    me.add_argument("--area", nargs="+", metavar="COL,ROW", help="area of a polygon given in floorplan.png pixels")
    me.add_argument("--study", help="YAML file of real lengths/areas: per-object and overall accuracy (the thesis's)")
    me.set_defaults(func=cmd_measure)

    sy = sub.add_parser("synth", help="render the synthetic scene to a recording (FILE.mcap or a TUM folder)")
    sy.add_argument("--out", required=True, help="output: FILE.mcap, or a folder (TUM layout)")
    sy.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", help="synthetic source options (n_frames, path...)")
    sy.add_argument("--color-format", choices=["jpeg", "png"], default="jpeg")
    sy.add_argument("--depth-format", choices=["png", "raw"], default="png")
    sy.add_argument("--quiet", "-q", action="store_true")
    sy.set_defaults(func=cmd_record, recording=None, config=None, synthetic=True)

    pl = sub.add_parser("plugins", help="list the installed plugins and their config fields")
    pl.add_argument("--kind", help="only this kind (source, features, registration, ...)")
    pl.add_argument("--json", action="store_true", help="machine-readable output")
    pl.set_defaults(func=cmd_plugins)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.version:
            print(_version_text())
            return 0
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_USER
        return int(args.func(args))
    except SlamkitError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"slamkit: error: {exc}", file=sys.stderr)
        return EXIT_USER
    except KeyboardInterrupt:
        print("slamkit: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
