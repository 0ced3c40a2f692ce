"""The vocabularies slamkit ships (plugins/slamkit_plugins/mapping/vocabularies/{sift,orb}.npz): k-means words over the
descriptors of synthetic scenes the project renders itself, seeds 1-4 (seed 0, the tests' and the sample's scene,
and the real sequences stay unseen), hand-held sweeps and loops, with the default pipeline's SIFT and with ORB.

    python benchmarks/vocabularies.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import slamkit
from slamkit.tools.vocabulary import build_vocabulary

OUT = Path(__file__).resolve().parents[1] / "plugins" / "slamkit_plugins" / "mapping" / "vocabularies"
SCENES = [[f"source.seed={seed}", f"source.path={path}", "source.n_frames=90", "source.turns=1.0"]
          for seed in (1, 2, 3, 4) for path in ("sweep", "loop")]


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, features, words in (("sift", [], 1000), ("orb", ["features.type=orb"], 500)):
        t0 = time.perf_counter()
        sessions = [slamkit.Session.open(slamkit.open_recording(overrides=["source.type=synthetic", *scene]),
                                         overrides=features) for scene in SCENES]
        vocab = build_vocabulary(sessions, words, every=6, frames=15, log=print)
        vocab.save(OUT / f"{name}.npz")
        size = (OUT / f"{name}.npz").stat().st_size / 1024
        print(f"{name}: {vocab.size} words from {vocab.meta['descriptors']} descriptors of {vocab.meta['images']} "
              f"images, {size:.0f} KB, {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
