"""Save and load the regrasp models as <path>.npz (arrays) + <path>.json (metadata), no pickle.

A model folder (the bundle of `RegraspModels.save`) is replaced whole by `replace_folder`: the
new model is written into a temporary sibling folder and renamed into place, so a reader finds
the earlier model or the new one, never a mix, and no file of the earlier model is left.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path

import numpy as np

from regrasp_cell.bagio.writer import fsync_folder

from .classifier import KDEBayesClassifier
from .conditional import ConditionalKDE
from .errors import RegraspModelError

_TYPES = {"KDEBayesClassifier": KDEBayesClassifier, "ConditionalKDE": ConditionalKDE}
FORMAT_VERSION = 1


def _paths(path: str | Path) -> tuple[Path, Path]:
    p = Path(path)
    base = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return base.with_suffix(".npz"), base.with_suffix(".json")


def replace_folder(folder: str | Path, write: Callable[[Path], None]) -> Path:
    """Replace `folder` by what `write(staging)` puts into a fresh temporary sibling folder.

    The staging folder is synced, the old folder renamed aside, the new one renamed into place
    and the old one removed. When `write` raises, the old folder stays as it was. Between the
    two renames the folder is briefly absent: a reader then finds no model, never half of one.
    """
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.new-"))
    try:
        write(staging)
        fsync_folder(staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    old = folder.parent / f".{folder.name}.old-{uuid.uuid4().hex}"
    had_old = folder.exists()
    if had_old:
        os.rename(folder, old)
    os.rename(staging, folder)
    if had_old:
        shutil.rmtree(old, ignore_errors=True)
    return folder


def save_model(model: KDEBayesClassifier | ConditionalKDE, path: str | Path) -> tuple[Path, Path]:
    """Write model arrays to <path>.npz and metadata to <path>.json; returns both paths."""
    meta, arrays = model.to_state()
    meta = {"format_version": FORMAT_VERSION, **meta}
    npz, js = _paths(path)
    npz.parent.mkdir(parents=True, exist_ok=True)
    np.savez(npz, **arrays)
    js.write_text(json.dumps(meta, indent=2, sort_keys=True))
    return npz, js


def load_model(path: str | Path) -> KDEBayesClassifier | ConditionalKDE:
    """Read a model written by save_model."""
    npz, js = _paths(path)
    try:
        meta = json.loads(js.read_text())
        with np.load(npz, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError) as exc:
        raise RegraspModelError(f"load_model: cannot read {npz} / {js}: {exc}") from exc
    if meta.get("format_version") != FORMAT_VERSION or meta.get("type") not in _TYPES:
        raise RegraspModelError(f"load_model: unknown model format in {js}")
    try:
        return _TYPES[meta["type"]].from_state(meta, arrays)
    except (KeyError, TypeError, ValueError) as exc:
        raise RegraspModelError(f"load_model: corrupt model in {js}: {exc}") from exc
