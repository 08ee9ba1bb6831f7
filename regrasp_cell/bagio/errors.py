"""Errors of the bag codec."""


class BagError(Exception):
    """Base class of bag codec errors."""


class BagWriteError(BagError):
    """A bag or campaign could not be written as asked."""


class BagReadError(BagError):
    """A bag could not be read (missing, corrupt or truncated)."""


class BagBoundaryError(BagError, ValueError):
    """A campaign, trial or index path leads outside the bag root or its campaign folder."""
