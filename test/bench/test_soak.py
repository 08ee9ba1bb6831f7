"""The soak bench's classification of trials (bench/soak.py), on records built by hand: no
nodes, no bags."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from regrasp_cell.campaign.effects import GRIPPER_DRIVER, Resend
from regrasp_cell.sim.scene import SceneConfig

_SPEC = importlib.util.spec_from_file_location(
    "soak", Path(__file__).resolve().parents[2] / "bench" / "soak.py")
soak = importlib.util.module_from_spec(_SPEC)
sys.modules["soak"] = soak  # its dataclasses look their module up
_SPEC.loader.exec_module(soak)

S = 10**9  # ns


def resend(stamp_s: float, attempt: int = 2, took_effect: bool = True,
           command: str = "close at regrasp", driver: str = GRIPPER_DRIVER
           ) -> tuple[int, Resend]:
    return int(stamp_s * S), Resend(driver, command, attempt, 3, took_effect, "gap 31.0 mm",
                                    "gap 80.0 mm before and after")


def fault(name: str, stamp_s: float) -> SimpleNamespace:
    values = [SimpleNamespace(key="sim_stamp_ns", value=str(int(stamp_s * S)))]
    return SimpleNamespace(name=name, values=values)


RATES = fault(soak.FAULT_RATES_NAME, 0.0)
IGNORE, NUDGE = "sim_world/gripper_ignore", "sim_world/nudge"


def test_an_ignore_answered_by_a_later_resend_with_effect_is_answered() -> None:
    assert soak.unanswered_ignores([10 * S], [resend(10.4)]) == []


def test_an_ignore_without_a_resend_after_it_is_unanswered() -> None:
    assert soak.unanswered_ignores([10 * S], []) == [10 * S]
    assert soak.unanswered_ignores([10 * S], [resend(9.0)]) == [10 * S]  # before it
    arm = resend(10.4, driver="robot_driver", command="move to regrasp")
    assert soak.unanswered_ignores([10 * S], [arm]) == [10 * S]


def test_each_resend_answers_one_ignore() -> None:
    assert soak.unanswered_ignores([10 * S, 20 * S], [resend(10.4)]) == [20 * S]
    assert soak.unanswered_ignores([10 * S, 20 * S], [resend(10.4), resend(20.3)]) == []


def test_a_resend_without_effect_answers_only_with_the_next_attempt_recorded() -> None:
    # the close was ignored, its resend too, the third attempt took effect
    chain = [resend(10.4, attempt=2, took_effect=False), resend(10.8, attempt=3)]
    assert soak.unanswered_ignores([10 * S, int(10.5 * S)], chain) == []
    broken = [resend(10.4, attempt=2, took_effect=False)]
    assert soak.unanswered_ignores([10 * S], broken) == [10 * S]


def record(outcome: str, s: tuple[float, float, float] = (5.0, 1.0, 0.1)) -> SimpleNamespace:
    s_arr, off = np.array(s), np.array([0.5, -0.5, 0.05])  # estimates within tolerance
    return SimpleNamespace(outcome=outcome, s=s_arr, s_true=s_arr + off, s_next=s_arr,
                           s_next_true=s_arr + off)


def check(rec: SimpleNamespace, faults: list, resends: list) -> tuple[str | None, bool]:
    return soak.check_trial(rec, None, faults, resends, 10.0, 0.2, SceneConfig())


def test_a_grasp_whose_ignored_close_was_resent_is_not_mislabeled() -> None:
    assert check(record("grasped"), [RATES, fault(IGNORE, 10.0)], [resend(10.4)]) == (None, True)


def test_a_grasp_with_an_unanswered_ignore_stays_mislabeled() -> None:
    why, checked = check(record("grasped"), [RATES, fault(IGNORE, 10.0), fault(IGNORE, 30.0)],
                         [resend(10.4)])
    assert checked and why == ("grasped: fault log: 1 of 2 ignored gripper commands without a "
                               "resend that took effect")


def test_a_nudge_is_judged_by_the_truth_at_the_use_of_s() -> None:
    assert check(record("grasped"), [RATES, fault(NUDGE, 12.0)], []) == (None, True)
    moved = record("grasped")
    moved.s_true = moved.s + np.array([12.0, 0.0, 0.0])  # the cube moved after s was measured
    why, checked = check(moved, [RATES, fault(NUDGE, 12.0)], [])
    assert checked and why is not None and why.startswith("grasped: s ")
    assert math.isclose(float(moved.s_true[0] - moved.s[0]), 12.0)


def test_an_out_of_plane_grasp_is_judged_by_the_truth_at_its_look() -> None:
    tilted = record("out_of_plane")
    tilted.s_next = None
    assert check(tilted, [RATES], []) == (None, True)
    # the nearest true cube lies in the queue, not in the hand
    tilted.s_next_true = np.array([214.6, -123.8, 0.0])
    why, checked = check(tilted, [RATES], [])
    assert checked and why == ("out_of_plane: no true cube in the hand (the nearest 248 mm "
                               "from the hand centre)")


def test_a_grasp_without_truth_at_its_look_is_unchecked_not_mislabeled() -> None:
    rec = record("grasped")
    rec.s_next_true = None
    assert check(rec, [RATES], []) == (None, False)
    rec.s_next_true = np.full(3, np.nan)
    assert check(rec, [RATES], []) == (None, False)


def test_cubes_lying_by_the_edge_are_counted_at_any_height_and_no_others() -> None:
    from regrasp_cell.regrasp.task import platform_edge

    scene = SceneConfig()
    edge = platform_edge(scene)

    def at(x_mm: float, y_mm: float, z_mm: float) -> SimpleNamespace:
        p = edge.to_world(np.array([x_mm, y_mm, z_mm]) * 1e-3)
        return SimpleNamespace(position=SimpleNamespace(x=p[0], y=p[1], z=p[2]))

    # a pile of three at the foot (the top one at a platform cube's height), a cube on the
    # platform, one far from the edge on the table, and the hand's tool frame
    names = ["cube_1", "cube_2", "cube_3", "cube_4", "cube_5", "panda_hand"]
    poses = [at(-26, 3, -75), at(-26, 3, -25), at(-26, 3, 25), at(30, 0, 25),
             at(-150, 0, -75), at(-26, 3, 25)]
    truth = SimpleNamespace(names=names, poses=poses)
    assert soak.cubes_beside_edge(truth, scene) == 3
