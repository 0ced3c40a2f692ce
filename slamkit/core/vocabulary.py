"""A visual vocabulary for bag-of-words place recognition: k-means words over feature descriptors, with the
inverse document frequency of each word in the images it was built from (Sivic and Zisserman 2003; the L1 score of
Nister and Stewenius 2006, as DBoW2 uses it).

A vocabulary is an ``.npz`` file: ``words`` (K x D), ``idf`` (K), and ``meta`` (JSON: the descriptor kind, its
size, what it was built from). Binary descriptors (ORB) are unpacked to bits, so that a word is a point of the
bits' space and assignment is a nearest-word search there (equal to the Hamming distance to binary words).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError, DataError

__all__ = ["Vocabulary", "bow_vector"]

F32 = NDArray[np.float32]


def _as_float(descriptors: NDArray[Any], binary: bool) -> F32:
    if binary:
        return np.unpackbits(np.asarray(descriptors, np.uint8), axis=1).astype(np.float32)
    return np.asarray(descriptors, np.float32)


@dataclass(frozen=True, eq=False)
class Vocabulary:
    words: F32  # K x D (bits for a binary descriptor)
    idf: F32  # K
    binary: bool
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def size(self) -> int:
        return len(self.words)

    @property
    def descriptor_size(self) -> int:
        """Bytes of a binary descriptor, values of a float one."""
        return int(self.words.shape[1] // 8 if self.binary else self.words.shape[1])

    @classmethod
    def build(cls, descriptors: list[NDArray[Any]], binary: bool, words: int, seed: int = 0,
              meta: dict[str, Any] | None = None) -> Vocabulary:
        """k-means (OpenCV, k-means++) over every image's descriptors, and each word's idf over those images."""
        data = np.concatenate([_as_float(d, binary) for d in descriptors if len(d)])
        if len(data) < words:
            raise DataError(f"{len(data)} descriptors cannot make {words} words: give more frames or fewer --words")
        cv2.setRNGSeed(seed)
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 25, 1e-3)
        _, _, centers = cv2.kmeans(data, words, None, criteria, 2, cv2.KMEANS_PP_CENTERS)
        vocab = cls(np.asarray(centers, np.float32), np.ones(words, np.float32), binary, dict(meta or {}))
        seen = np.zeros(words)
        for d in descriptors:
            if len(d):
                seen[np.unique(vocab.assign(d))] += 1
        idf = np.log(len(descriptors) / np.maximum(seen, 1.0)).astype(np.float32)
        return cls(vocab.words, idf, binary, {**vocab.meta, "images": len(descriptors), "descriptors": len(data)})

    def assign(self, descriptors: NDArray[Any]) -> NDArray[np.intp]:
        """The nearest word of each descriptor (squared distances through one matrix product)."""
        x = _as_float(descriptors, self.binary)
        d2 = (x * x).sum(1)[:, None] - 2.0 * x @ self.words.T + (self.words * self.words).sum(1)[None, :]
        return np.asarray(np.argmin(d2, axis=1), np.intp)

    def save(self, path: Path) -> None:
        meta = {**self.meta, "binary": self.binary, "words": self.size, "descriptor_size": self.descriptor_size}
        with open(path, "wb") as fh:
            np.savez_compressed(fh, words=self.words.astype(np.float16), idf=self.idf, meta=json.dumps(meta))

    @classmethod
    def load(cls, path: Path) -> Vocabulary:
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                return cls(z["words"].astype(np.float32), z["idf"].astype(np.float32), bool(meta["binary"]), meta)
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such vocabulary (slamkit vocabulary build makes one)") from None
        except (OSError, ValueError, KeyError) as exc:
            raise ConfigError(f"{path}: not a slamkit vocabulary ({exc})") from None


def bow_vector(vocab: Vocabulary, descriptors: NDArray[Any]) -> F32:
    """The image's L1-normalized tf-idf bag of words, dense (K values): two images score
    ``np.minimum(a, b).sum()`` in [0, 1] (DBoW2's L1 score, 1 - |a - b|_1 / 2)."""
    v = np.zeros(vocab.size, np.float32)
    if len(descriptors):
        np.add.at(v, vocab.assign(descriptors), 1.0)
        v *= vocab.idf
        total = float(v.sum())
        if total > 0:
            v /= total
    return v
