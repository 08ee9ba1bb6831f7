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
from .task import ActionSpace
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

    def __post_init__(self) -> None:
        for name in ("n_actions", "beam_width", "n_particles", "n_eval_particles"):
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
                   goal: GoalRegion) -> Belief:
    """n_particles particles from state samples s (one row: a point; more: resampled)."""
    S = fold_states(as_matrix("s", s, STATE_DIM))
    rows = (np.zeros(n_particles, dtype=np.int64) if S.shape[0] == 1
            else rng.choice(S.shape[0], size=n_particles, replace=S.shape[0] < n_particles))
    particles = S[rows]
    return Belief(particles, np.ones(n_particles), goal.contains(particles))


def candidate_actions(space: ActionSpace, n: int, seed: int) -> np.ndarray:
    """n quasi-random actions spread over the action limits (scrambled Sobol, seeded); a
    coordinate whose limits are equal is held there."""
    unit = qmc.Sobol(d=ACTION_DIM, scramble=True, seed=seed).random(n)
    return space.low + unit * (space.high - space.low)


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

    def lookahead(self, goal: GoalRegion, config: PlannerConfig) -> np.ndarray:
        """Held mass of the particles not yet in the goal, weighted by their closeness to it:
        ranks the intermediate steps of plans that need more than one regrasp."""
        z = goal.offsets(self.s.reshape(-1, STATE_DIM)).reshape(self.s.shape) / (
            goal.tolerance * config.lookahead_spread)
        closeness = np.exp(-0.5 * np.sum(z * z, axis=2))
        return np.mean(self.held * closeness * ~self.done, axis=1)

    def belief(self, j: int) -> Belief:
        return Belief(self.s[j], self.held[j], self.done[j])


def _propagate(model: TransitionModel, beliefs: list[Belief], actions: np.ndarray,
               goal: GoalRegion, rng: np.random.Generator) -> list[_Children]:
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


def evaluate_plan(model: TransitionModel, s: object, goal: GoalRegion, actions: object, *,
                  n_particles: int, rng: np.random.Generator) -> PlanEvaluation:
    """The prediction of a given plan (actions (k, 3)) from states s with n_particles: the
    probability of reaching the goal held within its regrasps, and after each step."""
    A = np.zeros((0, ACTION_DIM)) if np.size(actions) == 0 else as_matrix(
        "actions", actions, ACTION_DIM)
    beliefs = [initial_belief(s, n_particles, rng, goal)]
    for a in A:
        beliefs.append(_propagate(model, [beliefs[-1]], a[None, :], goal, rng)[0].belief(0))
    return _evaluation(list(A), beliefs)


def plan_regrasps(model: TransitionModel, s: object, goal: GoalRegion, *, max_regrasps: int,
                  success_threshold: float, space: ActionSpace,
                  config: PlannerConfig = PlannerConfig(),
                  rng: np.random.Generator | None = None) -> Plan:
    """The action sequence of at most max_regrasps regrasps with the highest probability of
    ending in the goal with the cube held (the shortest one within min_step_gain of the best;
    when none reaches the goal, the one whose held mass ends nearest to it, so that a
    closed loop that replans after every regrasp can still move towards the goal).

    The search's own estimates favour plans whose few particles were lucky, so the chosen
    plan is evaluated again with n_eval_particles fresh particles; that is its prediction."""
    if isinstance(max_regrasps, bool) or not isinstance(max_regrasps, int | np.integer) \
            or max_regrasps < 0:
        raise ValueError(f"max_regrasps: expected an integer >= 0, got {max_regrasps!r}")
    if not 0.0 <= _finite("success_threshold", success_threshold) <= 1.0:
        raise ValueError(f"success_threshold: expected a number in [0, 1], got "
                         f"{success_threshold!r}")
    rng = np.random.default_rng(config.seed) if rng is None else rng
    candidates = candidate_actions(space, config.n_actions, config.seed)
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
