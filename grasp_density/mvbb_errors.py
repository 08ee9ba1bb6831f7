"""Errors of the box-decomposition grasp planner (paper 002)."""


class MVBBError(Exception):
    """Base class for errors of the MVBB decomposition and box planner."""


class CloudError(MVBBError, ValueError):
    """A point cloud argument is unusable (wrong shape, no finite points, too few points)."""


class NotFittedError(MVBBError, ValueError):
    """A model was queried before `fit` (or `load`)."""
