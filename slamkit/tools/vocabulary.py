"""``slamkit vocabulary build``: a bag-of-words vocabulary from recordings, with the pipeline's own features."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .._version import __version__
from ..contract.stages import FeatureExtractor
from ..core.errors import ConfigError
from ..core.vocabulary import Vocabulary
from ..session.session import Session

__all__ = ["build_vocabulary"]


def build_vocabulary(sessions: Sequence[Session], words: int, every: int = 5, frames: int | None = None,
                     seed: int = 0, log: Callable[[str], None] = lambda line: None) -> Vocabulary:
    """k-means words over the descriptors of every ``every``-th frame (at most ``frames`` per recording) of each
    session, with the features its configuration extracts."""
    if words < 2 or every < 1:
        raise ConfigError("--words must be 2 or more and --every 1 or more")
    descriptors: list[Any] = []
    binary, name = False, ""
    for session in sessions:
        extractor = session.config.build("features", FeatureExtractor)
        if extractor is None:
            raise ConfigError("the configuration has no features stage: nothing to build words from")
        name = type(extractor).name
        n = 0
        for frame in itertools.islice(session.frames(), 0, None, every):
            f = extractor.extract(frame)
            binary = f.binary
            descriptors.append(f.descriptors)
            n += 1
            if frames is not None and n >= frames:
                break
        log(f"{session.recording.name if session.recording else 'recording'}: {n} frames")
    meta = {"features": name, "built_by": f"slamkit {__version__}", "seed": seed,
            "recordings": [str(s.recording.path) if s.recording and s.recording.path else "configured source"
                           for s in sessions]}
    return Vocabulary.build(descriptors, binary, words, seed, meta)


def write_vocabulary(vocab: Vocabulary, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    vocab.save(out)
