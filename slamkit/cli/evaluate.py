"""``slamkit eval``: ATE and RPE of a TUM trajectory against ground truth (evo)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from ..core.errors import DataError
from ..core.evaluation import MAX_SCAN_OFFSET_S, evaluate, scan_time_offset
from ..io.trajectory import read_tum


def register(sub: Any) -> None:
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
    ev.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    t_est, T_est = read_tum(Path(args.estimate))
    t_gt, T_gt = read_tum(Path(args.groundtruth))
    if not math.isfinite(args.offset):
        raise DataError(f"--offset {args.offset}: not a number of seconds")
    if args.scan_offset and not (math.isfinite(args.scan_offset) and 0 < args.scan_offset <= MAX_SCAN_OFFSET_S):
        raise DataError(f"--scan-offset {args.scan_offset}: the range must be positive and at most {MAX_SCAN_OFFSET_S} s "
                        "(a sensor's latency is milliseconds; a larger lag means the clocks differ: use --offset)")
    t_est = t_est + args.offset
    result = evaluate(t_est, T_est, t_gt, T_gt, max_dt=args.max_dt, with_scale=args.sim3)
    result["offset_s"] = args.offset
    scan: list[tuple[float, float]] = []
    if args.scan_offset:  # 0: no scan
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
            print(f"RPE {key.replace('_', ' ')}: {s['error']}")
            continue
        scale, unit = (100.0, "cm") if key.endswith("_m") else (1.0, "deg")
        print(f"RPE {key.replace('_', ' ')}: RMSE {s['rmse'] * scale:.3f} {unit}, median {s['median'] * scale:.3f} {unit}")
    if scan:
        best = min(scan, key=lambda oe: oe[1])
        print("ATE RMSE (cm) with the estimate's stamps shifted (s): " + ", ".join(f"{o:+.3f}: {e * 100:.2f}" for o, e in scan))
        print(f"lowest at {best[0]:+.3f} s ({best[1] * 100:.2f} cm): a sensor-latency diagnostic; the ATE above "
              f"(offset {args.offset:+.3f} s) is the score")
    return 0
