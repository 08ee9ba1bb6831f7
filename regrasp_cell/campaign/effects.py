"""Did a command take effect? One check per command kind, shared by every cell (no ROS).

A driver can answer SUCCEEDED to a command it never carried out (a dropped goal, a hand that
ignored it: `/sim_world/inject_fault` GRIPPER_IGNORE). The trial logic then must not read
the unchanged hardware as the trial's outcome (fingers "closed on nothing" at 80 mm). Each
check compares what the driver reports after the command with what the command asked for;
`effective` retries a command without effect and then ends the trial as a `Fault`, which no
cell fits or counts; every resend is published as a COMMAND_RESENT trial event (`Resend`, its
detail JSON), so the trial's bag shows which ignored command was sent again and whether that
took effect. A command answered with a failure code is not judged here: the cells handle those
as failed steps.
"""

from __future__ import annotations

import json
import math
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass
from typing import Protocol, TypeVar

import numpy as np

from .errors import Fault
from .ports import (
    EventKind,
    Gripper,
    GripperAction,
    GripperCode,
    GripperRequest,
    GripperResult,
    TactileHandAction,
    TactileHandRequest,
    TactileHandResult,
    TrialEvent,
)
from .runner import Trial

GAP_CHANGE_M = 1e-3
"""A gap change smaller than this is no finger motion (solver slack and sensor noise are
micrometres; the smallest real change, a close on a cube from its width plus clearance,
is several mm)."""

OPEN_GAP_MARGIN_M = 2e-3
"""An opening within this of the open width is open (the fingers stop at their joint limit a
fraction of a millimetre short of it)."""

CLOSED_GAP_M = 2e-3
"""A gap at most this after a close is closed on nothing (fingers touching)."""

MOVE_POSITION_TOLERANCE_M = 0.01
"""A move reached its target when it ended within this: the arm's IK tolerance (1.5 mm) plus
its actuation noise (sigma up to 1 mm per axis) leave a reached pose a few mm off, while a
move that did not happen stays where the last one ended (every commanded step is farther)."""

MOVE_ANGLE_TOLERANCE_RAD = math.radians(3.0)
"""The same for orientation: the IK tolerance is 1 degree."""

PALM_POSITION_TOLERANCE_M = 0.01
"""A tactile hand MOVE or LIFT reached its target when the palm ended within this of it."""

ARM_DRIVER = "robot_driver"
GRIPPER_DRIVER = "gripper_driver"
CAMERAS = "depth_camera"
TACTILE_HAND_DRIVER = "tactile_hand_driver"
"""The drivers a fault names (the simulated cell's node names)."""

ALREADY_OPEN = "already open: not sent"
"""The message of a gripper OPEN that was not sent (`effective_gripper`)."""

TACTILE_OPEN = "open"
TACTILE_GRASPING = "grasping"
"""The tactile driver's hand states that end an OPEN and a CLOSE."""


@dataclass(frozen=True)
class Effect:
    """Whether a command took effect, and the evidence in words (for the fault's reason)."""

    took_effect: bool
    evidence: str


def _mm(length_m: float) -> str:
    return f"{length_m * 1000:.1f} mm"


def gripper_command(action: GripperAction, what: str) -> str:
    """The command as a fault names it: `what` when it says the action, else both."""
    verb = action.name.lower()
    return what if what.startswith(verb) else f"{verb} ({what})"


def gripper_effect(action: GripperAction, gap_before_m: float | None, result: GripperResult,
                   open_width_m: float) -> Effect:
    """An OPEN took effect when the gap is at the open width or grew; a CLOSE when an object
    is held, the gap shrank, or the fingers are closed. `gap_before_m` None: not known."""
    after = result.gap_m
    before = "unknown" if gap_before_m is None else _mm(gap_before_m)
    evidence = f"gap {before} before, {_mm(after)} after"
    if gap_before_m is not None and abs(after - gap_before_m) < GAP_CHANGE_M:
        evidence = f"gap {_mm(after)} before and after"
    if action is GripperAction.OPEN:
        grew = gap_before_m is not None and after > gap_before_m + GAP_CHANGE_M
        return Effect(after >= open_width_m - OPEN_GAP_MARGIN_M or grew, evidence)
    if gap_before_m is None:
        shrank = after < open_width_m - OPEN_GAP_MARGIN_M
    else:
        shrank = after < gap_before_m - GAP_CHANGE_M
    return Effect(result.object_held or shrank or after <= CLOSED_GAP_M, evidence)


def move_effect(T_target: np.ndarray, T_reached: np.ndarray | None) -> Effect:
    """A move took effect when the hand ended within the move tolerances of its target;
    `T_reached` None (no pose reported or published) cannot be judged and passes."""
    if T_reached is None:
        return Effect(True, "no pose reported")
    distance_m = float(np.linalg.norm(T_reached[:3, 3] - T_target[:3, 3]))
    cos_angle = (np.trace(T_reached[:3, :3].T @ T_target[:3, :3]) - 1.0) / 2.0
    angle_rad = math.acos(min(1.0, max(-1.0, float(cos_angle))))
    return Effect(
        distance_m <= MOVE_POSITION_TOLERANCE_M and angle_rad <= MOVE_ANGLE_TOLERANCE_RAD,
        f"ended {_mm(distance_m)} and {math.degrees(angle_rad):.1f} deg from the target")


def capture_effect(points_m: np.ndarray) -> Effect:
    """A capture of whole camera views took effect when it returned points: the views always
    hold the table, so an empty cloud is a capture that did not happen."""
    count = len(points_m)
    return Effect(count > 0, f"{count} points")


def views_effect(dropped: tuple[str, ...]) -> Effect:
    """A crop capture took effect when every camera delivered its view: a fused cloud without
    one view is a partial capture (a pose estimate from it can fit another object)."""
    return Effect(not dropped, f"dropped {', '.join(dropped)}" if dropped else "every view")


def tactile_effect(request: TactileHandRequest, palm_target_m: np.ndarray | None,
                   result: TactileHandResult) -> Effect:
    """An OPEN took effect when the hand is open, a CLOSE when it grasps (the fingers stopped
    on contact or at their limits), a MOVE or LIFT when the palm ended within
    PALM_POSITION_TOLERANCE_M of `palm_target_m`. Without the driver's state (or a target)
    the command cannot be judged and passes."""
    state = result.state
    if state is None:
        return Effect(True, "no hand state reported")
    if request.action is TactileHandAction.OPEN:
        return Effect(state.state == TACTILE_OPEN, f"hand {state.state}")
    if request.action is TactileHandAction.CLOSE:
        return Effect(state.state == TACTILE_GRASPING, f"hand {state.state}")
    if palm_target_m is None:
        return Effect(True, "no palm target")
    distance_m = float(np.linalg.norm(state.hand_pose.position_m - palm_target_m))
    return Effect(distance_m <= PALM_POSITION_TOLERANCE_M,
                  f"palm {_mm(distance_m)} from the target")


@dataclass(frozen=True)
class Resend:
    """One resend of a command that had no effect: the detail of a COMMAND_RESENT event.

    `attempt` counts from 1 (the first send), so a resend has `attempt` >= 2 of `attempts`;
    `evidence_before` is why the attempt before had no effect, `evidence` what this one did."""

    driver: str
    command: str
    attempt: int
    attempts: int
    took_effect: bool
    evidence: str
    evidence_before: str

    def detail(self) -> str:
        """The event's reason: this resend as JSON (sorted keys)."""
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_detail(cls, detail: str) -> Resend:
        """A resend back from its event's reason; ValueError naming what is wrong."""
        try:
            fields = json.loads(detail)
            return cls(**fields)
        except (json.JSONDecodeError, TypeError) as error:
            raise ValueError(f"COMMAND_RESENT reason is no resend: {detail!r} ({error})") from error

    def event(self, trial_id: int, seed: int) -> TrialEvent:
        """The COMMAND_RESENT event of trial `trial_id`."""
        return TrialEvent(EventKind.COMMAND_RESENT, trial_id, seed, "", reason=self.detail())


class TrialEvents(Protocol):
    """Where a cell's trial logic publishes its own trial events (the campaign's event stream,
    /trial_events, numbered with the engine's)."""

    def event(self, event: TrialEvent) -> None: ...


def publish_resend(events: TrialEvents, trial: Trial | None, resend: Resend) -> None:
    """Publish `resend` as a COMMAND_RESENT event of the open trial (of trial 0 when none is
    open: a command between trials, as a recovery's)."""
    events.event(resend.event(trial.trial_id if trial else 0, trial.seed if trial else 0))


R = TypeVar("R")


async def effective(attempt: Callable[[], Awaitable[tuple[R, Effect]]], *, retries: int,
                    driver: str, command: str, resent: Callable[[Resend], None]) -> R:
    """The result of the first of `1 + retries` attempts that took effect; a `Fault` naming
    the driver, the command and the last attempt's evidence when none did. Each resend is
    handed to `resent` once its attempt has answered."""
    effect = Effect(False, "not attempted")
    attempts = 1 + retries
    for number in range(1, attempts + 1):
        before = effect
        result, effect = await attempt()
        if number > 1:
            resent(Resend(driver, command, number, attempts, effect.took_effect,
                          effect.evidence, before.evidence))
        if effect.took_effect:
            return result
    raise Fault(f"{driver}: {command} had no effect ({effect.evidence})")


async def effective_gripper(gripper: Gripper, request: GripperRequest, what: str, *,
                            retries: int, open_width_m: float,
                            judge: Callable[[GripperResult], None],
                            resent: Callable[[Resend], None]) -> GripperResult:
    """Send a gripper command until it takes effect (`effective`, judged by `gripper_effect`
    against the gap before each attempt); `judge` raises the cell's StepFailed for a result
    code it does not accept, before the effect is looked at.

    An OPEN to the open width of fingers a fresh reading shows open is not sent: it would do
    nothing, and an ignored one would look the same as one carried out (its trial could not be
    told from one whose command was lost)."""
    if request.action is GripperAction.OPEN and request.width_m >= open_width_m - OPEN_GAP_MARGIN_M:
        state = await gripper.fresh_state()
        if state.gap_m >= open_width_m - OPEN_GAP_MARGIN_M:
            return GripperResult(GripperCode.SUCCEEDED, ALREADY_OPEN, state.gap_m,
                                 state.object_held)
    latest = gripper.latest_state()
    gap_before_m = None if latest is None else latest.gap_m

    async def attempt() -> tuple[GripperResult, Effect]:
        nonlocal gap_before_m
        result = await gripper.command(request, what)
        judge(result)
        effect = gripper_effect(request.action, gap_before_m, result, open_width_m)
        gap_before_m = result.gap_m
        return result, effect

    return await effective(attempt, retries=retries, driver=GRIPPER_DRIVER,
                           command=gripper_command(request.action, what), resent=resent)
