"""Algorithms 1 and 3 of paper 002 as one pure function: clouds -> ranked grasps and the choice.

Algorithm 1: MVBB(PointCloud, t) -> BoxSorting (Alg. 2) -> for each box in rank order:
DTRPrediction (48 grasps) -> GraspSelection (Alg. 3) until a grasp is found; the paper's
recovery, "restart from line 2 with a different value of the parameter t", is tried last with
each value of `PlannerConfig.t_recovery`.

Algorithm 3: discard grasps with more than a threshold of object-cloud or environment-cloud
points inside the hand boxes (and, for the parallel jaw, grasps whose jaw span is below the box
width); CandGraspSelection takes "the one with the thumb aligned with the longest side of
BoxCand": the order is |x_h . longest box axis| decreasing (x_h is the thumb axis, see
candidates), then fewer colliding points, then approach closest to straight down (our
tie-breaks; the paper names none); KinFeasibility is the `feasible` callback.  The paper calls it
on one grasp at a time and removes rejected ones; we pass all remaining grasps of the box in
selection order in one call and take the first accepted one - the same choice with one
reachability request per box.

`PlannerConfig.t_mode` = AUTO chooses t per cloud instead (split_t.py: the candidates
`t_candidates` in increasing description length of their decompositions, the first with a
feasible grasp; `t_recovery` is then not used, the other candidates are the recovery).  The
default FIXED is the paper's fixed t with its recovery.

`PlannerConfig.candidates` = BOX_CENTER swaps the 48 predicted grasps for the geometric
baseline's 8 centre grasps (`baseline_center_grasps`, in their own order) and keeps everything
else: the fair baseline, checked like Algorithm 3.

Clouds are (n, 3) in metres in one frame with `up` its vertical (world z).
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from box_grasping.candidates import FACES, SIDES, PosePredictor, candidate_grasps
from box_grasping.mvbb import Box, SplitRule, decompose
from box_grasping.sorting import sort_boxes
from box_grasping.split_t import SplitTMode, TScore, rank_t_candidates
from regrasp_cell.geometry import HandCollisionChecker, HandModel

__all__ = [
    "CENTER_FACE",
    "CENTER_SIDE",
    "CandidateRule",
    "PlanResult",
    "PlannerConfig",
    "RankedGrasp",
    "baseline_center_grasps",
    "plan_grasp",
    "plan_grasp_steps",
    "pose7_from_matrix",
    "t_choice_note",
]

FeasibilityFn = Callable[[np.ndarray], np.ndarray]
CENTER_FACE, CENTER_SIDE = "center", "shortest"  # face and side names of a centre grasp


class CandidateRule(enum.StrEnum):
    """Where a box's grasps come from."""

    PREDICTED = "predicted"  # footnote 1's 48 grasps from the predictor (tree or centred)
    BOX_CENTER = "box_center"  # the geometric baseline's 8 centre grasps (fair baseline)


@dataclass(frozen=True)
class PlannerConfig:
    """Parameters of the planner; `rule.t` is the paper's t (5e-5, see mvbb.SplitRule).

    t_mode AUTO (split_t.py) tries `t_candidates` (the paper's t, its recovery values and one
    step finer and coarser) instead of rule.t and t_recovery; `t_noise_m` is the depth noise
    floor of its criterion (the cell's cameras: sigma 1.3-1.9 mm at 0.6-1 m, 1 mm steps)."""

    rule: SplitRule = field(default_factory=SplitRule)
    t_recovery: tuple[float, ...] = (2.5e-5, 1e-4)
    hand: HandModel = field(default_factory=HandModel.panda)
    max_object_hits: int = 5
    max_env_hits: int = 5
    max_object_points: int = 6000
    max_env_points: int = 30000
    min_object_points: int = 20
    max_boxes: int = 16
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    seed: int = 0
    candidates: CandidateRule = CandidateRule.PREDICTED
    t_mode: SplitTMode = SplitTMode.FIXED
    t_candidates: tuple[float, ...] = (5e-5, 2.5e-5, 1e-4, 1e-5, 2e-4)
    t_noise_m: float = 0.002

    def validate(self) -> None:
        self.rule.validate()
        CandidateRule(self.candidates)
        for t in self.t_recovery:
            replace(self.rule, t=t).validate()
        if self.t_mode not in tuple(SplitTMode):
            raise ValueError(f"PlannerConfig.t_mode must be one of "
                             f"{[str(m) for m in SplitTMode]}, got {self.t_mode!r}")
        if self.t_mode == SplitTMode.AUTO and not self.t_candidates:
            raise ValueError("PlannerConfig.t_candidates must not be empty with t_mode 'auto'")
        if len(set(self.t_candidates)) != len(self.t_candidates):
            raise ValueError(f"PlannerConfig.t_candidates must be distinct, "
                             f"got {self.t_candidates}")
        for t in self.t_candidates:
            if not (np.isfinite(t) and t >= 0):
                raise ValueError(f"PlannerConfig.t_candidates must be finite and >= 0, got {t!r}")
        if not (np.isfinite(self.t_noise_m) and self.t_noise_m > 0):
            raise ValueError(f"PlannerConfig.t_noise_m must be finite and > 0, "
                             f"got {self.t_noise_m!r}")
        for name in ("max_object_hits", "max_env_hits"):
            if getattr(self, name) < 0:
                raise ValueError(f"PlannerConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("max_object_points", "max_env_points", "min_object_points", "max_boxes"):
            if getattr(self, name) < 1:
                raise ValueError(f"PlannerConfig.{name} must be >= 1, got {getattr(self, name)}")
        up = np.asarray(self.up, dtype=float)
        if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) == 0:
            raise ValueError(f"PlannerConfig.up must be a non-zero 3-vector, got {self.up!r}")


@dataclass(frozen=True)
class RankedGrasp:
    """A collision-free grasp in the cloud frame, with its box and why it ranks where it does."""

    T_world_hand: np.ndarray
    box_rank: int
    face: str
    side: str
    image: int
    thumb_alignment: float
    object_hits: int
    env_hits: int
    kin_feasible: bool | None


@dataclass
class PlanResult:
    """Outcome: `ok` with `chosen`, or a `reason`; `ranked` are the collision-free grasps of the
    box the search ended on, in selection order; `boxes` the Alg. 2 order of the last
    decomposition, `box_scores` their P; `t_scores` (t_mode AUTO only) every candidate t in
    the order tried, increasing description length."""

    ok: bool
    reason: str
    chosen: RankedGrasp | None = None
    ranked: list[RankedGrasp] = field(default_factory=list)
    boxes: list[Box] = field(default_factory=list)
    box_scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    t_used: float | None = None
    attempts: list[dict] = field(default_factory=list)
    n_dropped_nonfinite: int = 0
    timings_ms: dict = field(default_factory=dict)
    t_mode: SplitTMode = SplitTMode.FIXED
    t_scores: list[TScore] = field(default_factory=list)


def _cloud(points: object, name: str) -> tuple[np.ndarray, int]:
    arr = np.asarray(points, dtype=float)
    if arr.size == 0:
        return np.zeros((0, 3)), 0
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {arr.shape}")
    finite = np.isfinite(arr).all(axis=1)
    return arr[finite], int((~finite).sum())


def _cap(points: np.ndarray, cap: int, rng: np.random.Generator) -> np.ndarray:
    if len(points) <= cap:
        return points
    return points[np.sort(rng.choice(len(points), cap, replace=False))]


def _select_box_grasps(
    box: Box, rank: int, obj: HandCollisionChecker, env: HandCollisionChecker,
    predictor: PosePredictor | None, cfg: PlannerConfig,
) -> tuple[list[RankedGrasp], np.ndarray, dict]:
    if cfg.candidates == CandidateRule.BOX_CENTER:
        T = baseline_center_grasps(box, cfg.up)
        face_of = np.full(len(T), -1)
        side_of = np.full(len(T), -1)
        image_of = np.arange(len(T))
    else:
        cands = candidate_grasps(box, predictor)
        T, face_of, side_of, image_of = cands.T_world_hand, cands.face, cands.side, cands.image
    obj_hits = obj.count(T, cap=cfg.max_object_hits)
    env_hits = env.count(T, cap=cfg.max_env_hits)
    # jaw span: the box's extent along the closing axis y_h must fit the opening
    span = np.abs(np.einsum("nj,jk->nk", T[:, :3, 1], box.R)) @ box.extent
    fits = span <= cfg.hand.max_opening_m
    free = (obj_hits <= cfg.max_object_hits) & (env_hits <= cfg.max_env_hits) & fits
    align = np.abs(T[:, :3, 0] @ box.R[:, 0])
    down = -(T[:, :3, 2] @ (np.asarray(cfg.up, float) / np.linalg.norm(cfg.up)))
    idx = np.flatnonzero(free)
    if cfg.candidates == CandidateRule.BOX_CENTER:
        order = idx  # the baseline's own order: closest to straight down first
    else:
        order = idx[np.lexsort((-down[idx], (obj_hits + env_hits)[idx],
                                -np.round(align[idx], 9)))]
    ranked = [
        RankedGrasp(T[i], rank, FACES[face_of[i]] if face_of[i] >= 0 else CENTER_FACE,
                    SIDES[side_of[i]] if side_of[i] >= 0 else CENTER_SIDE, int(image_of[i]),
                    float(align[i]), int(obj_hits[i]), int(env_hits[i]), None)
        for i in order
    ]
    stats = {"n_candidates": len(T), "n_too_wide": int((~fits).sum()),
             "n_object_collision": int((obj_hits > cfg.max_object_hits).sum()),
             "n_env_collision": int((env_hits > cfg.max_env_hits).sum()),
             "n_collision_free": len(ranked)}
    return ranked, T[order], stats


def plan_grasp(
    object_points: np.ndarray,
    env_points: np.ndarray | None,
    feasible: FeasibilityFn | None = None,
    *,
    predictor: PosePredictor | None = None,
    config: PlannerConfig | None = None,
) -> PlanResult:
    """Algorithm 1 with Algorithm 3 on an object cloud and an environment (table) cloud.

    feasible(poses (n, 4, 4)) -> bool (n,): kinematic feasibility (the robot driver's
    reachability service); None accepts every pose.  predictor: the expert tree (anything with
    predict(X (n, 3) mm) -> (n, 6)); None uses candidates.CenteredPredictor.
    Bad clouds (wrong shape) raise ValueError; empty or too small clouds, and no feasible
    grasp, return ok=False with a reason.  Non-finite rows are dropped and counted; clouds above
    the caps are randomly subsampled (seeded).
    """
    steps = plan_grasp_steps(object_points, env_points, check_feasibility=feasible is not None,
                             predictor=predictor, config=config)
    try:
        poses = next(steps)
        while True:
            try:
                flags = feasible(poses)  # type: ignore[misc]  # only asked when not None
            except Exception as exc:  # the planner reports it in its result
                poses = steps.throw(exc)
            else:
                poses = steps.send(flags)
    except StopIteration as done:
        return done.value


def plan_grasp_steps(
    object_points: np.ndarray,
    env_points: np.ndarray | None,
    *,
    check_feasibility: bool = True,
    predictor: PosePredictor | None = None,
    config: PlannerConfig | None = None,
) -> Generator[np.ndarray, np.ndarray, PlanResult]:
    """plan_grasp as a generator, for callers that answer the feasibility question
    asynchronously (a ROS node awaiting the reachability service without a worker thread).

    Yields the poses (n, 4, 4) of each box whose feasibility it needs; send back the bool (n,)
    flags, or throw the exception the check raised.  Returns the PlanResult (StopIteration).
    With `check_feasibility` false it yields nothing and accepts every pose.
    """

    t0 = time.perf_counter()
    cfg = config or PlannerConfig()
    cfg.validate()
    rng = np.random.default_rng(cfg.seed)
    obj, dropped = _cloud(object_points, "object_points")
    env, dropped_env = _cloud(np.zeros((0, 3)) if env_points is None else env_points,
                              "env_points")
    dropped += dropped_env
    if len(obj) < cfg.min_object_points:
        return PlanResult(False, f"object cloud has {len(obj)} finite points "
                          f"(< {cfg.min_object_points})", n_dropped_nonfinite=dropped)
    obj = _cap(obj, cfg.max_object_points, rng)
    if len(env):
        c = obj.mean(axis=0)
        reach = np.linalg.norm(obj - c, axis=1).max() + cfg.hand.radius_m
        env = env[np.einsum("ij,ij->i", env - c, env - c) <= reach * reach]
        env = _cap(env, cfg.max_env_points, rng)
    timings = {"decompose_ms": 0.0, "select_ms": 0.0, "feasibility_ms": 0.0}
    attempts: list[dict] = []
    result = PlanResult(False, "", n_dropped_nonfinite=dropped, t_mode=cfg.t_mode)
    obj_checker = HandCollisionChecker(obj, cfg.hand)
    env_checker = HandCollisionChecker(env, cfg.hand)
    plan_order: list[tuple[float, list[Box] | None]]
    if cfg.t_mode == SplitTMode.AUTO:
        td = time.perf_counter()
        result.t_scores = rank_t_candidates(obj, cfg.t_candidates, rule=cfg.rule,
                                            max_boxes=cfg.max_boxes, noise_m=cfg.t_noise_m)
        timings["decompose_ms"] += 1e3 * (time.perf_counter() - td)
        plan_order = [(s.t, s.boxes) for s in result.t_scores]
    else:
        plan_order = [(t, None) for t in (cfg.rule.t, *cfg.t_recovery)]
    for t, auto_boxes in plan_order:
        td = time.perf_counter()
        boxes = auto_boxes if auto_boxes is not None else decompose(
            obj, rule=replace(cfg.rule, t=t), max_boxes=cfg.max_boxes)
        ranking = sort_boxes(obj, boxes)
        timings["decompose_ms"] += 1e3 * (time.perf_counter() - td)
        result.boxes, result.box_scores, result.t_used = ranking.sorted(boxes), ranking.P[
            ranking.order], t
        for rank, box in enumerate(result.boxes):
            ts = time.perf_counter()
            ranked, poses, stats = _select_box_grasps(box, rank, obj_checker, env_checker,
                                                      predictor, cfg)
            timings["select_ms"] += 1e3 * (time.perf_counter() - ts)
            stats.update(t=t, box_rank=rank, n_kin_feasible=0)
            attempts.append(stats)
            if not ranked:
                continue
            ok = np.ones(len(ranked), dtype=bool)
            if check_feasibility:
                tf = time.perf_counter()
                try:
                    ok = np.asarray((yield poses.copy()))
                except Exception as exc:  # the node must keep serving: report, do not raise
                    return replace(result, reason=f"feasibility callback failed: {exc!r}",
                                   attempts=attempts, timings_ms=timings)
                timings["feasibility_ms"] += 1e3 * (time.perf_counter() - tf)
                if ok.shape != (len(ranked),):
                    return replace(result, reason=f"feasibility callback returned shape "
                                   f"{ok.shape}, expected ({len(ranked)},)",
                                   attempts=attempts, timings_ms=timings)
                ok = ok.astype(bool)
            ranked = [replace(g, kin_feasible=bool(k)) for g, k in zip(ranked, ok, strict=True)]
            stats["n_kin_feasible"] = int(ok.sum())
            result.ranked = ranked
            if ok.any():
                result.ok, result.chosen = True, ranked[int(np.argmax(ok))]
                result.reason = ""
                result.attempts, result.timings_ms = attempts, timings
                timings["plan_ms"] = 1e3 * (time.perf_counter() - t0)
                return result
    n_free = sum(a["n_collision_free"] for a in attempts)
    ts = ", ".join(f"{t:g}" for t, _ in plan_order)
    if cfg.t_mode == SplitTMode.AUTO:
        ts += " by increasing description length"
    if n_free == 0:
        why = "no collision-free grasp"
    else:
        why = f"{n_free} collision-free grasps, none kinematically feasible"
    result.reason = (f"{why} on any box (t = {ts}; {len(attempts)} boxes, "
                     f"{sum(a['n_candidates'] for a in attempts)} candidates)")
    result.attempts = attempts
    timings["plan_ms"] = 1e3 * (time.perf_counter() - t0)
    result.timings_ms = timings
    return result


def t_choice_note(result: PlanResult) -> str:
    """How t was chosen, for a message: "" for the fixed t, else the candidates (coarsest first)
    and the chosen one's rank in increasing description length."""
    if result.t_mode != SplitTMode.AUTO or result.t_used is None:
        return ""
    tried = [s.t for s in result.t_scores]
    rank = tried.index(result.t_used)
    among = ", ".join(f"{t:g}" for t in sorted(tried, key=lambda t: -t))
    return (f"t = {result.t_used:g} chosen automatically among {among} by description length "
            f"(rank {rank + 1} of {len(tried)}, "
            f"{result.t_scores[rank].description_length:.0f} nats)")


def pose7_from_matrix(T: np.ndarray) -> np.ndarray:
    """(x, y, z, qx, qy, qz, qw) of a 4x4 pose (or (n, 7) of (n, 4, 4)), for PoseStamped."""
    T = np.asarray(T, dtype=float)
    flat = T.reshape(-1, 4, 4)
    out = np.concatenate([flat[:, :3, 3], Rotation.from_matrix(flat[:, :3, :3]).as_quat()], 1)
    return out.reshape((*T.shape[:-2], 7))


def baseline_center_grasps(box: Box, up: tuple[float, float, float] = (0.0, 0.0, 1.0)
                           ) -> np.ndarray:
    """Geometric baseline in the spirit of the paper's [20]: TCP at the box centre, jaws closing
    across the box's shortest side; approach along the other axes' four directions, the one
    closest to straight down first, each also turned 180 deg about the approach (8 poses)."""
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    close = box.R[:, 2]
    approaches = [s * box.R[:, k] for k in (0, 1) for s in (1.0, -1.0)]
    approaches.sort(key=lambda a: -float(a @ -up))
    poses = []
    for z in approaches:
        for y in (close, -close):
            T = np.eye(4)
            T[:3, :3] = np.column_stack([np.cross(y, z), y, z])
            T[:3, 3] = box.center
            poses.append(T)
    return np.stack(poses)
