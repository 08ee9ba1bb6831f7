"""The bag root as a boundary: every campaign folder, trial folder and index entry a recorder,
reader or service touches resolves (symlinks followed) to a path inside it.

A symlinked campaign folder, a symlinked trial folder, an absolute `bag` path or a `..` in
index.jsonl would otherwise let a recorder write, or a fit read, outside the folder the cell was
configured with. Each is refused with a BagBoundaryError (a ValueError, so services answer it
as bad input) naming the path and where it leads.
"""

from __future__ import annotations

import re
from pathlib import Path

from regrasp_cell.bagio.errors import BagBoundaryError

_CAMPAIGN_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


def validate_campaign_name(campaign: str) -> str:
    """A campaign name is one folder name: letters, digits, `_ . -`, no path separators."""
    if not _CAMPAIGN_NAME.match(campaign) or ".." in campaign:
        raise BagBoundaryError(
            f"campaign must be a plain folder name ([A-Za-z0-9_.-], no '..'), got {campaign!r}"
        )
    return campaign


def inside(folder: Path | str, entry: str, what: str) -> Path:
    """`folder/entry` resolved, when it is a direct child of the resolved `folder`.

    `entry` must be a relative single name (an index line's `bag`, a trial folder, a file of
    the campaign); `what` names it in the error."""
    base = Path(folder).resolve()
    relative = Path(entry)
    if relative.is_absolute() or len(relative.parts) != 1 or entry in {".", ".."}:
        raise BagBoundaryError(f"{what} {entry!r} is not a plain name inside {base}")
    target = (base / relative).resolve()
    if target.parent != base:
        raise BagBoundaryError(f"{what} {entry!r} leads to {target}, outside {base}")
    return target


def campaign_folder(root: Path | str, name: str) -> Path:
    """The resolved folder of campaign `name` under the bag root `root` (which need not exist).

    Refused: a name that is not a plain folder name, and a folder (e.g. a symlink) that
    resolves to anywhere but directly under the resolved root."""
    return inside(root, validate_campaign_name(name), "campaign")
