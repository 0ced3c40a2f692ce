"""Core values: the types passed between stages, errors, geometry, camera and sensor models, trajectory metrics.

The bottom layer: it imports nothing else of slamkit, and everything else may import it.
"""
