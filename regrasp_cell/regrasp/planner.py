"""Regrasp planning with the models of paper 000 (its stated aim: "planning with these models").

Given the in-hand state s (a point or samples of its uncertainty), a goal region over s, at
most K regrasps and a success threshold, find the action sequence with the highest probability
of ending in the goal with the cube held.  The belief is a particle set: each particle carries
the probability that the cube is still held on its path (the product of P(grasped | s, a) over
the steps, so the chance of a drop counts at every step) and moves by a draw of
P(s' | s, a, grasped).  Execution stops once the cube is in the goal (the closed-loop cell
measures s' after every regrasp), so a particle that reaches the goal is frozen and counts as a
success: the probability of a plan is that of reaching the goal within its regrasps.

The search is a beam search over a fixed quasi-random set of candidate actions (a Sobol set over
the action limits): every depth expands each kept plan by every candidate in one batched model
call and keeps the beam_width best by reached probability plus a look-ahead term (the held
mass near the goal), which ranks the intermediate steps of a plan that needs two or more
regrasps.  The model is anything with `transition.TransitionModel`'s one method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import qmc

from regrasp_cell.perception.state import fold_theta

from .errors import as_matrix
from .task import ActionSpace, PlatformEdge, rotation_edge_hand
from .transition import ACTION_DIM, STATE_DIM, THETA, TransitionModel, fold_states

THETA_PERIOD_RAD = math.pi / 2
"""The cube's quarter-turn symmetry: theta and theta + pi/2 are the same in-hand pose."""


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class GoalRegion:
    """The goal over in-hand states: |x - x_mm| <= x_tol_mm, |y - y_mm| <= y_tol_mm and theta
    within theta_tol_rad of theta_rad modulo the cube's quarter turn."""

    x_mm: float
    y_mm: float
    theta_rad: float
    x_tol_mm: float
    y_tol_mm: float
    theta_tol_rad: float

    def __post_init__(self) -> None:
        for name in ("x_mm", "y_mm", "theta_rad"):
            _finite(f"goal.{name}", getattr(self, name))
        for name in ("x_tol_mm", "y_tol_mm", "theta_tol_rad"):
            if not _finite(f"goal.{name}", getattr(self, name)) > 0.0:
                raise ValueError(f"goal.{name}: expected > 0, got {getattr(self, name)!r}")

    @property
    def centre(self) -> np.ndarray:
        return np.array([self.x_mm, self.y_mm, self.theta_rad])

    @property
    def tolerance(self) -> np.ndarray:
        return np.array([self.x_tol_mm, self.y_tol_mm, self.theta_tol_rad])

    def offsets(self, s: np.ndarray) -> np.ndarray:
        """s - centre per row, theta's offset folded into [-pi/4, pi/4)."""
        out = np.asarray(s, dtype=np.float64) - self.centre
        out[:, THETA] = fold_theta(out[:, THETA])
        return out

    def contains(self, s: np.ndarray) -> np.ndarray:
        """Whether each state row lies in the region."""
        return np.all(np.abs(self.offsets(s)) <= self.tolerance, axis=1)

    def scaled_distance_sq(self, s: np.ndarray) -> np.ndarray:
        """Squared distance to the centre in tolerances (sum over x, y, theta), per row."""
        return np.sum((self.offsets(s) / self.tolerance) ** 2, axis=1)


@dataclass(frozen=True)
class CostGoal:
    """The goal as a cost over s: cost(s) = sum_i weights_i (s_i - centre_i)^2 (theta's
    offset folded by the cube's quarter turn), success when cost(s) <= threshold.  Units:
    weights per mm^2 (x, y) and per rad^2 (theta); a zero weight ignores that coordinate."""

    centre: np.ndarray
    weights: np.ndarray
    threshold: float

    def __post_init__(self) -> None:
        for name in ("centre", "weights"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (STATE_DIM,) or not np.all(np.isfinite(value)):
                raise ValueError(f"goal.{name}: expected 3 finite numbers (x, y, theta), got "
                                 f"{getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        if np.any(self.weights < 0.0) or not np.any(self.weights > 0.0):
            raise ValueError(f"goal.weights: expected values >= 0, one of them > 0, got "
                             f"{self.weights.tolist()}")
        if not _finite("goal.threshold", self.threshold) > 0.0:
            raise ValueError(f"goal.threshold: expected > 0, got {self.threshold!r}")

    def offsets(self, s: np.ndarray) -> np.ndarray:
        """s - centre per row, theta's offset folded into [-pi/4, pi/4)."""
        out = np.asarray(s, dtype=np.float64) - self.centre
        out[:, THETA] = fold_theta(out[:, THETA])
        return out

    def cost(self, s: np.ndarray) -> np.ndarray:
        """The cost of each state row."""
        return self.offsets(s) ** 2 @ self.weights

    def contains(self, s: np.ndarray) -> np.ndarray:
        """Whether each state row meets the threshold."""
        return self.cost(s) <= self.threshold

    def scaled_distance_sq(self, s: np.ndarray) -> np.ndarray:
        """The cost in thresholds (1 on the goal's boundary, as a box's tolerances)."""
        return self.cost(s) / self.threshold


Goal = GoalRegion | CostGoal
"""What the planner plans into: a box region or a cost with a success threshold."""


def _span(name: str, value: tuple[float, float]) -> tuple[float, float]:
    lo, hi = (_finite(name, v) for v in value)
    if not lo < hi:
        raise ValueError(f"{name}: expected (low, high) with low < high, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class HandOutline:
    """The hand's cross-section in the plane the action moves it in (hand x, hand z; mm, the
    TCP at the origin, hand z towards the fingertips): a finger box and a palm box.  Their
    extents along hand y (the closing axis, along the edge) do not matter: the platform's top
    edge is straight along E y."""

    finger_half_width_mm: float
    finger_z_mm: tuple[float, float]
    palm_half_width_mm: float
    palm_z_mm: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("finger_half_width_mm", "palm_half_width_mm"):
            if not _finite(name, getattr(self, name)) > 0.0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        for name in ("finger_z_mm", "palm_z_mm"):
            object.__setattr__(self, name, _span(name, getattr(self, name)))

    def boxes(self) -> list[np.ndarray]:
        """The corners (4, 2) of each box as (hand x, hand z) rows."""
        out = []
        for half, (lo, hi) in ((self.finger_half_width_mm, self.finger_z_mm),
                               (self.palm_half_width_mm, self.palm_z_mm)):
            out.append(np.array([[-half, lo], [half, lo], [half, hi], [-half, hi]]))
        return out


@dataclass(frozen=True)
class FeasibilityGuard:
    """Refuses regrasp actions whose hand would touch the platform on the regrasp's motion:
    the approach (approach_mm along hand z onto the grasp pose), the grasp pose and the
    vertical lift (lift_mm).  The platform is the strip 0 <= E x <= its depth below the top
    (E z = 0, regrasp/task.py's edge frame); a box of the hand that comes lower than
    clearance_mm above the top while over that strip refuses the action.

    The hand is placed relative to the edge, not to the cube, and its fingers straddle the cube
    along the edge, so the test does not depend on the cube's (predicted) pose: it is a
    region of the action space, the same for every model and every state."""

    hand: HandOutline
    platform_depth_mm: float
    clearance_mm: float
    approach_mm: float
    lift_mm: float

    def __post_init__(self) -> None:
        for name in ("platform_depth_mm", "approach_mm", "lift_mm"):
            if not _finite(name, getattr(self, name)) > 0.0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        _finite("clearance_mm", self.clearance_mm)

    @classmethod
    def for_edge(cls, edge: PlatformEdge, hand: HandOutline, *, clearance_mm: float,
                 approach_mm: float, lift_mm: float) -> FeasibilityGuard:
        """The guard for a cell's platform (its depth from the edge frame's top size)."""
        return cls(hand, edge.top_size_m[0] * 1e3, clearance_mm, approach_mm, lift_mm)

    def lowest_over_platform(self, a: object) -> np.ndarray:
        """Per action row (d_mm, z_mm, alpha_rad): the lowest E z (mm) any hand box reaches
        over the platform strip on the motion (+inf when it never is over the strip)."""
        A = as_matrix("a", a, ACTION_DIM)
        R = np.array([rotation_edge_hand(float(alpha)) for alpha in A[:, 2]]).reshape(-1, 3, 3)
        axes = R[:, [0, 2]][:, :, [0, 2]]  # (m, 2, 2): (E x, E z) of hand x and hand z
        tcp = A[:, :2]
        back = -self.approach_mm * axes[:, :, 1]
        up = np.broadcast_to([0.0, self.lift_mm], tcp.shape)
        sweeps = []
        for box in self.hand.boxes():
            at = tcp[:, None, :] + np.einsum("kj,mij->mki", box, axes)
            sweeps.append(np.concatenate([at + back[:, None, :], at], axis=1))
            sweeps.append(np.concatenate([at, at + up[:, None, :]], axis=1))
        return np.min([self._lowest_in_strip(points) for points in sweeps], axis=0)

    def _lowest_in_strip(self, points: np.ndarray) -> np.ndarray:
        """Per set of points (m, n, 2), the lowest z of their convex hull (a box swept by a
        straight move) within 0 <= x <= depth: at one of the points in the strip or where the
        segment between two points crosses a side of the strip (a hull's lowest point on a
        vertical line lies on such a segment).  No library clips a batch of hulls, so by
        hand."""
        x, z = points[..., 0], points[..., 1]
        depth = self.platform_depth_mm
        lows = [np.where((x >= 0.0) & (x <= depth), z, math.inf).min(axis=1)]
        xi, xj = x[:, :, None], x[:, None, :]
        zi, zj = z[:, :, None], z[:, None, :]
        for side in (0.0, depth):
            straddle = (xi < side) & (xj > side)
            with np.errstate(divide="ignore", invalid="ignore"):
                at = zi + (side - xi) / (xj - xi) * (zj - zi)
            lows.append(np.where(straddle, at, math.inf).min(axis=(1, 2)))
        return np.min(lows, axis=0)

    def feasible(self, a: object) -> np.ndarray:
        """Whether each action row keeps the hand clearance_mm above the platform top."""
        return self.lowest_over_platform(a) >= self.clearance_mm


@dataclass(frozen=True)
class PlannerConfig:
    """How hard the planner searches (config/regrasp_planner.yaml documents each value)."""

    n_actions: int = 32
    beam_width: int = 4
    n_particles: int = 16
    n_eval_particles: int = 64
    lookahead_weight: float = 0.5
    lookahead_spread: float = 3.0
    min_step_gain: float = 0.01
    seed: int = 0
    candidate_rounds: int = 8

    def __post_init__(self) -> None:
        for name in ("n_actions", "beam_width", "n_particles", "n_eval_particles",
                     "candidate_rounds"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        for name in ("lookahead_weight", "min_step_gain"):
            if not 0.0 <= _finite(name, getattr(self, name)) <= 1.0:
                raise ValueError(f"{name}: expected a number in [0, 1], got "
                                 f"{getattr(self, name)!r}")
        if not _finite("lookahead_spread", self.lookahead_spread) > 0.0:
            raise ValueError(f"lookahead_spread: expected > 0, got {self.lookahead_spread!r}")


@dataclass(frozen=True)
class Belief:
    """Particles of the in-hand state: `held` is each particle's probability that the cube is
    still held on its path, `done` whether it has reached the goal (execution stopped)."""

    s: np.ndarray
    held: np.ndarray
    done: np.ndarray

    @property
    def reached(self) -> float:
        """Probability that the cube is held and has reached the goal."""
        return float(np.mean(self.held * self.done))

    @property
    def held_probability(self) -> float:
        return float(np.mean(self.held))

    def expected_state(self) -> np.ndarray:
        """Mean state given held (theta's circular mean with the cube's period); NaN when the
        cube is certainly dropped."""
        total = float(self.held.sum())
        if total <= 0.0:
            return np.full(STATE_DIM, math.nan)
        w = self.held / total
        out = w @ self.s
        k = 2.0 * math.pi / THETA_PERIOD_RAD
        out[THETA] = math.atan2(w @ np.sin(k * self.s[:, THETA]),
                                w @ np.cos(k * self.s[:, THETA])) / k
        return out


@dataclass(frozen=True)
class PlanEvaluation:
    """A plan's prediction after each of its steps: probability of having reached the goal
    held (cumulative), of holding the cube, and the expected s' given held."""

    actions: np.ndarray
    reached: np.ndarray
    held: np.ndarray
    expected_states: np.ndarray
    start_reached: float

    @property
    def success_probability(self) -> float:
        """Probability of reaching the goal with the cube held within the plan's regrasps."""
        return float(self.reached[-1]) if self.reached.size else self.start_reached


@dataclass(frozen=True)
class Plan:
    """The planner's answer: the best plan found, its prediction, and whether it meets the
    threshold (`reason` says why not)."""

    evaluation: PlanEvaluation
    meets_threshold: bool
    reason: str
    candidates_evaluated: int = 0

    @property
    def actions(self) -> np.ndarray:
        return self.evaluation.actions

    @property
    def success_probability(self) -> float:
        return self.evaluation.success_probability


def initial_belief(s: object, n_particles: int, rng: np.random.Generator,
                   goal: Goal) -> Belief:
    """n_particles particles from state samples s (one row: a point; more: resampled)."""
    S = fold_states(as_matrix("s", s, STATE_DIM))
    rows = (np.zeros(n_particles, dtype=np.int64) if S.shape[0] == 1
            else rng.choice(S.shape[0], size=n_particles, replace=S.shape[0] < n_particles))
    particles = S[rows]
    return Belief(particles, np.ones(n_particles), goal.contains(particles))


def candidate_actions(space: ActionSpace, n: int, seed: int | np.random.Generator,
                      guard: FeasibilityGuard | None = None, rounds: int = 1) -> np.ndarray:
    """n quasi-random actions spread over the action limits (scrambled Sobol, seeded); a
    coordinate whose limits are equal is held there.  With a guard, the first n feasible
    points of the Sobol sequence, drawn n at a time for at most `rounds` draws (so fewer than
    n, or none, when the feasible part of the limits is small)."""
    sampler = qmc.Sobol(d=ACTION_DIM, scramble=True, seed=seed)
    drawn, kept = [], 0
    for _ in range(rounds if guard is not None else 1):
        a = space.low + sampler.random(n) * (space.high - space.low)
        if guard is not None:
            a = a[guard.feasible(a)]
        drawn.append(a)
        kept += a.shape[0]
        if kept >= n:
            break
    return np.vstack(drawn)[:n]


def uniform_action(space: ActionSpace, rng: np.random.Generator,
                   guard: FeasibilityGuard | None = None, tries: int = 1) -> np.ndarray | None:
    """One action uniform over the limits (the data-collecting cell's draw); with a guard,
    uniform over its feasible part (the first feasible of at most `tries` draws; None when
    none is)."""
    for _ in range(tries if guard is not None else 1):
        a = space.sample(rng)
        if guard is None or guard.feasible(a[None, :])[0]:
            return a
    return None


def _live(belief: Belief) -> np.ndarray:
    """Particles a regrasp moves: not in the goal yet and not certainly dropped."""
    return np.flatnonzero(~belief.done & (belief.held > 0.0))


@dataclass(frozen=True)
class _Children:
    """One belief after each of m actions, as arrays: s (m, P, 3), held and done (m, P)."""

    s: np.ndarray
    held: np.ndarray
    done: np.ndarray

    def reached(self) -> np.ndarray:
        return np.mean(self.held * self.done, axis=1)

    def lookahead(self, goal: Goal, config: PlannerConfig) -> np.ndarray:
        """Held mass of the particles not yet in the goal, weighted by their closeness to it
        (a Gaussian in the goal's scaled distance, lookahead_spread wide): ranks the
        intermediate steps of plans that need more than one regrasp."""
        d2 = goal.scaled_distance_sq(self.s.reshape(-1, STATE_DIM)).reshape(self.s.shape[:2])
        closeness = np.exp(-0.5 * d2 / config.lookahead_spread**2)
        return np.mean(self.held * closeness * ~self.done, axis=1)

    def belief(self, j: int) -> Belief:
        return Belief(self.s[j], self.held[j], self.done[j])


def _propagate(model: TransitionModel, beliefs: list[Belief], actions: np.ndarray,
               goal: Goal, rng: np.random.Generator) -> list[_Children]:
    """Every belief after every action, in one model call."""
    lives = [_live(b) for b in beliefs]
    S = np.vstack([b.s[live] for b, live in zip(beliefs, lives, strict=True)])
    m = actions.shape[0]
    if S.shape[0]:
        p, s_next = model.transition(S, actions, rng)
    else:
        p, s_next = np.zeros((0, m)), np.zeros((0, m, STATE_DIM))
    out, start = [], 0
    for b, live in zip(beliefs, lives, strict=True):
        rows = slice(start, start + live.size)
        s = np.repeat(b.s[None], m, axis=0)
        held = np.repeat(b.held[None], m, axis=0)
        done = np.repeat(b.done[None], m, axis=0)
        moved = s_next[rows].transpose(1, 0, 2)
        s[:, live] = moved
        held[:, live] *= p[rows].T
        done[:, live] = goal.contains(moved.reshape(-1, STATE_DIM)).reshape(m, live.size)
        out.append(_Children(s, held, done))
        start += live.size
    return out


@dataclass
class _Node:
    actions: list[np.ndarray]
    beliefs: list[Belief] = field(default_factory=list)
    score: float = 0.0

    @property
    def belief(self) -> Belief:
        return self.beliefs[-1]


def _evaluation(actions: list[np.ndarray], beliefs: list[Belief]) -> PlanEvaluation:
    steps = beliefs[1:]
    return PlanEvaluation(
        actions=np.array(actions, dtype=np.float64).reshape(-1, ACTION_DIM),
        reached=np.array([b.reached for b in steps]),
        held=np.array([b.held_probability for b in steps]),
        expected_states=np.array([b.expected_state() for b in steps]).reshape(-1, STATE_DIM),
        start_reached=beliefs[0].reached)


def evaluate_plan(model: TransitionModel, s: object, goal: Goal, actions: object, *,
                  n_particles: int, rng: np.random.Generator) -> PlanEvaluation:
    """The prediction of a given plan (actions (k, 3)) from states s with n_particles: the
    probability of reaching the goal held within its regrasps, and after each step."""
    A = np.zeros((0, ACTION_DIM)) if np.size(actions) == 0 else as_matrix(
        "actions", actions, ACTION_DIM)
    beliefs = [initial_belief(s, n_particles, rng, goal)]
    for a in A:
        beliefs.append(_propagate(model, [beliefs[-1]], a[None, :], goal, rng)[0].belief(0))
    return _evaluation(list(A), beliefs)


def plan_regrasps(model: TransitionModel, s: object, goal: Goal, *, max_regrasps: int,
                  success_threshold: float, space: ActionSpace,
                  config: PlannerConfig = PlannerConfig(),
                  rng: np.random.Generator | None = None,
                  guard: FeasibilityGuard | None = None,
                  candidate_seed: int | None = None) -> Plan:
    """The action sequence of at most max_regrasps regrasps with the highest probability of
    ending in the goal with the cube held (the shortest one within min_step_gain of the best;
    when none reaches the goal, the one whose held mass ends nearest to it, so that a
    closed loop that replans after every regrasp can still move towards the goal).

    The search's own estimates favour plans whose few particles were lucky, so the chosen
    plan is evaluated again with n_eval_particles fresh particles; that is its prediction.

    The candidate actions are the Sobol set of config.seed, or, with candidate_seed, a set
    drawn from the stream (config.seed, candidate_seed), the particles too: a closed loop
    passes a new seed per replan so that a replan after an unexpected s' does not search the
    same candidates again.  With a guard only its feasible actions are candidates."""
    if isinstance(max_regrasps, bool) or not isinstance(max_regrasps, int | np.integer) \
            or max_regrasps < 0:
        raise ValueError(f"max_regrasps: expected an integer >= 0, got {max_regrasps!r}")
    if not 0.0 <= _finite("success_threshold", success_threshold) <= 1.0:
        raise ValueError(f"success_threshold: expected a number in [0, 1], got "
                         f"{success_threshold!r}")
    if candidate_seed is None:
        sobol_seed: int | np.random.Generator = config.seed
        rng = np.random.default_rng(config.seed) if rng is None else rng
    else:
        if isinstance(candidate_seed, bool) or not isinstance(
                candidate_seed, int | np.integer) or candidate_seed < 0:
            raise ValueError(f"candidate_seed: expected an integer >= 0, got "
                             f"{candidate_seed!r}")
        streams = np.random.SeedSequence([config.seed, int(candidate_seed)]).spawn(2)
        sobol_seed = np.random.default_rng(streams[0])
        rng = np.random.default_rng(streams[1]) if rng is None else rng
    candidates = candidate_actions(space, config.n_actions, sobol_seed, guard,
                                   config.candidate_rounds)
    if candidates.shape[0] == 0:
        evaluation = evaluate_plan(model, s, goal, (), n_particles=config.n_eval_particles,
                                   rng=rng)
        meets = evaluation.success_probability >= success_threshold
        return Plan(evaluation, meets, "" if meets else (
            f"no candidate action is feasible: the guard refused all "
            f"{config.candidate_rounds * config.n_actions} drawn within the limits"))
    root = _Node([], [initial_belief(s, config.n_particles, rng, goal)])
    visited, beam, evaluated = [root], [root], 0
    for _ in range(int(max_regrasps)):
        beam = [n for n in beam if n.belief.reached < n.belief.held_probability]
        if not beam:
            break
        children = _propagate(model, [n.belief for n in beam], candidates, goal, rng)
        score = np.concatenate([c.reached() + config.lookahead_weight * c.lookahead(goal, config)
                                for c in children])
        evaluated += score.size
        parents, beam = beam, []
        for k in np.argsort(-score, kind="stable")[: config.beam_width]:
            i, j = divmod(int(k), len(candidates))
            beam.append(_Node([*parents[i].actions, candidates[j]],
                              [*parents[i].beliefs, children[i].belief(j)], float(score[k])))
        visited.extend(beam)
    # no regrasp is a plan only when the cube may be in the goal already
    plans = visited if root.belief.reached > 0.0 or len(visited) == 1 else visited[1:]
    best = max(n.belief.reached for n in plans)
    if best > 0.0 or len(plans) == 1:
        chosen = min((n for n in plans if n.belief.reached >= best - config.min_step_gain),
                     key=lambda n: (len(n.actions), -n.belief.reached))
    else:  # nothing reaches the goal: the plan that ends held nearest to it, for a replanner
        chosen = max(plans, key=lambda n: n.score)
    evaluation = evaluate_plan(model, s, goal, chosen.actions,
                               n_particles=config.n_eval_particles, rng=rng)
    p = evaluation.success_probability
    meets = p >= success_threshold
    reason = "" if meets else (
        f"no plan of at most {max_regrasps} regrasps meets the success threshold "
        f"{success_threshold:.3f}: the best found reaches the goal held with probability "
        f"{p:.3f}")
    return Plan(evaluation, meets, reason, evaluated)
