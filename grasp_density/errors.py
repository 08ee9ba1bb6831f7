"""Errors of the grasp_density package.

Input validators raise ``ValueError`` naming the bad field; ``GraspDensityError`` marks
failures of the methods themselves (nothing detected, a model used before ``fit``).
"""

from __future__ import annotations


class GraspDensityError(Exception):
    """A grasp-density computation could not produce a result."""


class NotFittedError(GraspDensityError, ValueError):
    """A model was queried before ``fit`` (also a ``ValueError``, as scikit-learn does)."""


def bad_field(field: str, problem: str, received: object = None) -> ValueError:
    """Build the ``ValueError`` for a bad input field, quoting what was received."""
    text = f"{field}: {problem}"
    if received is not None:
        text += f" (received {_summary(received)})"
    return ValueError(text)


def _summary(value: object) -> str:
    shape = getattr(value, "shape", None)
    if shape is not None:
        return f"array of shape {tuple(shape)}"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."
