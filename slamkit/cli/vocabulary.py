"""``slamkit vocabulary build``: the words of bag-of-words place recognition (``loop_closure.type: bow``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..tools.vocabulary import build_vocabulary, write_vocabulary
from ._common import EXIT_OK, add_config_options, open_session, say


def register(sub: Any) -> None:
    v = sub.add_parser("vocabulary", help="build a bag-of-words vocabulary for place recognition")
    vs = v.add_subparsers(dest="action", required=True)
    b = vs.add_parser("build", help="k-means words over recordings' descriptors (the pipeline's features)")
    b.add_argument("recordings", nargs="*", help="recordings (none: the config's source, or the built-in sample)")
    add_config_options(b, "pipeline YAML whose features stage gives the descriptors")
    b.add_argument("--words", type=int, default=1000, help="number of words (default 1000)")
    b.add_argument("--every", type=int, default=5, help="use every n-th frame (default 5)")
    b.add_argument("--frames", type=int, default=None, help="at most this many frames per recording")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--out", "-o", required=True, help="the vocabulary file (.npz)")
    b.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    paths = args.recordings or [None]
    sessions = [open_session(p, args, default_sample=args.config is None) for p in paths]
    vocab = build_vocabulary(sessions, args.words, args.every, args.frames, args.seed, say)
    write_vocabulary(vocab, Path(args.out))
    say(f"{args.out}: {vocab.size} words over {vocab.meta['descriptors']} descriptors of {vocab.meta['images']} "
        f"images ({vocab.meta['features']}); use it with --set loop_closure.type=bow "
        f"--set loop_closure.vocabulary={args.out}")
    return EXIT_OK
