"""A skilled demonstrator that searches (issue 23): the most robust grasp of each protocol item.

The scripted operator (`sim_demonstrator`) aims every grasp at the face centre, half the box
depth in: the same rule as `CenteredPredictor`, so a tree fitted on it can only copy that rule.
A skilled operator practises first. For each distinct (box, face, side) of the protocol
(`demonstrations.protocol`: the 56 training boxes only, never an evaluation object) this one
samples `n_candidates` grasps in the face frame,

- approach offset along the face's thumb axis (x_F) and across it (y_F), as fractions of the
  face's extents (`offset_fraction`, `cross_fraction`),
- depth behind the face (`depth_min_mm` .. `depth_max_fraction` of the box depth, at most
  `depth_cap_mm`),
- roll about the face normal (`roll_max_rad`),
- closing width: the jaw aperture before the approach, the box's span plus a margin drawn in
  `aperture_margin_mm` (a narrower pre-shape touches less on the way in),

plus the scripted aim itself as candidate 0, and tests each under `n_perturbations` draws of
the box's pose (`box_mm`, `box_rad` about the face normal) and of the hand's aim (`aim_mm`,
`aim_rad`): grasp, release, a test lift of `test_lift_m` in `test_lift_s`. The score is the
success rate, ties broken by the smaller mean slip of the box in the hand during the lift, then
by the candidate order (the scripted aim first). Racing keeps the cost down: after each test a
candidate with more failures than the best ones is dropped (it can no longer be chosen). The
chosen grasp is then demonstrated `repetitions` times with the operator's usual noise and the
protocol's full lift, and recorded like the scripted ones (source "synthetic_sim", meta
"demonstrator": "skilled" with the search's record). Items whose jaw span exceeds the hand's
stroke are not searched (the operator sees it cannot close across them) and produce none.
Also "box pose" perturbations rotate about the box centre (sd `box_rad` on each axis).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

import numpy as np
from scipy.spatial.transform import Rotation

from box_grasping.candidates import pose_from_vector, tree_input
from box_grasping.demonstrations import Demonstration, DemoSpec
from box_grasping.sim_demonstrator import AttemptLog, SimDemonstrator, aimed_face_pose

__all__ = ["SearchRecord", "SkilledConfig", "SkilledDemonstrator", "sample_candidates"]


@dataclass(frozen=True)
class SkilledConfig:
    """The search budget and the robustness test (config/expert_demonstrator.yaml)."""

    n_candidates: int = 6
    n_perturbations: int = 3
    offset_fraction: float = 0.3
    cross_fraction: float = 0.15
    depth_min_mm: float = 6.0
    depth_max_fraction: float = 0.8
    depth_cap_mm: float = 45.0
    roll_max_rad: float = 0.3
    aperture_margin_mm: tuple[float, float] = (8.0, 40.0)
    box_mm: float = 3.0
    box_rad: float = 0.05
    aim_mm: float = 3.0
    aim_rad: float = 0.05
    test_lift_m: float = 0.06
    test_lift_s: float = 1.5
    repetitions: int = 1
    seed: int = 0

    def validate(self) -> None:
        for name in ("n_candidates", "n_perturbations", "repetitions"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"SkilledConfig.{name} must be an int >= 1, got {v!r}")
        for name in ("offset_fraction", "cross_fraction", "depth_min_mm", "roll_max_rad",
                     "box_mm", "box_rad", "aim_mm", "aim_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"SkilledConfig.{name} must be >= 0, got {v!r}")
        for name in ("depth_cap_mm", "test_lift_m", "test_lift_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"SkilledConfig.{name} must be > 0, got {v!r}")
        if not 0.0 < self.depth_max_fraction <= 1.0:
            raise ValueError("SkilledConfig.depth_max_fraction must be in (0, 1]")
        lo, hi = self.aperture_margin_mm
        if not 0.0 <= lo <= hi:
            raise ValueError("SkilledConfig.aperture_margin_mm must be [lo, hi] with 0 <= lo <= hi")

    @classmethod
    def from_dict(cls, d: dict) -> SkilledConfig:
        """From plain data (the yaml's `skilled` section); unknown keys are named."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"skilled: unknown fields {unknown}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        cfg = cls(**kw)
        cfg.validate()
        return cfg


@dataclass(frozen=True)
class SearchRecord:
    """The search of one (box, face, side): every candidate's tests and the choice."""

    box_dims_mm: tuple[int, int, int]
    face: str
    side: str
    candidates: list[list[float]]  # 6-D face pose (mm, rad) + aperture (mm)
    successes: list[int]
    tests: list[int]
    mean_slip_mm: list[float]
    chosen: int  # -1: nothing lifted in any test, or the span exceeds the stroke
    reason: str


def sample_candidates(x_mm: np.ndarray, scripted_y: np.ndarray, stroke_mm: float,
                      cfg: SkilledConfig, rng: np.random.Generator) -> np.ndarray:
    """(n_candidates, 7): the scripted aim first, then random grasps in the search ranges;
    columns y (6-D) and the jaw aperture (mm)."""
    span = float(x_mm[1])
    out = np.zeros((cfg.n_candidates, 7))
    out[0, :6] = scripted_y
    out[0, 6] = stroke_mm
    for k in range(1, cfg.n_candidates):
        depth_hi = max(cfg.depth_min_mm, min(cfg.depth_cap_mm,
                                             cfg.depth_max_fraction * float(x_mm[2])))
        out[k, 0] = rng.uniform(-1, 1) * cfg.offset_fraction * float(x_mm[0])
        out[k, 1] = rng.uniform(-1, 1) * cfg.cross_fraction * span
        out[k, 2] = rng.uniform(cfg.depth_min_mm, depth_hi)
        out[k, 5] = rng.uniform(-1, 1) * cfg.roll_max_rad
        out[k, 6] = min(stroke_mm, span + rng.uniform(*cfg.aperture_margin_mm))
    return out


class SkilledDemonstrator:
    """Searches each protocol item's most robust grasp in `sim`, then demonstrates it."""

    def __init__(self, sim: SimDemonstrator, config: SkilledConfig | None = None) -> None:
        self.sim = sim
        self.config = config or SkilledConfig()
        self.config.validate()
        self.rng = np.random.default_rng(self.config.seed)
        self.searches: list[SearchRecord] = []

    def _perturbation(self) -> tuple[np.ndarray, np.ndarray]:
        """(T_box_error, aim error y (6-D, mm and rad)) of one robustness test."""
        cfg = self.config
        T = np.eye(4)
        T[:3, 3] = self.rng.normal(0.0, cfg.box_mm, 3) / 1000.0
        T[:3, :3] = Rotation.from_rotvec(self.rng.normal(0.0, cfg.box_rad, 3)).as_matrix()
        dy = np.concatenate([self.rng.normal(0.0, cfg.aim_mm, 3),
                             self.rng.normal(0.0, cfg.aim_rad, 3)])
        return T, dy

    def search(self, spec: DemoSpec) -> SearchRecord:
        """Race the candidates of `spec`'s (box, face, side) under the same perturbations."""
        cfg, sim = self.config, self.sim
        dims = np.asarray(spec.box_dims_mm, dtype=float) / 1000.0
        x = tree_input(dims, spec.face, spec.side)
        stroke_mm = 2000.0 * sim.config.finger_travel_m
        cands = sample_candidates(x, aimed_face_pose(x, sim.config), stroke_mm, cfg, self.rng)
        n = len(cands)
        key = (tuple(spec.box_dims_mm), spec.face, spec.side)
        if x[1] >= stroke_mm:
            return SearchRecord(*key, cands.tolist(), [0] * n, [0] * n, [math.nan] * n, -1,
                                f"jaw span {x[1]:.0f} mm >= stroke {stroke_mm:.0f} mm")
        tests = [self._perturbation() for _ in range(cfg.n_perturbations)]
        wins, ran, slips = np.zeros(n, int), np.zeros(n, int), [[] for _ in range(n)]
        for round_, (T_err, dy) in enumerate(tests):
            alive = [k for k in range(n) if ran[k] == round_]
            fewest_failures = min(ran[k] - wins[k] for k in alive)
            for k in alive:
                if ran[k] - wins[k] > fewest_failures:  # already behind the leaders: dropped
                    continue
                y = cands[k, :6] + dy
                done = sim.execute(dims, spec.face, spec.side, pose_from_vector(y),
                                   T_box_error=T_err, aperture_m=cands[k, 6] / 1000.0,
                                   lift_m=cfg.test_lift_m, lift_s=cfg.test_lift_s)
                ran[k] += 1
                wins[k] += done.ok
                if done.ok:
                    slips[k].append(done.slip_mm)
        slip = [float(np.mean(s)) if s else math.inf for s in slips]
        rate = [w / r if r else 0.0 for w, r in zip(wins, ran, strict=True)]
        # most successes over the full test set, then less slip, then the candidate order
        full = [k for k in range(n) if ran[k] == cfg.n_perturbations]
        order = sorted(full, key=lambda k: (-rate[k], slip[k], k))
        chosen = order[0] if order and wins[order[0]] > 0 else -1
        reason = ("nothing lifted in any test" if chosen < 0 else
                  f"{wins[chosen]}/{ran[chosen]} tests lifted, slip {slip[chosen]:.1f} mm")
        return SearchRecord(*key, cands.tolist(), wins.tolist(), ran.tolist(),
                            [s if math.isfinite(s) else math.nan for s in slip], chosen, reason)

    def run(self, specs: list[DemoSpec], progress: Callable[[], None] | None = None
            ) -> tuple[list[Demonstration], list[AttemptLog]]:
        """Search every distinct (box, face, side) of `specs`, then demonstrate the chosen
        grasp `repetitions` times (each retried up to the simulator's `max_attempts`)."""
        kept: list[Demonstration] = []
        log: list[AttemptLog] = []
        seen: set[tuple] = set()
        for spec in specs:
            key = (tuple(spec.box_dims_mm), spec.face, spec.side)
            if key in seen:
                continue
            seen.add(key)
            record = self.search(spec)
            self.searches.append(record)
            if record.chosen >= 0:
                aim = np.asarray(record.candidates[record.chosen])
                for rep in range(self.config.repetitions):
                    item = DemoSpec(spec.box_dims_mm, spec.face, spec.side, rep)
                    for k in range(self.sim.config.max_attempts):
                        demo, entry = self.sim.attempt(item, k, aim=aim[:6],
                                                       aperture_m=aim[6] / 1000.0)
                        log.append(entry)
                        if demo.success:
                            demo.meta.update(demonstrator="skilled", chosen=record.chosen,
                                             search_rate=record.successes[record.chosen]
                                             / record.tests[record.chosen])
                            kept.append(demo)
                            break
            if progress is not None:
                progress()
        return kept, log

    def summary(self) -> dict:
        """Counts of the search for summary.json."""
        chosen = [r.chosen for r in self.searches]
        return {"config": asdict(self.config), "n_searched": len(self.searches),
                "n_no_grasp": sum(c < 0 for c in chosen),
                "n_chose_scripted_aim": sum(c == 0 for c in chosen),
                "n_chose_other": sum(c > 0 for c in chosen),
                "tests_run": int(sum(sum(r.tests) for r in self.searches))}
