"""The Panda parallel-jaw hand: open, close to a width with a force limit, held-object test.

A JOINT_GEAR constraint (gearRatio -1) couples the two finger joints so they stay symmetric and
a grasped object does not creep between them for numerical reasons (measured: 0.5 mm slip in
5 s without it, none with it). The finger motors are position controlled with the force limit
as their maximum force, so the grip force on an object is the commanded force. The gripper
reads the trial's force scale and the armed "command ignored" faults through
:class:`GripperScene` (a :class:`~regrasp_cell.sim.world.SimWorld` is one).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pybullet as p

from regrasp_cell.sim.hands import hand_spec
from regrasp_cell.sim.physics import Physics
from regrasp_cell.sim.randomization import HiddenParams
from regrasp_cell.sim.robot import FINGER_JOINTS, PandaArm
from regrasp_cell.sim.scene import SceneConfig

MAX_WIDTH_M = 0.08  # the stock Panda hand's stroke; `PandaGripper.max_width_m` is the cell's
MAX_FORCE_N = 70.0  # the Panda hand's continuous force


class GripperResult(enum.IntEnum):
    SUCCEEDED = 0
    INVALID = 1
    PREEMPTED = 2
    TIMEOUT = 3


@dataclass
class GripperHandle:
    """Outcome of one gripper command; ``done`` turns True when ``code`` is final."""

    command: str
    width_m: float
    force_N: float
    code: GripperResult | None = None
    message: str = ""
    done: bool = False
    end_time_ns: int | None = None

    @property
    def succeeded(self) -> bool:
        return self.code == GripperResult.SUCCEEDED

    def _finish(self, code: GripperResult, message: str, time_ns: int) -> None:
        self.code, self.message, self.done, self.end_time_ns = code, message, True, time_ns


class GripperScene(Protocol):
    """What the gripper reads of the scene: this trial's parameters and the armed faults."""

    hidden: HiddenParams
    config: SceneConfig

    def take_gripper_ignore(self) -> bool: ...


class PandaGripper:
    """Finger gap (m), effort (N) and the gap test of paper 001 for "object held"."""

    open_force_N: float = 20.0
    timeout_s: float = 3.0

    def __init__(self, physics: Physics, world: GripperScene, arm: PandaArm) -> None:
        self.physics = physics
        self.world = world
        self.arm = arm
        self.max_width_m = hand_spec(world.config.hand).max_width_m
        self._active: GripperHandle | None = None
        self.load()
        self._hook = physics.add_step_hook(self._on_step, "panda_gripper")

    def load(self) -> None:
        """Couple and open the fingers of the (re)loaded arm; a running command is preempted."""
        w, b = self.physics, self.arm.body_id
        cid = w.client_id
        old = self._active
        if old is not None:
            old._finish(GripperResult.PREEMPTED, "world reset", w.time_ns)
        for j in FINGER_JOINTS:
            p.resetJointState(b, j, self.max_width_m / 2, 0.0, physicsClientId=cid)
        self.gear = p.createConstraint(
            b, FINGER_JOINTS[0], b, FINGER_JOINTS[1], p.JOINT_GEAR, [1, 0, 0], [0, 0, 0],
            [0, 0, 0], physicsClientId=cid,
        )
        p.changeConstraint(self.gear, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=cid)
        self._active = None
        self._last_command = "open"
        self._target_width = self.max_width_m
        self._still_steps = 0
        self._start_step = w.step_count
        self.drive(self.max_width_m, self.open_force_N, 0.1)

    def drive(self, width: float, force: float, speed: float) -> None:
        """Set the finger motors: target gap ``width`` (m), force limit (N), gap speed (m/s);
        not a command (no handle, no fault), e.g. to hold a copied world's fingers."""
        for j in FINGER_JOINTS:
            p.setJointMotorControl2(
                self.arm.body_id, j, p.POSITION_CONTROL, targetPosition=width / 2, force=force,
                maxVelocity=speed / 2, physicsClientId=self.physics.client_id,
            )

    # ----------------------------------------------------------------- state
    def finger_positions(self) -> np.ndarray:
        st = p.getJointStates(self.arm.body_id, list(FINGER_JOINTS),
                              physicsClientId=self.physics.client_id)
        return np.array([s[0] for s in st])

    def gap_m(self) -> float:
        """Distance between the finger pads (sum of the two finger joint positions), >= 0: closed
        fingers read a few 1e-8 m below their limit (solver slack), which is no gap."""
        return max(0.0, float(np.sum(self.finger_positions())))

    def effort(self) -> float:
        """Mean magnitude of the two finger motor forces (the grip force when holding)."""
        st = p.getJointStates(self.arm.body_id, list(FINGER_JOINTS),
                              physicsClientId=self.physics.client_id)
        return float(np.mean([abs(s[3]) for s in st]))

    @property
    def busy(self) -> bool:
        return self._active is not None

    def object_held(self, min_gap_m: float = 0.004, open_margin_m: float = 0.003) -> bool:
        """Paper 001's closure test: after a close, the gap stays between closed-empty and open.

        False while the fingers are still moving, after an open command, or when the fingers
        closed on nothing (gap near zero) or stayed at the width they were opened to.
        """
        if self._last_command != "close" or self._active is not None:
            return False
        g = self.gap_m()
        return min_gap_m < g < self.max_width_m - open_margin_m

    # ----------------------------------------------------------------- commands
    def _command(self, kind: str, width: float, force: float, speed: float) -> GripperHandle:
        w = self.physics
        h = GripperHandle(kind, float(width) if np.isscalar(width) else math.nan,
                          float(force) if np.isscalar(force) else math.nan)
        for nm, v, lo, hi in (("width_m", width, 0.0, self.max_width_m),
                              ("force_N", force, 1e-6, MAX_FORCE_N),
                              ("speed", speed, 1e-6, 1.0)):
            if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
                msg = f"{nm} must be in [{lo}, {hi}], got {v!r}"
                h._finish(GripperResult.INVALID, msg, w.time_ns)
                return h
        if self._active is not None:
            self._active._finish(GripperResult.PREEMPTED, f"preempted by {kind}", w.time_ns)
        self._active = h
        self._start_step = w.step_count
        self._still_steps = 0
        if self.world.take_gripper_ignore():
            h.message = "ignored"
            return h
        self._last_command = kind
        self._target_width = float(width)
        self.drive(float(width), float(force) * self.world.hidden.gripper_force_scale,
                   float(speed))
        return h

    def open(self, width_m: float | None = None, *, speed: float = 0.1) -> GripperHandle:
        """Open to ``width_m`` (m; None = fully) at ``speed`` (m/s of gap change)."""
        width = self.max_width_m if width_m is None else width_m
        return self._command("open", width, self.open_force_N, speed)

    def close(
        self, width_m: float = 0.0, *, force_N: float = 20.0, speed: float = 0.05
    ) -> GripperHandle:
        """Close towards ``width_m`` pressing with at most ``force_N`` per finger (a grasp)."""
        return self._command("close", width_m, force_N, speed)

    def execute(self, handle: GripperHandle, margin_s: float = 10.0) -> GripperHandle:
        self.physics.run_until(lambda: handle.done, margin_s)
        return handle

    def _on_step(self, physics: Physics) -> None:
        h = self._active
        if h is None:
            return
        k = physics.step_count - self._start_step
        st = p.getJointStates(self.arm.body_id, list(FINGER_JOINTS),
                              physicsClientId=physics.client_id)
        v = max(abs(s[1]) for s in st)
        self._still_steps = self._still_steps + 1 if v < 2e-3 else 0
        if k >= 12 and self._still_steps >= 12:
            self._active = None
            gap = self.gap_m()
            msg = h.message or f"stopped at gap {gap * 1e3:.1f} mm"
            h._finish(GripperResult.SUCCEEDED, msg, physics.time_ns)
            physics.signal_event()
        elif k >= self.timeout_s * physics.rate_hz:
            self._active = None
            h._finish(GripperResult.TIMEOUT, "fingers still moving", physics.time_ns)
            physics.signal_event()
