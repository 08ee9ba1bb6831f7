"""A minimal cell on the campaign engine (the worked example of docs/architecture.md).

The pick survey measures how often a top-down pick of a queue cube holds when the hand's yaw
is off by a random angle: each trial locates a cube in the queue, picks it with a yaw offset
drawn from the trial's seed, checks the grasp after the lift, and puts the cube back where it
was. Failures (a move, the gripper, perception) end the trial with their outcome; the
recovery opens the hand and goes home.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from regrasp_cell.campaign import (
    Arm,
    Cameras,
    Clock,
    EstimateQuery,
    Gripper,
    GripperAction,
    GripperCode,
    GripperRequest,
    Handler,
    MoveCode,
    MoveRequest,
    PoseEstimator,
    Roles,
    StepFailed,
    Trial,
    param,
)
from regrasp_cell.campaign.config import CampaignConfig
from regrasp_cell.fsm.machine import Machine, Transition
from regrasp_cell.geometry import lifted, retreat, top_down_hand
from regrasp_cell.regrasp.task import queue_roi
from regrasp_cell.sim.scene import SceneConfig

State = enum.Enum("State", "IDLE BEGIN LOCATE PICK CHECK PUT_BACK RECORD RECOVER FINISHED")
Trigger = enum.Enum("Trigger", "START DONE FOUND PICKED HELD MISSED PUT NEXT ABORT RECOVERED "
                               "FAILED")
_S, _T = State, Trigger
TRANSITIONS = (
    Transition(_S.IDLE, _T.START, _S.BEGIN), Transition(_S.BEGIN, _T.DONE, _S.FINISHED),
    Transition(_S.BEGIN, _T.FOUND, _S.LOCATE), Transition(_S.LOCATE, _T.FOUND, _S.PICK),
    Transition(_S.PICK, _T.PICKED, _S.CHECK), Transition(_S.CHECK, _T.HELD, _S.PUT_BACK),
    Transition(_S.CHECK, _T.MISSED, _S.RECORD), Transition(_S.PUT_BACK, _T.PUT, _S.RECORD),
    *(Transition(s, _T.FAILED, _S.RECOVER) for s in (_S.LOCATE, _S.PICK, _S.CHECK,
                                                      _S.PUT_BACK)),
    Transition(_S.RECOVER, _T.RECOVERED, _S.RECORD), Transition(_S.RECOVER, _T.FAILED, _S.RECORD),
    Transition(_S.RECORD, _T.NEXT, _S.BEGIN), Transition(_S.RECORD, _T.ABORT, _S.FINISHED),
)
ROLES = Roles(idle=_S.IDLE, begin=_S.BEGIN, record=_S.RECORD, finished=_S.FINISHED,
              start=_T.START, failed=_T.FAILED, next=_T.NEXT, abort=_T.ABORT)


class Outcome(enum.StrEnum):
    HELD = "held"
    MISSED = "missed"
    NO_CUBE = "no_cube"
    FAILED = "failed"


@dataclass(frozen=True)
class PickSurveyConfig(CampaignConfig):
    cell: str = param("pick_survey", "cell name in events and status")
    campaign: str = param("pick_survey", "campaign name: folder under the recorder's bag root")
    trials: int = param(20, "campaign size")
    object: str = param("cube", "catalog name of the cube")
    yaw_offset_rad: float = param(0.3, "the hand's yaw offset is uniform in +- this (rad)")
    approach_m: float = param(0.06, "pre-grasp distance above the grasp (m)")
    lift_m: float = param(0.08, "lift after the close (m)")
    home_xyz_m: list[float] = param([0.40, 0.0, 0.35], "top-down hand home position (m)")


@dataclass
class PickTrial(Trial):
    yaw_offset_rad: float = 0.0
    T_world_cube: np.ndarray | None = None


class PickRecords(Protocol):
    def publish(self, trial: PickTrial) -> None: ...


@dataclass(frozen=True)
class PickSurveyPorts:
    clock: Clock
    arm: Arm
    gripper: Gripper
    cameras: Cameras
    estimator: PoseEstimator
    records: PickRecords


class PickSurvey:
    """The pick survey's trial logic (a `TrialLogic` for CampaignRunner)."""

    roles, failure_outcome, unit = ROLES, Outcome.FAILED, "trial"

    def __init__(self, config: PickSurveyConfig, scene: SceneConfig,
                 ports: PickSurveyPorts) -> None:
        self.config, self.scene, self.ports = config, scene, ports
        self.trial: PickTrial | None = None
        self.held = 0

    def machine(self) -> Machine:
        return Machine(TRANSITIONS, State.IDLE)

    def handlers(self) -> Mapping[State, Handler]:
        return {State.BEGIN: self._begin, State.LOCATE: self._locate, State.PICK: self._pick,
                State.CHECK: self._check, State.PUT_BACK: self._put_back,
                State.RECOVER: self._recover}

    def planned(self) -> int:
        return self.config.trials

    def open_trial(self, trial_id: int) -> PickTrial | None:
        if trial_id >= self.config.trials:
            return None
        seed = self.config.seed + trial_id
        offset = np.random.default_rng(seed).uniform(-1.0, 1.0) * self.config.yaw_offset_rad
        self.trial = PickTrial(trial_id, seed, self.ports.clock.now_ns(),
                               yaw_offset_rad=float(offset))
        return self.trial

    def start_reason(self, trial: Trial) -> str:
        return f"seed {trial.seed}"

    async def close_trial(self, trial: Trial) -> None:
        assert isinstance(trial, PickTrial)
        self.held += trial.outcome == Outcome.HELD
        self.ports.records.publish(trial)

    def counts_as_failure(self, trial: Trial) -> bool:
        return trial.failed

    def status_message(self) -> str:
        return f"held {self.held}"

    def progress_note(self) -> str:
        return self.status_message()

    async def _move(self, T_world_hand: np.ndarray, what: str) -> None:
        result = await self.ports.arm.move(MoveRequest(T_world_hand), f"move to {what}")
        if result.code is not MoveCode.SUCCEEDED:
            raise StepFailed(f"move to {what}: {result.code.name} {result.message}")

    async def _gripper(self, action: GripperAction, what: str) -> None:
        result = await self.ports.gripper.command(GripperRequest(action), what)
        if result.code not in (GripperCode.SUCCEEDED, GripperCode.TIMEOUT):
            raise StepFailed(f"{what}: {result.code.name} {result.message}")

    def _grasp_pose(self) -> np.ndarray:
        assert self.trial is not None and self.trial.T_world_cube is not None
        T_cube = self.trial.T_world_cube
        yaw = math.atan2(T_cube[1, 0], T_cube[0, 0]) + self.trial.yaw_offset_rad
        return top_down_hand(T_cube[:3, 3], yaw)

    async def _begin(self) -> tuple[Trigger, str]:
        if self.trial is None:
            return Trigger.DONE, f"{self.config.trials} trials recorded"
        return Trigger.FOUND, f"yaw offset {self.trial.yaw_offset_rad:.3f} rad"

    async def _locate(self) -> tuple[Trigger, str]:
        assert self.trial is not None
        roi_min, roi_max = queue_roi(self.scene.cubes)
        capture = await self.ports.cameras.capture(roi_min, roi_max, "capture the queue")
        answer = await self.ports.estimator.estimate(
            EstimateQuery(self.config.object, roi_min, roi_max, cloud=capture.cloud),
            "estimate the queue cube")
        if not (capture.success and answer.success):
            raise StepFailed(f"no cube located: {capture.message or answer.message}",
                             Outcome.NO_CUBE)
        self.trial.T_world_cube = answer.T_world_object
        return Trigger.FOUND, "cube located"

    async def _pick(self) -> tuple[Trigger, str]:
        T_grasp = self._grasp_pose()
        await self._gripper(GripperAction.OPEN, "open")
        await self._move(retreat(T_grasp, self.config.approach_m), "the pre-grasp")
        await self._move(T_grasp, "the grasp")
        await self._gripper(GripperAction.CLOSE, "close")
        await self._move(lifted(T_grasp, self.config.lift_m), "the lift")
        return Trigger.PICKED, "closed and lifted"

    async def _check(self) -> tuple[Trigger, str]:
        assert self.trial is not None
        held = (await self.ports.gripper.fresh_state()).object_held
        self.trial.outcome = Outcome.HELD if held else Outcome.MISSED
        return (Trigger.HELD, "held") if held else (Trigger.MISSED, "fingers closed on nothing")

    async def _put_back(self) -> tuple[Trigger, str]:
        T_grasp = self._grasp_pose()
        await self._move(T_grasp, "the queue place")
        await self._gripper(GripperAction.OPEN, "release")
        await self._move(retreat(T_grasp, self.config.approach_m), "the retreat")
        return Trigger.PUT, "cube back in the queue"

    async def _recover(self) -> tuple[Trigger, str]:
        try:
            await self._gripper(GripperAction.OPEN, "open to recover")
            await self._move(top_down_hand(self.config.home_xyz_m), "home")
        except StepFailed as error:
            return Trigger.FAILED, f"recovery incomplete: {error}"
        return Trigger.RECOVERED, "hand open at home"
