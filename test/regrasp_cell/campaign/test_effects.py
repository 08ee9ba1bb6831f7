"""The command-effect checks: real outcomes pass, commands that did nothing do not."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from regrasp_cell.campaign import (
    FAULT_OUTCOME,
    Fault,
    GripperAction,
    GripperCode,
    GripperRequest,
    GripperResult,
    QuatPose,
    TactileHandAction,
    TactileHandCode,
    TactileHandRequest,
    TactileHandResult,
    TactileReading,
)
from regrasp_cell.campaign.effects import (
    ALREADY_OPEN,
    Effect,
    Resend,
    capture_effect,
    effective,
    effective_gripper,
    gripper_effect,
    move_effect,
    tactile_effect,
)
from regrasp_cell.campaign.ports import EventKind
from regrasp_cell.testing.fake_ports import FakeClock, FakeGripper
from regrasp_cell.testing.fake_world import FakeWorld

OPEN_M = 0.08
OPEN, CLOSE = GripperAction.OPEN, GripperAction.CLOSE


def grip(gap_m: float, held: bool = False) -> GripperResult:
    return GripperResult(GripperCode.SUCCEEDED, "", gap_m, held)


@pytest.mark.parametrize(("action", "before_m", "after_m", "held", "took"), [
    (CLOSE, 0.08, 0.08, False, False),  # ignored: nothing moved
    (CLOSE, 0.08, 0.0, False, True),  # closed on nothing: a real outcome
    (CLOSE, 0.08, 0.05, True, True),  # closed on a cube
    (CLOSE, 0.0, 0.0, False, True),  # already closed
    (CLOSE, None, 0.08, False, False),
    (CLOSE, None, 0.05, True, True),
    (OPEN, 0.05, 0.05, True, False),  # ignored release: the cube is still held
    (OPEN, 0.05, 0.0799, False, True),
    (OPEN, 0.08, 0.08, False, True),  # already open
    (OPEN, 0.03, 0.06, False, True),  # grew, stopped short (a finger against something)
    (OPEN, None, 0.05, False, False),
])
def test_gripper_effect(action: GripperAction, before_m: float | None, after_m: float,
                        held: bool, took: bool) -> None:
    assert gripper_effect(action, before_m, grip(after_m, held), OPEN_M).took_effect is took


def test_gripper_evidence_names_the_gap() -> None:
    effect = gripper_effect(CLOSE, 0.0801, grip(0.0800), OPEN_M)
    assert effect == Effect(False, "gap 80.0 mm before and after")


def pose(x_m: float, yaw_rad: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw_rad), -math.sin(yaw_rad)], [math.sin(yaw_rad), math.cos(yaw_rad)]]
    T[0, 3] = x_m
    return T


def test_move_effect() -> None:
    assert move_effect(pose(0.4), pose(0.404, math.radians(1.0))).took_effect
    far = move_effect(pose(0.4), pose(0.34))
    assert not far.took_effect and far.evidence == "ended 60.0 mm and 0.0 deg from the target"
    assert not move_effect(pose(0.4), pose(0.4, math.radians(30.0))).took_effect
    assert move_effect(pose(0.4), None).took_effect


def test_capture_effect() -> None:
    assert capture_effect(np.zeros((5, 3))).took_effect
    assert capture_effect(np.zeros((0, 3))) == Effect(False, "0 points")


def hand(state: str, palm_m: tuple[float, float, float]) -> TactileHandResult:
    reading = TactileReading(
        stamp_ns=0, frame_id="world", fingers=("f",), forces_n=np.zeros((1, 3)),
        in_contact=np.zeros(1, bool), contact_finger=np.zeros(0, int),
        contact_points_m=np.zeros((0, 3)), contact_normals=np.zeros((0, 3)),
        hand_pose=QuatPose(np.array(palm_m), np.array([0.0, 0.0, 0.0, 1.0])), state=state)
    return TactileHandResult(TactileHandCode.SUCCEEDED, "", reading)


def test_tactile_effect() -> None:
    close = TactileHandRequest(TactileHandAction.CLOSE)
    assert tactile_effect(close, None, hand("grasping", (0, 0, 0))).took_effect
    assert tactile_effect(close, None, hand("open", (0, 0, 0))) == Effect(False, "hand open")
    opening = TactileHandRequest(TactileHandAction.OPEN)
    assert not tactile_effect(opening, None, hand("grasping", (0, 0, 0))).took_effect
    move = TactileHandRequest(TactileHandAction.MOVE)
    target = np.array([0.4, 0.0, 0.2])
    assert tactile_effect(move, target, hand("open", (0.4, 0.0, 0.205))).took_effect
    assert not tactile_effect(move, target, hand("open", (0.4, 0.0, 0.3))).took_effect
    no_state = TactileHandResult(TactileHandCode.SUCCEEDED, "")
    assert tactile_effect(move, target, no_state).took_effect


def test_effective_retries_then_faults() -> None:
    answers = iter([Effect(False, "a"), Effect(True, "b")])
    calls: list[int] = []

    async def attempt() -> tuple[int, Effect]:
        calls.append(1)
        return len(calls), next(answers)

    resent: list[Resend] = []
    assert asyncio.run(effective(attempt, retries=1, driver="d", command="c",
                                 resent=resent.append)) == 2
    assert resent == [Resend("d", "c", 2, 2, True, "b", "a")]

    async def never() -> tuple[int, Effect]:
        calls.append(1)
        return 0, Effect(False, "gap 80.0 mm before and after")

    calls.clear()
    resent.clear()
    reason = r"^d: c had no effect \(gap 80\.0 mm before and after\)$"
    with pytest.raises(Fault, match=reason) as error:
        asyncio.run(effective(never, retries=2, driver="d", command="c", resent=resent.append))
    assert error.value.outcome == FAULT_OUTCOME and len(calls) == 3
    assert [(r.attempt, r.took_effect) for r in resent] == [(2, False), (3, False)]


def test_a_first_attempt_with_effect_is_no_resend() -> None:
    async def attempt() -> tuple[int, Effect]:
        return 7, Effect(True, "moved")

    resent: list[Resend] = []
    assert asyncio.run(effective(attempt, retries=2, driver="d", command="c",
                                 resent=resent.append)) == 7
    assert resent == []


def test_a_resend_round_trips_through_its_event() -> None:
    resend = Resend("gripper_driver", "close at regrasp", 2, 3, True, "gap 80.0 mm before, "
                    "31.0 mm after", "gap 80.0 mm before and after")
    event = resend.event(trial_id=4, seed=104)
    assert event.kind is EventKind.COMMAND_RESENT and (event.trial_id, event.seed) == (4, 104)
    assert Resend.from_detail(event.reason) == resend
    with pytest.raises(ValueError, match="no resend"):
        Resend.from_detail('{"driver": "gripper_driver"}')
    with pytest.raises(ValueError, match="no resend"):
        Resend.from_detail("gripper_driver: close resent")


def _open(gripper: FakeGripper) -> GripperResult:
    def judge(result: GripperResult) -> None:
        assert result.code is GripperCode.SUCCEEDED

    return asyncio.run(effective_gripper(
        gripper, GripperRequest(OPEN, width_m=OPEN_M), "open before the grasp", retries=1,
        open_width_m=OPEN_M, judge=judge, resent=pytest.fail))


def test_an_open_of_open_fingers_is_not_sent() -> None:
    world = FakeWorld(initial_cubes=0)
    gripper = FakeGripper(world, FakeClock())
    result = _open(gripper)
    assert gripper.requests == [] and result.message == ALREADY_OPEN
    assert result.gap_m == pytest.approx(OPEN_M)
    world.gap_m = 0.03
    result = _open(gripper)
    assert [r.action for r, _ in gripper.requests] == [OPEN] and result.message == ""
    assert result.gap_m == pytest.approx(OPEN_M)
