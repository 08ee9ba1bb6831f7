"""Test doubles of the campaign ports (`regrasp_cell.campaign.ports`): no ROS, no physics.

Every fake answers at once on a simulated clock that only moves when the trial logic sleeps
or a command takes time (`FakeClock`), so a campaign is a plain `asyncio.run` of
`CampaignRunner.run()`, deterministic and fast. The arm, gripper, cameras, estimator and world
of the regrasp cell act on `regrasp_cell.testing.fake_world.FakeWorld` (kinematic cubes and a
hand with scripted outcomes); what the trial logic asked for is kept for the tests
(`FakeArm.requests`, `FakeGripper.requests`, `FakeCampaignLog.events`, ...). Faults are
scripted per port: `FakeArm.failures` (codes the next moves end with), `FakeArm.gone`
(moves that find the driver gone: a Fault), `FakeArm.ignored` and `FakeGripper.ignored`
(commands answered SUCCEEDED that do nothing; the gripper's among those `ignore_when`
picks), `FakeEstimator` via the world's `estimate_failures`, `FakeWorld.refuse` (services
answering success=false),
`FakeCampaignLog.lose` (ended trials the recorder does not hold) and `.storage_error` (a
recorder that cannot write).
"""

from __future__ import annotations

import asyncio
import json
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from regrasp_cell.campaign import (
    Capture,
    EstimateFailure,
    EstimateQuery,
    Fault,
    GripperAction,
    GripperCode,
    GripperReading,
    GripperRequest,
    GripperResult,
    MoveCode,
    MoveRequest,
    MoveResult,
    PoseEstimate,
    StepFailed,
)
from regrasp_cell.campaign.effects import Resend
from regrasp_cell.campaign.ports import CampaignStatus, EventKind, TrialEvent
from regrasp_cell.testing.fake_world import FakeWorld

MOVE_S = 0.5  # simulated seconds a fake move takes
GRIP_S = 0.2  # simulated seconds a fake gripper command takes


class FakeClock:
    """Simulated time that advances only by `sleep` and by `advance` (the fakes' commands)."""

    def __init__(self, start_s: float = 1000.0) -> None:
        self.ns = int(start_s * 1e9)

    def now_ns(self) -> int:
        return self.ns

    def advance(self, seconds: float) -> None:
        self.ns += int(seconds * 1e9)

    async def sleep(self, seconds: float) -> None:
        self.advance(seconds)
        await asyncio.sleep(0)


@dataclass
class FakeCampaignLog:
    """The recorder handshake, event stream and check of ended trials: `next_trial_id` is what
    the index says; `lose` and `storage_error` script a recorder that loses trials or cannot
    write."""

    next_trial_id: int = 0
    refuse: str = ""  # non-empty: open() fails with this reason (no recorder)
    lose: list[int] = field(default_factory=list)  # trial ids lost, once per entry
    storage_error: str = ""  # non-empty: every check of an ended trial is this Fault
    events: list[TrialEvent] = field(default_factory=list)
    statuses: list[CampaignStatus] = field(default_factory=list)
    lines: list[tuple[str, str]] = field(default_factory=list)
    checked: list[int] = field(default_factory=list)  # the trial ids indexed() was asked
    settled: int = 0

    async def open(self) -> int:
        if self.refuse:
            raise StepFailed(f"bag recorder: {self.refuse}")
        return self.next_trial_id

    async def indexed(self, trial_id: int) -> bool:
        self.checked.append(trial_id)
        await asyncio.sleep(0)
        if self.storage_error:
            raise Fault(f"bag recorder: {self.storage_error}")
        if trial_id in self.lose:
            self.lose.remove(trial_id)
            return False
        return True

    async def settle(self) -> None:
        self.settled += 1

    def event(self, event: TrialEvent) -> None:
        self.events.append(event)

    def status(self, status: CampaignStatus) -> None:
        self.statuses.append(status)

    def info(self, message: str) -> None:
        self.lines.append(("info", message))

    def warning(self, message: str) -> None:
        self.lines.append(("warning", message))

    def error(self, message: str) -> None:
        self.lines.append(("error", message))

    def ended(self) -> list[TrialEvent]:
        return [e for e in self.events if e.kind is EventKind.TRIAL_ENDED]

    def resends(self) -> list[tuple[int, Resend]]:
        """(trial id, resend) of each COMMAND_RESENT event, in order."""
        return [(e.trial_id, Resend.from_detail(e.reason)) for e in self.events
                if e.kind is EventKind.COMMAND_RESENT]

    def states(self, trial_id: int) -> list[str]:
        """The states trial `trial_id` entered, in order."""
        return [e.state for e in self.events
                if e.kind is EventKind.STATE_ENTERED and e.trial_id == trial_id]


class FakeArm:
    """Moves the fake world's hand at once (MOVE_S of simulated time each)."""

    def __init__(self, world: FakeWorld, clock: FakeClock) -> None:
        self.world = world
        self.clock = clock
        self.failures: deque[MoveCode] = deque()  # the next moves end with these codes
        self.gone = 0  # the next this many moves raise a Fault: the driver is gone
        self.ignored = 0  # the next this many moves answer SUCCEEDED where the hand already is
        self.fail_when: Callable[[FakeWorld, np.ndarray], bool] = lambda world, target: True
        self.requests: list[tuple[MoveRequest, bool]] = []  # (request, cube held)

    def tool_pose(self) -> np.ndarray | None:
        return np.array(self.world.T_world_hand)

    async def move(self, request: MoveRequest, what: str) -> MoveResult:
        self.requests.append((request, self.world.held is not None))
        self.clock.advance(MOVE_S)
        await asyncio.sleep(0)
        if self.gone > 0:
            self.gone -= 1
            raise Fault(f"{what}: its server is gone (scripted)")
        if self.failures and self.fail_when(self.world, request.T_world_hand):
            return MoveResult(self.failures.popleft(), "scripted", None)
        if self.ignored > 0:
            self.ignored -= 1
            return MoveResult(MoveCode.SUCCEEDED, "", np.array(self.world.T_world_hand))
        self.world.move(request.T_world_hand)
        return MoveResult(MoveCode.SUCCEEDED, "", np.array(self.world.T_world_hand))


class FakeGripper:
    """Opens and closes the fake world's fingers (GRIP_S each)."""

    def __init__(self, world: FakeWorld, clock: FakeClock) -> None:
        self.world = world
        self.clock = clock
        self.ignored = 0  # the next this many commands answer SUCCEEDED and do nothing
        self.ignore_when: Callable[[FakeWorld, GripperRequest], bool] = (
            lambda world, request: True)  # which commands `ignored` counts
        self.close_timeouts = 0  # the next closes answer TIMEOUT (fingers still creeping)
        self.requests: list[tuple[GripperRequest, bool]] = []  # (request, cube held)

    def latest_state(self) -> GripperReading | None:
        return GripperReading(self.clock.now_ns(), self.world.gap_m,
                              self.world.held is not None)

    async def fresh_state(self) -> GripperReading:
        await asyncio.sleep(0)
        return self.latest_state()  # type: ignore[return-value]

    async def command(self, request: GripperRequest, what: str) -> GripperResult:
        self.requests.append((request, self.world.held is not None))
        self.clock.advance(GRIP_S)
        await asyncio.sleep(0)
        code = GripperCode.SUCCEEDED
        if self.ignored > 0 and self.ignore_when(self.world, request):
            self.ignored -= 1
        elif request.action is GripperAction.OPEN:
            self.world.open()
        else:
            self.world.close()
            if self.close_timeouts > 0:
                self.close_timeouts -= 1
                code = GripperCode.TIMEOUT
        return GripperResult(code, "", self.world.gap_m, self.world.held is not None)


class FakeCameras:
    """A capture always works; the cloud is the crop box (the fake estimator reads it)."""

    def __init__(self) -> None:
        self.failures = 0  # the next this many captures fail
        self.drops: deque[tuple[str, ...]] = deque()  # cameras missing from the next captures
        self.captures = 0

    async def capture(self, roi_min: np.ndarray, roi_max: np.ndarray, what: str) -> Capture:
        await asyncio.sleep(0)
        self.captures += 1
        if self.failures > 0:
            self.failures -= 1
            return Capture(False, "scripted: camera frame lost")
        dropped = self.drops.popleft() if self.drops else ()
        return Capture(True, "", (np.array(roi_min), np.array(roi_max)), dropped)


class FakeEstimator:
    """Estimates from the fake world (noisy, seeded; scripted failures per region)."""

    def __init__(self, world: FakeWorld) -> None:
        self.world = world
        self.queries: list[EstimateQuery] = []

    async def estimate(self, query: EstimateQuery, what: str) -> PoseEstimate:
        self.queries.append(query)
        await asyncio.sleep(0)
        roi = None if not (np.any(query.roi_min != 0) or np.any(query.roi_max != 0)) else (
            np.asarray(query.roi_min), np.asarray(query.roi_max))
        T, failure = self.world.estimate(roi)
        if T is None:
            code = EstimateFailure(int(failure))
            message = ("scripted failure" if code is EstimateFailure.POOR_FITNESS
                       else "no cube in the crop box")
            return PoseEstimate(False, code, message, None, 0.2)
        return PoseEstimate(True, EstimateFailure.NONE, "", T, 0.95)


class FakeWorldPorts:
    """The world's operator services over the fake world."""

    def __init__(self, world: FakeWorld) -> None:
        self.world = world
        self.refuse: dict[str, str] = {}  # service ("spawn", "remove", ...) -> refusal message
        self.randomized_seeds: list[int] = []
        # displacements (m, world) of the cube in play at the next randomizes, one each: a
        # disturbance between two trials
        self.nudges: deque[np.ndarray] = deque()

    def _refused(self, service: str, what: str) -> None:
        if service in self.refuse:
            raise StepFailed(f"{what}: {self.refuse[service]}")

    async def spawn(self, kind: str, T_world_object: np.ndarray, what: str) -> str:
        self._refused("spawn", what)
        try:
            return self.world.spawn(kind, T_world_object)
        except ValueError as error:
            raise StepFailed(f"{what}: {error}") from error

    async def remove(self, name: str, what: str) -> None:
        self._refused("remove", what)
        try:
            self.world.remove(name)
        except ValueError as error:
            raise StepFailed(f"{what}: {error}") from error

    async def randomize(self, seed: int, what: str) -> str:
        self._refused("randomize", what)
        self.randomized_seeds.append(seed)
        if self.nudges:
            self.world.nudge(self.nudges.popleft())
        return json.dumps({"fake": True, "seed": seed})

    async def object_names(self, what: str) -> list[str]:
        self._refused("get_object_poses", what)
        return sorted(self.world.poses())

    async def true_poses(self) -> dict[str, np.ndarray] | None:
        return None if "get_object_poses" in self.refuse else self.world.poses()

    def hidden_params(self) -> str:
        return json.dumps({"fake": True, "seed": self.world.seed})


@dataclass
class FakeRecords:
    """Keeps the published trial records."""

    records: list[Any] = field(default_factory=list)

    def publish(self, record: Any) -> None:
        self.records.append(record)
