"""Mapping: the keyframe store (``keyframe_store``), the pose graph with its segments
(``graph``), the fused map and floor plan, and the mapper that builds them from the tracker's
frame results (``mapper``). Writes no files: ``slamkit.session.outputs`` does."""
