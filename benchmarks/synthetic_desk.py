#!/usr/bin/env python3
"""Render the hard synthetic desk into a TUM-layout folder, for the benchmarks to run beside the real excerpts.

    python benchmarks/synthetic_desk.py /tmp/synthetic_desk
    python benchmarks/synthetic_desk.py --sharp /tmp/synthetic_desk_sharp    # no blur, no rolling shutter

The desk path (`source.path=desk`: an orbit at hand-held speed around a cluttered desk and back to the start, as
fast as TUM's fr1/desk) at 640x480, with what makes a real Kinect hard: colour blurred over a 30 ms exposure and
depth read with a 1/30 s rolling shutter (the camera file says so, as a Kinect's does). A folder that is already
complete is kept (rendering takes several minutes).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from slamkit.testing import make_tum_folder

DESK = ["source.path=desk", "source.width=640", "source.height=480", "source.n_frames=424"]
KINECT = ["source.exposure_s=0.03", "source.depth_readout_s=0.0333"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="the folder to write")
    ap.add_argument("--sharp", action="store_true", help="without the blur and the rolling shutter")
    args = ap.parse_args()
    if (args.out / "groundtruth.txt").exists():
        print(f"{args.out}: already rendered")
        return 0
    make_tum_folder(args.out, DESK if args.sharp else [*DESK, *KINECT])
    print(f"{args.out}: {len(list((args.out / 'rgb').iterdir()))} frames")
    return 0


if __name__ == "__main__":
    sys.exit(main())
