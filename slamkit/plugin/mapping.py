"""For a place recognizer or a keyframe policy: bag-of-words vocabularies and vectors, and the rotation angle
between two poses."""

from __future__ import annotations

from ..core.geometry import rotation_angle_deg
from ..core.vocabulary import Vocabulary, bow_vector

__all__ = ["Vocabulary", "bow_vector", "rotation_angle_deg"]
