"""Mapping: the keyframe store (:mod:`~slamkit.mapping.keyframe_store`), the pose graph with its segments
(:mod:`~slamkit.mapping.graph`), the fused map and floor plan, and the mapper that builds them from the tracker's
frame results (:mod:`~slamkit.mapping.mapper`). Writes no files: :mod:`slamkit.io.outputs` does."""
