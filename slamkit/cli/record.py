"""``slamkit record`` and ``slamkit synth``: any source (or the synthetic scene) written as MCAP or a TUM folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..core.errors import OutputError
from ..core.types import UnreadableFrame, readable
from ..io.files import replacing
from ..io.mcap_format import write_mcap
from ..io.tum_folder import write_tum_folder
from ..session.calibration import latency_line, with_estimated_latency
from ._common import add_config_options, open_session, require


def register(sub: Any) -> None:
    rec = sub.add_parser("record", help="write a recording (or a rendered synthetic scene) as MCAP or a TUM folder")
    rec.add_argument("recording", nargs="?", help="input recording (omit with --set source.type=synthetic)")
    rec.add_argument("--out", required=True, help="output: FILE.mcap, or a folder (TUM layout)")
    _formats(rec)
    add_config_options(rec, "pipeline YAML whose source section is used")
    rec.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    rec.set_defaults(func=main)

    sy = sub.add_parser("synth", help="render the synthetic scene to a recording (FILE.mcap or a TUM folder)")
    sy.add_argument("--out", required=True, help="output: FILE.mcap, or a folder (TUM layout)")
    sy.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", default=[],
                    help="synthetic source options (n_frames, path...)")
    _formats(sy)
    sy.add_argument("--quiet", "-q", action="store_true")
    sy.set_defaults(func=main, recording=None, config=None, synthetic=True)


def _formats(p: argparse.ArgumentParser) -> None:
    p.add_argument("--color-format", choices=["jpeg", "png"], default="jpeg", help="MCAP colour encoding")
    p.add_argument("--depth-format", choices=["png", "raw"], default="raw",
                   help="MCAP depth: 16UC1 in the file's zstd chunks (default: smaller and faster to read than PNG, "
                        "docs/benchmarks/decoders.md) or 16-bit PNG")


def main(args: argparse.Namespace) -> int:
    if getattr(args, "synthetic", False):
        args.set = ["source.type=synthetic", *args.set]
    require(args.recording is not None or any(o.startswith("source.type=") for o in args.set),
            "record needs a RECORDING or --set source.type=NAME (see `slamkit plugins --kind source`)")
    session = open_session(args.recording, args)
    out = _output(Path(args.out), Path(args.recording) if args.recording else None)
    source = session.source()
    skipped: list[UnreadableFrame] = []
    try:
        _, source, calibration = with_estimated_latency(session.config, source, None if args.quiet else print)
        if calibration is not None and not args.quiet:  # (paired as a run would: the recording says it)
            print(latency_line(calibration["depth_latency"]))
        from tqdm import tqdm

        frames = tqdm(readable(source.frames(), skipped), total=len(source) or None, unit="frame", file=sys.stderr,
                      leave=False, disable=args.quiet)
        if out.suffix.lower() == ".mcap":
            with replacing(out) as tmp:  # a failed recording leaves no half-written file
                n = write_mcap(frames, tmp, source.ground_truth(), color_format=args.color_format,
                               depth_format=args.depth_format, source_name=session.source_name,
                               depth_latency_s=source.known_depth_latency()).frames
        else:
            n = write_tum_folder(frames, out, source.ground_truth(), depth_latency_s=source.known_depth_latency())
    except OSError as exc:
        raise OutputError(f"{out} cannot be written ({exc.strerror or exc})") from None
    finally:
        source.close()
    print(f"wrote {n} frames to {args.out}")
    for f in skipped:
        print(f"left out frame {f.index}: {f.reason}")
    return 0


def _output(out: Path, recording: Path | None) -> Path:
    """Where a recording may be written: not over its input, and in a folder that exists."""
    if recording is not None:
        src, dst = recording.resolve(), out.resolve()
        if dst == src or src in dst.parents:
            raise OutputError(f"--out {out} would write into the recording it reads ({recording}); choose another --out")
    if not out.parent.is_dir():
        raise OutputError(f"--out {out}: the folder {out.parent} does not exist")
    return out
