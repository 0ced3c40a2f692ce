"""``slamkit calibrate``: camera intrinsics, the thesis's depth correction, the colour-depth registration check,
the depth stream's latency and a structured-light sensor's disparity gradient."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from ..core.camera import camera_to_dict
from ..core.errors import SlamkitError, SourceError
from ..core.text import read_yaml
from ..core.types import CameraModel, RGBDFrame
from ..frontend.latency import estimate_latency_of
from ..io.camera_files import write_camera_key
from ..tools import calibration as cal
from ..tools.disparity import estimate_disparity_gradient
from ._common import EXIT_FAILED, add_config_options, open_session, require


def register(sub: Any) -> None:
    ca = sub.add_parser("calibrate", help="camera intrinsics, depth correction, colour-depth registration check, "
                        "depth latency, disparity gradient")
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
    ci.set_defaults(func=intrinsics)
    cd = casub.add_parser("depth", help="fit a depth correction (the thesis's S/MinD and polynomials)")
    cd.add_argument("recording", nargs="?", help="RGB-D frames of a checkerboard at several distances")
    cd.add_argument("--table", help="two columns: measured true (metres)")
    cd.add_argument("--board", default="9x6")
    cd.add_argument("--square", type=float, default=0.025)
    cd.add_argument("--max-degree", type=int, default=3)
    cd.add_argument("--degree", type=int, help="force this polynomial degree")
    cd.add_argument("--camera-file", help="write the fit into this camera file")
    cd.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", default=[], help="source options")
    cd.set_defaults(func=depth)
    cr = casub.add_parser("registration", help="how well depth edges align with colour edges (pixels)")
    cr.add_argument("recording")
    cr.add_argument("--frames", type=int, default=5, help="frames to measure")
    cr.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", default=[],
                    help="source options (e.g. source.camera=FILE)")
    cr.set_defaults(func=registration)
    cl = _motion_calibration(casub, "latency", "the depth stream's latency relative to colour, from a moving recording",
                             150, "depth_latency_s")
    cl.add_argument("--step", type=int, default=2, help="colour rotations between frames this far apart")
    cl.set_defaults(func=latency)
    cdp = _motion_calibration(casub, "disparity", "a structured-light depth sensor's disparity gradient across the "
                              "image, from a turning recording (no ground truth)", 300, "disparity_gradient")
    cdp.add_argument("--gap", type=int, default=6, help="compare the motions between frames this far apart")
    cdp.set_defaults(func=disparity)


def _motion_calibration(casub: Any, name: str, help: str, frames: int, key: str) -> argparse.ArgumentParser:
    """A `calibrate` subcommand measuring a sensor property from a moving recording's own frames."""
    p: argparse.ArgumentParser = casub.add_parser(name, help=help)
    p.add_argument("recording")
    p.add_argument("--frames", type=int, default=frames, help="first frames to use")
    p.add_argument("--camera-file", help=f"write {key} into this camera file (RECORDING/camera.yaml is the TUM "
                   "folder's own)")
    add_config_options(p, "pipeline YAML for the feature, matcher, estimator and registration stages")
    return p


def _board(spec: str, marker: float | None, square: float, dictionary: str) -> tuple[int, int, cal.Charuco | None]:
    try:
        if spec.lower().startswith("charuco:"):
            cols, rows = (int(v) for v in spec.split(":", 1)[1].split("x"))
            if not (3 <= cols <= 100 and 3 <= rows <= 100):
                raise ValueError(spec)
            require(marker is not None, "a ChArUco board needs --marker METRES (the marker side)")
            assert marker is not None
            return cols, rows, cal.Charuco(cols, rows, square, marker, dictionary)
        cols, rows = (int(v) for v in spec.lower().split("x"))
        if not (2 <= cols <= 100 and 2 <= rows <= 100):
            raise ValueError(spec)
        return cols, rows, None
    except ValueError:
        raise SlamkitError(f"--board {spec!r}: expected COLSxROWS inner corners, 2 to 100 each (9x6), or "
                           "charuco:SQUARESxSQUARES, 3 to 100 each (charuco:5x7)") from None


def intrinsics(args: argparse.Namespace) -> int:
    cols, rows, charuco = _board(args.board, args.marker, args.square, args.dictionary)
    images = {}
    for p in args.images:
        img = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise SourceError(f"{p}: missing or not a readable image")
        images[p] = np.asarray(img, np.uint8)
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


def depth(args: argparse.Namespace) -> int:
    if args.table:
        measured, true = cal.load_table(Path(args.table))
    elif args.recording:
        cols, rows, _ = _board(args.board, None, args.square, "")
        measured, true = cal.board_depth_pairs(open_session(args.recording, args).frames(), cols, rows, args.square)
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
        data = read_yaml(path, "camera file", SlamkitError) if path.exists() else {}
        if not isinstance(data, dict):
            raise SlamkitError(f"camera file {path}: expected a mapping of camera values")
        data["depth_correction"] = fit.as_dict()
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        print(f"wrote depth_correction into {path}; apply it with "
              f"preprocess: [{{type: depth_correction, camera_file: {path}}}]")
    return 0


def registration(args: argparse.Namespace) -> int:
    frames = open_session(args.recording, args).frames_by_index(list(range(args.frames)))
    vals = [cal.edge_alignment_px(f.gray, f.depth_m) for f in frames]
    px = float(np.median([v[0] for v in vals]))
    dx, dy = (int(np.median([v[2][k] for v in vals])) for k in (0, 1))
    verdict = "good" if px <= 1.5 else "check the extrinsics or the depth registration" if px > 3 else "fair"
    print(f"depth edges sit {px:.1f} px from the colour edges (median over {len(frames)} frames; best shift "
          f"dx {dx:+d}, dy {dy:+d} px): {verdict}")
    return 0


def _raw_frames(args: argparse.Namespace, cameras: list[CameraModel]) -> Iterator[RGBDFrame]:
    """The recording's first ``--frames`` frames as the sensor gave them; the first one's camera goes into
    ``cameras`` (for a camera file written from scratch, and the calibration it already has)."""
    for f in open_session(args.recording, args).frames(args.frames, depth_model=False):
        if not cameras:
            cameras.append(f.camera)
        yield f


def latency(args: argparse.Namespace) -> int:
    """The depth stream's latency relative to colour, from the first frames of a recording."""
    registrar = open_session(args.recording, args).registrar()
    cameras: list[CameraModel] = []
    try:
        est = estimate_latency_of(registrar, _raw_frames(args, cameras), step=args.step)
    finally:
        registrar.close()
    print(est.line())
    if not est.determined:
        print("not determined: the colour and depth motions fit about equally well over a wide range of latencies "
              "(too little rotation, or too few frames); record a turning motion or use more --frames")
        return EXIT_FAILED
    print(f"depth images were taken {est.latency_s * 1000:.1f} ms before their stamps, relative to the colour images; "
          f"use it with --set source.depth_latency_s={est.latency_s:.4f}")
    if args.camera_file:
        path = write_camera_key(Path(args.camera_file), "depth_latency_s", round(est.latency_s, 4), cameras[0])
        print(f"wrote depth_latency_s into {path}: the TUM and MCAP sources use it when it is their camera file")
    return 0


def disparity(args: argparse.Namespace) -> int:
    """The depth sensor's disparity gradient, from the first frames of a recording (ICP against the colour's PnP)."""
    registrar = open_session(args.recording, args).registrar()
    st = registrar.stages
    require(st.features is not None and st.matcher is not None and st.estimator is not None
            and st.registration is not None,
            "calibrate disparity needs features, a matcher, an estimator and a registration stage")
    assert st.features is not None and st.matcher is not None and st.estimator is not None and st.registration is not None
    cameras: list[CameraModel] = []
    frames = (registrar.preprocess(f) for f in _raw_frames(args, cameras))
    est = estimate_disparity_gradient(frames, st.features, st.matcher, st.estimator, st.registration, gap=args.gap)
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
        return EXIT_FAILED
    if args.camera_file:
        path = write_camera_key(Path(args.camera_file), "disparity_gradient", [round(total[0], 4), round(total[1], 4)],
                                cameras[0])
        print(f"wrote disparity_gradient into {path}: every source applies it when it is their camera file")
    else:
        print(f"use it with a camera file holding disparity_gradient: [{total[0]:.4f}, {total[1]:.4f}] (--camera-file)")
    return 0
