"""ICP variants behind one interface: the thesis's family (random points, matched points, k-d tree, IRLS),
point-to-plane, and adapters over small-gicp, KISS-ICP and OpenCV's RGB-D odometry."""

from __future__ import annotations

from slamkit.plugin import PluginRegistry, hookimpl

from .dense import PointToPlane, PointToPointKdTree, PointToPointMatched, PointToPointRandom
from .gicp import SmallGicp
from .irls import Irls
from .kiss import KissIcp
from .rgbd_odometry import RgbdOdometry

VARIANTS = (PointToPointRandom, PointToPointMatched, PointToPointKdTree, Irls, PointToPlane, SmallGicp, KissIcp, RgbdOdometry)


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    for cls in VARIANTS:
        registry.add(cls)
