"""Errors of the box_grasping package (paper 002).

Input validators raise ``ValueError`` (a ``CloudError`` for point clouds) naming the bad
argument; ``BoxGraspingError`` is the base of every error the package raises itself.
"""


class BoxGraspingError(Exception):
    """Base class for errors of the MVBB decomposition, the box planner and the expert tree."""


class CloudError(BoxGraspingError, ValueError):
    """A point cloud argument is unusable (wrong shape, no finite points, too few points)."""


class NotFittedError(BoxGraspingError, ValueError):
    """A model was queried before `fit` (or `load`)."""
