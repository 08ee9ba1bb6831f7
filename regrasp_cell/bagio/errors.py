"""Errors of the bag codec."""


class BagError(Exception):
    """Base class of bag codec errors."""


class BagWriteError(BagError):
    """A bag or campaign could not be written as asked."""


class BagReadError(BagError):
    """A bag could not be read (missing, corrupt or truncated)."""


class BagBoundaryError(BagError, ValueError):
    """A campaign, trial or index path leads outside the bag root or its campaign folder."""


class BagStorageError(BagWriteError):
    """The storage refused a write (EPERM, ENOSPC, a read-only folder): the campaign stops being
    recorded until asked for again; what was written before stays as it is."""

    def __init__(self, campaign: str, path: str, strerror: str) -> None:
        super().__init__(f"cannot write {path}: {strerror}")
        self.campaign = campaign
        self.path = path
        self.strerror = strerror
