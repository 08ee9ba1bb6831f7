"""Automatic choice of the MVBB parameter t per cloud (paper 002's future work, issue 23).

The paper fixes t = 5e-5 "after a preliminary visual inspection" and names the automatic
choice as future work: objects of different shape complexity "can be better approximated with a
larger number of boxes".  We choose among configured candidate values of t by the minimum
description length (MDL, two-part code) of the decomposition each one gives:

    DL(t) = N/2 * ln(mean(d^2) + sigma^2) + k * BOX_PARAMETERS / 2 * ln(N)   [nats]

N: the cloud's points; k: the decomposition's boxes; d: each point's distance to the nearest face
of the leaf box it was fitted into (the leaves partition the cloud, `mvbb.decompose_leaves`);
sigma: the depth sensor's noise, a floor below which a closer fit is noise.  The first term is
the code length of Gaussian residuals of the points from the box surfaces (constants that are
equal for every t dropped); the second the BIC cost of each box's 9 real parameters at the
precision N points give (1/2 ln N each).  So a finer t wins only when its extra boxes bring the
box faces closer to the points (an L-shape, a handle) by more than they cost, and a cloud that
one box already fits to sensor noise keeps the coarse decomposition.  The residual is measured
to the faces because a parallel jaw closes on box faces: a box whose faces lie off the surface
closes on air or on a part the box does not describe.

The criterion uses only the cloud and the decompositions, never an evaluation outcome.  The
planner (planner.plan_grasp_steps) tries the candidates in increasing DL and keeps the first with
a feasible grasp: the best-described decomposition that the planner can grasp.  Ties (equal DL,
e.g. identical decompositions) keep the order of the configured candidates.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from box_grasping.mvbb import Box, SplitRule, decompose_leaves

__all__ = [
    "BOX_PARAMETERS",
    "SplitTMode",
    "TScore",
    "description_length",
    "face_residuals",
    "rank_t_candidates",
]

BOX_PARAMETERS = 9  # an oriented box: centre (3), rotation (3), edge lengths (3)


class SplitTMode(enum.StrEnum):
    """How the planner gets its t."""

    FIXED = "fixed"  # the configured t, then the recovery values (the paper)
    AUTO = "auto"  # the candidates in increasing description length (this module)


@dataclass(frozen=True)
class TScore:
    """One candidate t: its decomposition and what the criterion saw."""

    t: float
    boxes: list[Box]
    residual_rms_m: float
    description_length: float


def face_residuals(box: Box, points: np.ndarray) -> np.ndarray:
    """Distance (m) of each point (n, 3) inside `box` to the box's nearest face (0 outside)."""
    slack = box.extent / 2.0 - np.abs(box.to_local(points))
    return np.maximum(slack.min(axis=1), 0.0)


def description_length(leaves: Sequence[tuple[Box, np.ndarray]], noise_m: float) -> tuple[
        float, float]:
    """(DL in nats, RMS face residual in m) of a decomposition given as (box, its points)."""
    d = np.concatenate([face_residuals(box, pts) for box, pts in leaves])
    n = len(d)
    mean_sq = float(np.mean(d * d))
    dl = 0.5 * n * np.log(mean_sq + noise_m**2) + 0.5 * BOX_PARAMETERS * len(leaves) * np.log(n)
    return float(dl), float(np.sqrt(mean_sq))


def rank_t_candidates(
    points: np.ndarray, candidates: Sequence[float], *, rule: SplitRule, max_boxes: int,
    noise_m: float,
) -> list[TScore]:
    """Decompose `points` with each candidate t (rule.t replaced) and sort by increasing DL;
    equal DL keeps the candidates' order (stable sort)."""
    scores = []
    for t in candidates:
        leaves = decompose_leaves(points, rule=replace(rule, t=t), max_boxes=max_boxes)
        dl, rms = description_length(leaves, noise_m)
        scores.append(TScore(t, [box for box, _ in leaves], rms, dl))
    order = sorted(range(len(scores)), key=lambda i: scores[i].description_length)
    return [scores[i] for i in order]
