"""Save and load the regrasp models as <path>.npz (arrays) + <path>.json (metadata), no pickle."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .classifier import KDEBayesClassifier
from .conditional import ConditionalKDE
from .errors import RegraspModelError

_TYPES = {"KDEBayesClassifier": KDEBayesClassifier, "ConditionalKDE": ConditionalKDE}
FORMAT_VERSION = 1


def _paths(path: str | Path) -> tuple[Path, Path]:
    p = Path(path)
    base = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return base.with_suffix(".npz"), base.with_suffix(".json")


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
