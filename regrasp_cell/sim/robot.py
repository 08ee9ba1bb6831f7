"""Franka Panda arm of the simulated cell (pybullet_data franka_panda/panda.urdf).

Inverse kinematics runs on a private kinematic twin (a second DIRECT client holding only the
arm) so that queries never disturb the physics world: pybullet's damped-least-squares IK with
null space (joint limits, rest pose), seeded from the rest pose and refined from its own answer
until the forward-kinematics residual is below 0.2 mm (pybullet alone stops near 1 mm).
Moves are executed by a step hook that tracks an interpolated joint trajectory with position
control, so they run deterministically inside :meth:`Physics.step`. The arm reads the scene it
stands in through :class:`ArmScene` (a :class:`~regrasp_cell.sim.world.SimWorld` is one), so this
module does not import the world.
"""

from __future__ import annotations

import bisect
import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import pybullet as p

from regrasp_cell.sim.hands import hand_spec, hand_urdf_path
from regrasp_cell.sim.physics import Physics
from regrasp_cell.sim.randomization import HiddenParams
from regrasp_cell.sim.scene import SceneConfig

ARM_JOINTS = tuple(range(7))
ARM_JOINT_LIST = list(ARM_JOINTS)
FINGER_JOINTS = (9, 10)
TOOL_LINK = 11  # panda_grasptarget: between the fingertips, 105 mm below the hand flange
REST_Q = (0.0, -0.35, 0.0, -2.3, 0.0, 1.95, math.pi / 4)
ARM_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINT_NAMES = ("panda_finger_joint1", "panda_finger_joint2")
SHOULDER = np.array([0.0, 0.0, 0.333])
MAX_REACH_M = 0.87
TOP_DOWN_XYZW = (1.0, 0.0, 0.0, 0.0)  # tool z pointing down, fingers closing along world y
JACOBIAN_DAMPING = 1e-6 * np.eye(6)
"""Damping of the refinement's least-squares step (J J^T + this)."""
ZERO_JOINTS_9 = [0.0] * 9
"""Joint velocities and accelerations of a Jacobian query (the twin has 9 movable joints)."""


class MoveResult(enum.IntEnum):
    """Result codes of a move (as a move action would report them)."""

    SUCCEEDED = 0
    UNREACHABLE = 1
    IK_FAILED = 2
    COLLISION = 3
    TIMEOUT = 4
    BUSY = 5
    INVALID = 6
    CANCELED = 7


@dataclass
class MoveHandle:
    """Progress and outcome of one move; ``done`` turns True when ``code`` is final."""

    code: MoveResult | None = None
    message: str = ""
    done: bool = False
    target_q: np.ndarray | None = None
    start_time_ns: int = 0
    end_time_ns: int | None = None
    final_position_error_m: float = math.nan

    @property
    def succeeded(self) -> bool:
        return self.code == MoveResult.SUCCEEDED

    def _finish(self, code: MoveResult, message: str, time_ns: int) -> None:
        self.code, self.message, self.done, self.end_time_ns = code, message, True, time_ns


@dataclass
class IKSolution:
    q: np.ndarray
    position_error_m: float
    orientation_error_rad: float
    within_limits: bool


@dataclass
class ReachabilityResult:
    """Per-pose answers of :meth:`PandaArm.reachability`."""

    reachable: np.ndarray
    position_error_m: np.ndarray
    orientation_error_rad: np.ndarray
    within_limits: np.ndarray
    q: np.ndarray


@dataclass
class JointStateSample:
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


@dataclass
class _Trajectory:
    times: np.ndarray  # s from start, waypoint times
    qs: np.ndarray  # (K, 7)
    handle: MoveHandle
    start_step: int
    deadline_step: int
    goal_position: np.ndarray | None = None
    goal_orientation: np.ndarray | None = None
    settle_steps: int = 0
    free_q: np.ndarray | None = None  # last joint positions checked free of collisions
    # contact force (N) per static body the move started pressed on: the reflex fires on such a
    # body only above collision_force_N plus this, until the arm has left the body (force 0)
    tolerated_N: dict[int, float] = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    duration_s: float = field(init=False)
    times_list: list[float] = field(init=False)
    dt_s: np.ndarray = field(init=False)  # (K - 1,) s per waypoint segment
    dq: np.ndarray = field(init=False)  # (K - 1, 7) joint change per segment
    velocities: np.ndarray = field(init=False)  # (K - 1, 7) rad/s per segment

    def __post_init__(self) -> None:
        # what the step hook reads every step, computed once (the same float64 operations)
        self.duration_s = float(self.times[-1])
        self.times_list = self.times.tolist()
        self.dt_s = np.diff(self.times)
        self.dq = np.diff(self.qs, axis=0)
        self.velocities = self.dq / self.dt_s[:, None]


def quat_angle(q1: np.ndarray, q2: np.ndarray) -> float:
    """Rotation angle between two unit quaternions (treats q and -q as the same)."""
    a = np.asarray(q1, float)
    b = np.asarray(q2, float)
    if float(np.dot(a, b)) < 0:
        b = -b
    return 4.0 * math.atan2(float(np.linalg.norm(a - b)), float(np.linalg.norm(a + b)))


def _quintic(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    th = math.acos(d)
    return (math.sin((1 - s) * th) * q0 + math.sin(s * th) * q1) / math.sin(th)


class ArmScene(Protocol):
    """What the arm reads of the scene it stands in."""

    config: SceneConfig
    hidden: HiddenParams

    def body_id(self, name: str) -> int: ...

    def static_body_ids(self) -> list[int]: ...

    def name_of_body(self, body_id: int) -> str | None: ...

    def wake(self) -> None: ...


class PandaArm:
    """The arm: joint states, tool pose, IK, reachability, and moves run as a step hook."""

    collision_force_N: float = 30.0
    position_tolerance_m: float = 0.0015
    orientation_tolerance_rad: float = math.radians(1.0)
    waypoint_rate_hz: float = 30.0
    settle_limit_s: float = 1.5

    def __init__(self, physics: Physics, world: ArmScene) -> None:
        self.physics = physics
        self.world = world
        self._twin = p.connect(p.DIRECT)
        self.urdf_path = hand_urdf_path(world.config.hand)
        travel = hand_spec(world.config.hand).finger_travel_m
        self._twin_body = p.loadURDF(
            self.urdf_path, basePosition=list(world.config.robot_base_xyz), useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=self._twin,
        )
        info = [p.getJointInfo(self._twin_body, j, physicsClientId=self._twin) for j in range(9)]
        self.lower = np.array([info[j][8] for j in ARM_JOINTS])
        self.upper = np.array([info[j][9] for j in ARM_JOINTS])
        self.max_force = np.array([info[j][10] for j in ARM_JOINTS])
        self.max_velocity = np.array([info[j][11] for j in ARM_JOINTS])
        self._max_force_list = self.max_force.tolist()
        self.rest_q = np.array(REST_Q)
        # null-space IK bounds of the 9 movable joints (arm, then the two fingers)
        self._ik_lower = [*self.lower, 0.0, 0.0]
        self._ik_upper = [*self.upper, travel, travel]
        self._ik_ranges = [u - lo for u, lo in zip(self._ik_upper, self._ik_lower, strict=True)]
        self._ik_rest = [*self.rest_q, 0.02, 0.02]
        self._fk_cache: tuple[bytes, tuple[np.ndarray, np.ndarray]] | None = None
        self._traj: _Trajectory | None = None
        self.load()
        self._hook = physics.add_step_hook(self._on_step, "panda_arm")

    def load(self) -> None:
        """Put the arm into the (rebuilt) scene at its rest pose; a running move is canceled."""
        w, cid = self.world, self.physics.client_id
        old = self._traj
        if old is not None:
            old.handle._finish(MoveResult.CANCELED, "world reset", self.physics.time_ns)
        base = w.config.robot_base_xyz
        self.body_id = p.loadURDF(
            self.urdf_path, basePosition=list(base), useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid,
        )
        for j, q in zip(ARM_JOINTS, self.rest_q, strict=True):
            p.resetJointState(self.body_id, j, q, 0.0, physicsClientId=cid)
        if w.config.table.foam_depth_m > 0.0:
            # the foam on the table: the arm's links pass through the table top to the base
            table = w.body_id("table")
            for link in range(-1, p.getNumJoints(self.body_id, physicsClientId=cid)):
                p.setCollisionFilterPair(self.body_id, table, link, -1, 0, physicsClientId=cid)
        self._hold(self.rest_q)
        self._traj = None

    def close(self) -> None:
        """Disconnect the kinematic twin (the physics client is the cell's)."""
        if self._twin >= 0:
            p.disconnect(physicsClientId=self._twin)
            self._twin = -1

    # ----------------------------------------------------------------- state
    def joint_positions(self) -> np.ndarray:
        st = p.getJointStates(self.body_id, ARM_JOINT_LIST,
                              physicsClientId=self.physics.client_id)
        return np.array([s[0] for s in st])

    def joint_state(self, include_fingers: bool = False) -> JointStateSample:
        """Positions (rad, m), velocities and efforts (N m, N) as a JointState message has them."""
        joints = list(ARM_JOINTS) + (list(FINGER_JOINTS) if include_fingers else [])
        names = ARM_JOINT_NAMES + (FINGER_JOINT_NAMES if include_fingers else ())
        st = p.getJointStates(self.body_id, joints, physicsClientId=self.physics.client_id)
        return JointStateSample(
            names=names,
            position=np.array([s[0] for s in st]),
            velocity=np.array([s[1] for s in st]),
            effort=np.array([s[3] for s in st]),
        )

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose (position m, quaternion x y z w) of the grasp target between the fingers."""
        ls = p.getLinkState(self.body_id, TOOL_LINK, computeForwardKinematics=True,
                            physicsClientId=self.physics.client_id)
        return np.array(ls[4]), np.array(ls[5])

    @property
    def busy(self) -> bool:
        return self._traj is not None

    # ----------------------------------------------------------------- kinematics
    def _twin_set(self, q: np.ndarray) -> None:
        # one call for the seven joints: a resetJointState each took 5x as long (IK calls it
        # thousands of times per trial)
        p.resetJointStatesMultiDof(self._twin_body, ARM_JOINTS, [[float(v)] for v in q],
                                   physicsClientId=self._twin)

    def forward_kinematics(self, q: Iterable[float]) -> tuple[np.ndarray, np.ndarray]:
        qa = np.asarray(q, float).reshape(-1)
        if qa.shape != (7,) or not np.all(np.isfinite(qa)):
            raise ValueError(f"q must be 7 finite joint angles, got {q!r}")
        fp, fq = self._fk(qa)
        return fp.copy(), fq.copy()

    def _fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool pose of the twin at q (7 float64), not to be modified: the last answer is
        kept, since IK asks for the pose it just refined to a second time."""
        key = q.tobytes()
        if self._fk_cache is not None and self._fk_cache[0] == key:
            return self._fk_cache[1]
        self._twin_set(q)
        ls = p.getLinkState(self._twin_body, TOOL_LINK, computeForwardKinematics=True,
                            physicsClientId=self._twin)
        pose = (np.array(ls[4]), np.array(ls[5]))
        self._fk_cache = (key, pose)
        return pose

    def inverse_kinematics(
        self,
        position: Iterable[float],
        orientation_xyzw: Iterable[float],
        *,
        seed_q: Iterable[float] | None = None,
        max_rounds: int = 6,
    ) -> IKSolution:
        """IK of the tool link with null space, seeded from ``seed_q`` (default: rest pose)."""
        pos = np.asarray(position, float).reshape(3)
        orn = np.asarray(orientation_xyzw, float).reshape(4)
        orn = orn / np.linalg.norm(orn)
        q = self.rest_q.copy() if seed_q is None else np.asarray(seed_q, float).reshape(7).copy()
        best = None
        if seed_q is not None:
            # near a known solution (path waypoints) Jacobian steps alone converge, and keep
            # the path continuous; pybullet's null-space IK is the fallback
            qr = self._refine(q, pos, orn, iters=8)
            fp, fq = self._fk(qr)
            e_p, e_r = float(np.linalg.norm(fp - pos)), quat_angle(fq, orn)
            if e_p < 2e-4 and e_r < 1e-3:
                return IKSolution(qr, e_p, e_r, True)
            best = (qr, e_p, e_r)
        for _ in range(max_rounds):
            self._twin_set(q)
            sol = p.calculateInverseKinematics(
                self._twin_body, TOOL_LINK, pos.tolist(), orn.tolist(),
                lowerLimits=self._ik_lower, upperLimits=self._ik_upper,
                jointRanges=self._ik_ranges, restPoses=self._ik_rest,
                maxNumIterations=100, residualThreshold=1e-6,
                physicsClientId=self._twin,
            )
            q = self._refine(np.clip(np.array(sol[:7]), self.lower, self.upper), pos, orn)
            fp, fq = self._fk(q)
            e_p = float(np.linalg.norm(fp - pos))
            e_r = quat_angle(fq, orn)
            if best is None or e_p + 0.05 * e_r < best[1] + 0.05 * best[2]:
                best = (q.copy(), e_p, e_r)
            if e_p < 2e-4 and e_r < 1e-3:
                break
        qb, e_p, e_r = best
        if seed_q is None and (e_p > 2e-4 or e_r > 1e-3):
            # second seed: the rest pose turned to face the target
            alt = self.rest_q.copy()
            base = np.asarray(self.world.config.robot_base_xyz, float)
            alt[0] = float(np.clip(math.atan2(pos[1] - base[1], pos[0] - base[0]),
                                   self.lower[0], self.upper[0]))
            other = self.inverse_kinematics(pos, orn, seed_q=alt, max_rounds=max_rounds)
            if other.position_error_m + 0.05 * other.orientation_error_rad < e_p + 0.05 * e_r:
                return other
        within = bool(np.all(qb >= self.lower - 1e-9) and np.all(qb <= self.upper + 1e-9))
        return IKSolution(qb, e_p, e_r, within)

    def _refine(
        self, q: np.ndarray, pos: np.ndarray, orn: np.ndarray, iters: int = 4
    ) -> np.ndarray:
        """Damped Gauss-Newton steps on the tool pose residual, within joint limits.

        Hand-written: pybullet's null-space IK stalls about 1 mm off; a few Jacobian steps from
        its answer bring the residual to micrometres.
        """
        target = orn.tolist()
        for _ in range(iters):
            fp, fq = self._fk(q)
            e_p = pos - fp
            dq_rot = p.getDifferenceQuaternion(fq.tolist(), target)
            axis, angle = p.getAxisAngleFromQuaternion(dq_rot)
            if angle > math.pi:
                angle -= 2 * math.pi
            e_r = np.asarray(axis) * angle
            if np.linalg.norm(e_p) < 2e-5 and abs(angle) < 1e-4:
                break
            lin, ang = p.calculateJacobian(
                self._twin_body, TOOL_LINK, [0.0, 0.0, 0.0], [*q.tolist(), 0.0, 0.0],
                ZERO_JOINTS_9, ZERO_JOINTS_9, physicsClientId=self._twin,
            )
            J = np.vstack([np.asarray(lin)[:, :7], np.asarray(ang)[:, :7]])
            e = np.concatenate([e_p, e_r])
            dq = J.T @ np.linalg.solve(J @ J.T + JACOBIAN_DAMPING, e)
            q = np.clip(q + dq, self.lower, self.upper)
        return q

    def reachability(
        self,
        positions: np.ndarray,
        orientations_xyzw: np.ndarray,
        *,
        position_tolerance_m: float | None = None,
        orientation_tolerance_rad: float | None = None,
    ) -> ReachabilityResult:
        """Batch IK feasibility: per pose, reachable = IK error within tolerance and limits."""
        P = np.asarray(positions, float)
        Q = np.asarray(orientations_xyzw, float)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ValueError(f"positions must be (N, 3), got shape {P.shape}")
        if Q.shape != (P.shape[0], 4):
            raise ValueError(f"orientations_xyzw must be ({P.shape[0]}, 4), got shape {Q.shape}")
        tol_p = self.position_tolerance_m if position_tolerance_m is None else position_tolerance_m
        tol_r = (self.orientation_tolerance_rad if orientation_tolerance_rad is None
                 else orientation_tolerance_rad)
        n = P.shape[0]
        out = ReachabilityResult(
            reachable=np.zeros(n, bool),
            position_error_m=np.full(n, np.inf),
            orientation_error_rad=np.full(n, np.inf),
            within_limits=np.zeros(n, bool),
            q=np.full((n, 7), np.nan),
        )
        for i in range(n):
            bad = self._validate_pose(P[i], Q[i])
            if bad:
                continue
            if np.linalg.norm(P[i] - self._shoulder()) > MAX_REACH_M + 0.05:
                continue
            sol = self.inverse_kinematics(P[i], Q[i])
            out.position_error_m[i] = sol.position_error_m
            out.orientation_error_rad[i] = sol.orientation_error_rad
            out.within_limits[i] = sol.within_limits
            out.q[i] = sol.q
            out.reachable[i] = (
                sol.within_limits
                and sol.position_error_m <= tol_p
                and sol.orientation_error_rad <= tol_r
            )
        return out

    def _shoulder(self) -> np.ndarray:
        return SHOULDER + np.asarray(self.world.config.robot_base_xyz, float)

    @staticmethod
    def _validate_pose(pos: np.ndarray, orn: np.ndarray) -> str:
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            return f"position must be 3 finite numbers, got {pos.tolist()!r}"
        if orn.shape != (4,) or not np.all(np.isfinite(orn)):
            return f"orientation must be 4 finite numbers (x, y, z, w), got {orn.tolist()!r}"
        if abs(float(np.linalg.norm(orn)) - 1.0) > 1e-3:
            return f"orientation must be a unit quaternion, norm is {np.linalg.norm(orn):.6g}"
        return ""

    # ----------------------------------------------------------------- motion
    def _hold(self, q: np.ndarray) -> None:
        p.setJointMotorControlArray(
            self.body_id, ARM_JOINT_LIST, p.POSITION_CONTROL,
            targetPositions=list(map(float, q)), targetVelocities=[0.0] * 7,
            forces=self._max_force_list, physicsClientId=self.physics.client_id,
        )

    def set_joint_positions(self, q: Iterable[float]) -> None:
        """Teleport the arm (setup only; no physics in between) and hold there."""
        qa = np.asarray(q, float).reshape(-1)
        if qa.shape != (7,) or not np.all(np.isfinite(qa)):
            raise ValueError(f"q must be 7 finite joint angles, got {q!r}")
        if self._traj is not None:
            self.cancel()
        for j, v in zip(ARM_JOINTS, qa, strict=True):
            p.resetJointState(self.body_id, j, float(v), 0.0,
                              physicsClientId=self.physics.client_id)
        self._hold(qa)
        self.world.wake()  # a cube asleep against the teleported arm must feel it

    def cancel(self) -> None:
        if self._traj is not None:
            self._traj.handle._finish(MoveResult.CANCELED, "canceled", self.physics.time_ns)
            self._traj = None
            self._hold(self.joint_positions())

    def _reject(self, code: MoveResult, message: str) -> MoveHandle:
        h = MoveHandle(start_time_ns=self.physics.time_ns)
        h._finish(code, message, self.physics.time_ns)
        return h

    def move_to_pose(
        self,
        position: Iterable[float],
        orientation_xyzw: Iterable[float] = TOP_DOWN_XYZW,
        *,
        speed: float = 0.2,
        angular_speed: float = 1.0,
        cartesian: bool = True,
        timeout_s: float | None = None,
    ) -> MoveHandle:
        """Move the tool to a world pose at peak ``speed`` (m/s); returns at once.

        ``cartesian`` follows a straight line (slerp in orientation); otherwise the path is a
        straight line in joint space to the IK goal. The trial's actuation noise offsets the
        reached pose (a real arm's repeatability).
        """
        try:
            pos = np.asarray(position, float).reshape(-1)
            orn = np.asarray(orientation_xyzw, float).reshape(-1)
        except (TypeError, ValueError):
            return self._reject(MoveResult.INVALID, "target must be numeric")
        bad = self._validate_pose(pos, orn)
        if bad:
            return self._reject(MoveResult.INVALID, bad)
        orn = orn / np.linalg.norm(orn)
        for nm, v in (("speed", speed), ("angular_speed", angular_speed)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                return self._reject(MoveResult.INVALID, f"{nm} must be positive, got {v!r}")
        if timeout_s is not None and not (math.isfinite(timeout_s) and timeout_s > 0):
            return self._reject(MoveResult.INVALID, f"timeout_s must be > 0, got {timeout_s!r}")
        if self._traj is not None:
            return self._reject(MoveResult.BUSY, "another move is running")
        if pos[2] < -0.005 - self.world.config.table.foam_depth_m:
            msg = f"target z={pos[2]:.3f} m is under the table"
            return self._reject(MoveResult.UNREACHABLE, msg)
        reach = float(np.linalg.norm(pos - self._shoulder()))
        if reach > MAX_REACH_M:
            return self._reject(
                MoveResult.UNREACHABLE,
                f"target is {reach:.3f} m from the shoulder (max {MAX_REACH_M})",
            )
        sigma = self.world.hidden.actuation_sigma_m
        goal = pos + (self.physics.rng.normal(0.0, sigma, 3) if sigma > 0 else 0.0)
        q0 = self.joint_positions()
        final = self.inverse_kinematics(goal, orn)
        if final.position_error_m > 0.01:
            return self._reject(
                MoveResult.UNREACHABLE,
                f"no joint solution closer than {final.position_error_m * 1e3:.1f} mm",
            )
        if (not final.within_limits or final.position_error_m > self.position_tolerance_m
                or final.orientation_error_rad > self.orientation_tolerance_rad):
            return self._reject(
                MoveResult.IK_FAILED,
                f"IK residual {final.position_error_m * 1e3:.2f} mm / "
                f"{math.degrees(final.orientation_error_rad):.2f} deg",
            )
        p0, r0 = self.tool_pose()
        dist = float(np.linalg.norm(goal - p0))
        ang = quat_angle(r0, orn)
        T = max(1.875 * dist / speed, 1.875 * ang / angular_speed, 0.1)
        K = max(2, math.ceil(T * self.waypoint_rate_hz) + 1)
        times = np.linspace(0.0, T, K)
        s = _quintic(times / T)
        if cartesian:
            qs = np.empty((K, 7))
            qs[0] = q0
            prev = q0
            for k in range(1, K):
                wp = p0 + s[k] * (goal - p0)
                wq = _slerp(r0, orn, float(s[k]))
                sol = self.inverse_kinematics(wp, wq, seed_q=prev, max_rounds=3)
                if sol.position_error_m > 0.003 or not sol.within_limits:
                    return self._reject(
                        MoveResult.IK_FAILED,
                        f"straight-line path has no IK solution at {s[k] * 100:.0f}% "
                        f"({sol.position_error_m * 1e3:.1f} mm off)",
                    )
                if np.max(np.abs(sol.q - prev)) > 0.5:
                    return self._reject(
                        MoveResult.IK_FAILED, "straight-line path needs a joint-space jump"
                    )
                qs[k] = prev = sol.q
            q_goal = qs[-1]
        else:
            q_goal = final.q
            qs = q0[None, :] + s[:, None] * (q_goal - q0)[None, :]
        return self._start(qs, times, q_goal, goal, orn, timeout_s)

    def move_to_joints(
        self, q: Iterable[float], *, speed: float = 0.5, timeout_s: float | None = None
    ) -> MoveHandle:
        """Move to joint angles at peak joint speed ``speed`` (rad/s); returns at once."""
        try:
            qa = np.asarray(q, float).reshape(-1)
        except (TypeError, ValueError):
            return self._reject(MoveResult.INVALID, "joint target must be numeric")
        if qa.shape != (7,) or not np.all(np.isfinite(qa)):
            msg = f"joint target must be 7 finite angles, got {q!r}"
            return self._reject(MoveResult.INVALID, msg)
        if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
            return self._reject(MoveResult.INVALID, f"speed must be positive, got {speed!r}")
        if timeout_s is not None and not (math.isfinite(timeout_s) and timeout_s > 0):
            return self._reject(MoveResult.INVALID, f"timeout_s must be > 0, got {timeout_s!r}")
        if np.any(qa < self.lower) or np.any(qa > self.upper):
            return self._reject(MoveResult.UNREACHABLE, "joint target outside the joint limits")
        if self._traj is not None:
            return self._reject(MoveResult.BUSY, "another move is running")
        q0 = self.joint_positions()
        T = max(1.875 * float(np.max(np.abs(qa - q0))) / speed, 0.1)
        K = max(2, math.ceil(T * self.waypoint_rate_hz) + 1)
        times = np.linspace(0.0, T, K)
        s = _quintic(times / T)
        qs = q0[None, :] + s[:, None] * (qa - q0)[None, :]
        return self._start(qs, times, qa, None, None, timeout_s)

    def _start(self, qs, times, q_goal, goal_pos, goal_orn, timeout_s) -> MoveHandle:
        w = self.physics
        T = float(times[-1])
        limit = T + self.settle_limit_s if timeout_s is None else timeout_s
        h = MoveHandle(target_q=q_goal.copy(), start_time_ns=w.time_ns)
        # an arm left pressed on an obstacle (a real arm after a reflex stop, too) must be able
        # to move off it: the contact it starts in is tolerated while it does not grow past its
        # starting force (`_in_collision`)
        pressed = {b: f for b, f in self._contact_forces().items() if f > 0.0}
        self._traj = _Trajectory(
            times=times, qs=qs, handle=h, start_step=w.step_count,
            deadline_step=w.step_count + math.ceil(limit * w.rate_hz),
            goal_position=goal_pos, goal_orientation=goal_orn, tolerated_N=pressed,
        )
        return h

    def execute(self, handle: MoveHandle, margin_s: float = 30.0) -> MoveHandle:
        """Step the world until ``handle`` is done (a blocking call for scripts and tests)."""
        self.physics.run_until(lambda: handle.done, margin_s)
        return handle

    def _contact_forces(self) -> dict[int, float]:
        """Total normal force (N) of the arm's contacts with each static body."""
        forces = dict.fromkeys(self.world.static_body_ids(), 0.0)
        # one query for all bodies (this runs every other step of a move)
        for c in p.getContactPoints(bodyA=self.body_id, physicsClientId=self.physics.client_id):
            if c[2] in forces:
                forces[c[2]] += c[9]
        return forces

    def _in_collision(self, tolerated_N: dict[int, float] | None = None) -> str:
        """The first static body pressed harder than the reflex threshold (plus the force the
        move started with on it, while the arm has not yet left it), as a message; "" when free.

        The tolerance is the starting force itself, not the least force seen since: leaving a
        pressed contact, the force falls unevenly (contact points come and go, 45 N jumps
        between two steps were seen), and whether such a jump crosses "least seen + threshold"
        depends on the processor's floating-point paths."""
        for b, f in self._contact_forces().items():
            extra = 0.0
            if tolerated_N is not None and b in tolerated_N:
                if f > 0.0:
                    extra = tolerated_N[b]
                else:  # left it: a new contact with it is a collision like any other
                    del tolerated_N[b]
            if f > self.collision_force_N + extra:
                return f"{f:.0f} N contact with {self.world.name_of_body(b)}"
        return ""

    def _on_step(self, physics: Physics) -> None:
        tr = self._traj
        if tr is None:
            return
        k = physics.step_count - tr.start_step
        t = (k + 1) * physics.dt
        what = self._in_collision(tr.tolerated_N) if k % 2 == 0 else ""
        if what:
            # a reflex like a real arm's: stop and back off to the last collision-free joint
            # positions, so that the arm does not stay pressed against the obstacle
            self._traj = None
            self._hold(tr.free_q if tr.free_q is not None else self.joint_positions())
            tr.handle._finish(MoveResult.COLLISION, what, physics.time_ns)
            physics.signal_event()
            return
        if k % 2 == 0:
            tr.free_q = self.joint_positions()
        if physics.step_count >= tr.deadline_step:
            self._traj = None
            self._hold(self.joint_positions())
            tr.handle._finish(MoveResult.TIMEOUT, "time limit reached before the target",
                              physics.time_ns)
            physics.signal_event()
            return
        T = tr.duration_s
        if t <= T:
            i = max(min(bisect.bisect_left(tr.times_list, t), len(tr.times_list) - 1), 1)
            a = (t - tr.times_list[i - 1]) / tr.dt_s[i - 1]
            q = tr.qs[i - 1] + a * tr.dq[i - 1]
            v = tr.velocities[i - 1]
            p.setJointMotorControlArray(
                self.body_id, ARM_JOINT_LIST, p.POSITION_CONTROL,
                targetPositions=q.tolist(), targetVelocities=v.tolist(),
                forces=self._max_force_list, physicsClientId=physics.client_id,
            )
            return
        if k == math.ceil(T * physics.rate_hz):
            self._hold(tr.qs[-1])
        st = self.joint_state()
        err = float(np.max(np.abs(st.position - tr.qs[-1])))
        if err < 2e-4 and float(np.max(np.abs(st.velocity))) < 5e-3:
            tr.settle_steps += 1
        else:
            tr.settle_steps = 0
        if tr.settle_steps >= 3:
            self._traj = None
            h = tr.handle
            if tr.goal_position is not None:
                pos, _ = self.tool_pose()
                h.final_position_error_m = float(np.linalg.norm(pos - tr.goal_position))
            h._finish(MoveResult.SUCCEEDED, "reached", physics.time_ns)
            physics.signal_event()
