"""The skilled demonstrator's search: candidate ranges, racing, the robust choice, the record.

The search logic runs against a scripted simulator (no physics): which candidates lift under
which perturbation is given, so the choice can be checked exactly. One physics run checks that
a searched demonstration lifts the box and carries its search record."""

from __future__ import annotations

import numpy as np
import pytest

from box_grasping.candidates import tree_input
from box_grasping.demonstrations import Demonstration, DemoSpec, protocol, protocol_boxes
from box_grasping.sim_demonstrator import (
    AttemptLog,
    DemonstratorConfig,
    Execution,
    SimDemonstrator,
)
from box_grasping.skilled_demonstrator import (
    SkilledConfig,
    SkilledDemonstrator,
    sample_candidates,
)

SPEC = DemoSpec((60, 45, 30), "+z", "other")


class ScriptedSim:
    """Lifts when `rule(depth_mm, test index)` says so; slip = depth / 10 mm."""

    def __init__(self, rule) -> None:
        self.config = DemonstratorConfig()
        self.rule = rule
        self.calls: list[tuple[float, int]] = []
        self._test = -1
        self._errors: dict[bytes, int] = {}

    def execute(self, dims_m, face, side, T_face_hand, *, T_box_error=None, aperture_m=None,
                lift_m=None, lift_s=None) -> Execution:
        key = T_box_error.tobytes()
        test = self._errors.setdefault(key, len(self._errors))
        depth_mm = 1000.0 * T_face_hand[2, 3]
        self.calls.append((depth_mm, test))
        ok = bool(self.rule(depth_mm, test))
        return Execution(ok, "lifted" if ok else "box not lifted", 0.06 if ok else 0.0, 0.04,
                         0.0, depth_mm / 10.0, np.eye(4))

    def attempt(self, spec, attempt=0, aim=None, aperture_m=None):
        dims = tuple(np.asarray(spec.box_dims_mm) / 1000.0)
        demo = Demonstration(dims, spec.face, spec.side, np.eye(4), True, "synthetic_sim",
                             spec.repetition, {"aim": list(aim)})
        return demo, AttemptLog(spec, attempt, True, 0.15, 0.04, "lifted")


def test_candidates_start_with_the_scripted_aim_and_stay_in_their_ranges():
    cfg = SkilledConfig(n_candidates=200, aim_mm=0.0)
    x = np.array([60.0, 45.0, 30.0])
    scripted = np.array([0.0, 0.0, 15.0, 0.0, 0.0, 0.0])
    c = sample_candidates(x, scripted, 80.0, cfg, np.random.default_rng(0))
    assert c.shape == (200, 7)
    np.testing.assert_array_equal(c[0], [*scripted, 80.0])
    rest = c[1:]
    assert np.abs(rest[:, 0]).max() <= 0.3 * 60 and np.abs(rest[:, 0]).max() > 0.25 * 60
    assert np.abs(rest[:, 1]).max() <= 0.15 * 45
    assert rest[:, 2].min() >= 6.0 and rest[:, 2].max() <= 0.8 * 30
    assert np.abs(rest[:, 5]).max() <= 0.3 and np.all(rest[:, 3:5] == 0)
    assert rest[:, 6].min() >= 45 + 8 and rest[:, 6].max() <= 80.0


def test_search_chooses_the_most_robust_grasp_and_races_out_the_losers():
    # grasps deeper than 12 mm lift in every test; shallower ones only in the first
    sim = ScriptedSim(lambda depth, test: depth > 12.0 or test == 0)
    skilled = SkilledDemonstrator(sim, SkilledConfig(n_candidates=6, n_perturbations=3,
                                                     box_mm=1.0, aim_mm=0.0, aim_rad=0.0))
    r = skilled.search(SPEC)
    depths = np.array(r.candidates)[:, 2]
    robust = [k for k in range(6) if depths[k] > 12.0]
    assert robust, "the seeded draw has deep candidates"
    assert r.chosen in robust and r.successes[r.chosen] == r.tests[r.chosen] == 3
    # among the robust ones the least slip (here: the shallowest) wins
    assert depths[r.chosen] == min(depths[k] for k in robust)
    # a shallow candidate fails test 1 and is not tried again
    for k in set(range(6)) - set(robust):
        assert r.tests[k] == 2 and r.successes[k] == 1
    assert len(sim.calls) == sum(r.tests)


def test_nothing_lifted_or_a_span_beyond_the_stroke_gives_no_demonstration():
    sim = ScriptedSim(lambda depth, test: False)
    skilled = SkilledDemonstrator(sim, SkilledConfig(n_candidates=3, n_perturbations=2))
    assert skilled.search(SPEC).chosen == -1
    wide = skilled.search(DemoSpec((90, 90, 90), "+z", "short"))
    assert wide.chosen == -1 and "stroke" in wide.reason and sum(wide.tests) == 0
    kept, log = skilled.run([SPEC, DemoSpec((90, 90, 90), "+z", "short")])
    assert kept == [] and log == []


def test_run_searches_each_protocol_grasp_once_and_repeats_the_choice():
    sim = ScriptedSim(lambda depth, test: True)
    cfg = SkilledConfig(n_candidates=2, n_perturbations=1, repetitions=2)
    skilled = SkilledDemonstrator(sim, cfg)
    specs = protocol(3)[-12:]  # the smallest boxes: 4 distinct grasps, 3 repetitions each
    kept, log = skilled.run(specs)
    assert len(log) == len(kept)  # every demonstration lifted at its first attempt
    keys = [(r.box_dims_mm, r.face, r.side) for r in skilled.searches]
    assert keys == list(dict.fromkeys((s.box_dims_mm, s.face, s.side) for s in specs))
    assert {k[0] for k in keys} <= set(protocol_boxes())  # the 56 training boxes only
    assert len(kept) == 2 * len(keys) and [d.repetition for d in kept[:2]] == [0, 1]
    assert skilled.summary()["n_searched"] == len(keys)


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="n_candidates"):
        SkilledConfig(n_candidates=0).validate()
    with pytest.raises(ValueError, match="unknown fields"):
        SkilledConfig.from_dict({"n_candidate": 3})
    with pytest.raises(ValueError, match="aperture_margin_mm"):
        SkilledConfig(aperture_margin_mm=(10.0, 5.0)).validate()


def test_a_searched_demonstration_lifts_the_box_in_physics():
    cfg = SkilledConfig(n_candidates=3, n_perturbations=1, seed=2)
    with SimDemonstrator(DemonstratorConfig(seed=2, max_attempts=2)) as sim:
        kept, log = SkilledDemonstrator(sim, cfg).run([SPEC])
    assert len(kept) == 1 and kept[0].success and log[-1].success
    d = kept[0]
    assert d.meta["demonstrator"] == "skilled" and 0.0 < d.meta["search_rate"] <= 1.0
    assert d.meta["rise_m"] >= 0.8 * 0.15
    x = tree_input(np.asarray(d.box_dims_m), d.face, d.side)
    assert x[1] == pytest.approx(45.0)
