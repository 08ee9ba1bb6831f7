"""Allegro-like four-finger tactile hand built from primitives (core, no ROS).

Paper 003 (haptic exploration) uses an Allegro hand with 3-axis force sensors on the four
fingertips. This hand has a box palm, a thumb and three fingers (index, middle, ring), each a
chain of four revolute joints (abduction, proximal, middle, distal flexion) of capsule links and
a fixed spherical fingertip link whose contacts are the tactile sensor.

Hand frame: origin at the palm centre, +z the approach direction (palm towards fingertips),
fingers on the +x side, thumb on the -x side opposing them, y across the fingers. A top-down
grasp therefore has the hand's z axis along world -z.

Control, run by :meth:`TactileHand.step` once per physics step (call it before each
:meth:`Physics.step <regrasp_cell.sim.physics.Physics.step>`, e.g. from a step hook):
- the floating base follows a fixed constraint whose target pose is moved towards the goal of
  :meth:`move_to` at a bounded speed (``changeConstraint`` with a maximum force);
- ``close``: each finger flexes (velocity motors, limited torque) until its fingertip reports
  a contact force above the threshold, then holds that posture; a finger that reaches its
  joint limits or is blocked by its links stops too. When all have stopped (or after
  ``close_timeout_s``) the state is "grasping" and the fingers that touched get the spring;
- grasp force (paper 003, section 3.2, eq. 1): each fingertip in contact is pulled towards a
  virtual frame between the fingers and the thumb by a virtual spring
  ``f_i = K_i (|dp_i| - L_i) dp_i / |dp_i|``, ``dp_i = p_v - p_i``, applied as joint torques
  ``tau = J_i^T f_i`` plus gravity compensation of the finger links. The
  virtual frame is the centroid of the touching fingertips (or, optionally, the midpoint
  between thumb and fingers with a stiffer thumb spring); with ``L_i = 0`` the spring forces
  are internal (they sum to zero) and the thumb pushes as hard as the fingers together. ``K``
  is set when the grasp force is applied so that the mean fingertip force equals
  ``grasp_force_N``. The spring torque is rendered on the proximal joints (a finger is then a
  rigid lever: torque on all three flexion joints let the redundant finger buckle); the other
  joints hold their posture at contact. The torques go through pybullet velocity motors whose
  force limit is |tau| (see ``_apply_finger_commands``), not explicit TORQUE_CONTROL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation, Slerp

from regrasp_cell.sim.physics import Physics

FINGER_NAMES = ("thumb", "index", "middle", "ring")
N_FINGERS = 4
JOINTS_PER_FINGER = 4
_LINKS_PER_FINGER = JOINTS_PER_FINGER + 1  # + fixed fingertip
GRAVITY = 9.81


@dataclass(frozen=True)
class HandConfig:
    """Geometry (m, kg), gains and limits of the hand."""

    palm_half_extents: tuple[float, float, float] = (0.055, 0.055, 0.012)
    palm_mass_kg: float = 0.3
    finger_base_x: float = 0.05
    finger_ys: tuple[float, float, float] = (-0.035, 0.0, 0.035)
    link_lengths: tuple[float, float, float] = (0.054, 0.038, 0.036)
    link_radius: float = 0.009
    link_mass_kg: float = 0.03
    knuckle_mass_kg: float = 0.01
    tip_radius: float = 0.012
    tip_mass_kg: float = 0.01
    tip_friction: float = 1.0
    open_angles: tuple[float, float, float] = (-0.30, 0.05, 0.05)
    close_limits: tuple[float, float, float] = (1.6, 1.6, 1.4)
    close_rates: tuple[float, float, float] = (0.6, 0.4, 0.3)  # rad/s while closing
    close_torque_Nm: float = 0.15
    spring_speed_rad_s: float = 1.0
    virtual_frame: str = "centroid"  # or "midpoint", see TactileHand.virtual_frame
    spring_joints: tuple[int, ...] = (1,)  # joints rendering the spring torque (0 = abduction)
    position_max_torque_Nm: float = 1.0
    abduction_max_torque_Nm: float = 3.0
    max_spring_torque_Nm: float = 2.5
    base_max_force_N: float = 400.0
    max_speed_m_s: float = 0.15
    max_angular_speed_rad_s: float = 1.5
    contact_min_force_N: float = 0.05
    close_timeout_s: float = 3.0


@dataclass
class TactileReading:
    """Fingertip sensing in the world frame (N, m), fingers ordered as ``FINGER_NAMES``."""

    forces: np.ndarray  # (4, 3) net contact force on each fingertip
    in_contact: np.ndarray  # (4,) bool, |force| above the contact threshold
    fingertip_positions: np.ndarray  # (4, 3) fingertip sphere centres
    contact_points: list[np.ndarray] = field(default_factory=list)  # per finger (k, 3) on the tip
    contact_normals: list[np.ndarray] = field(default_factory=list)  # (k, 3) tip -> object
    contact_forces: list[np.ndarray] = field(default_factory=list)  # (k, 3) force on the tip
    contact_bodies: list[np.ndarray] = field(default_factory=list)  # (k,) touched body ids


def _check_pose(position, orientation_xyzw) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(position, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"position must be 3 finite numbers, got {position!r}")
    q = np.asarray(orientation_xyzw, dtype=float).reshape(-1)
    if q.shape != (4,) or not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
        raise ValueError(f"orientation_xyzw must be a finite non-zero quaternion (x, y, z, w), "
                         f"got {orientation_xyzw!r}")
    return p, q / np.linalg.norm(q)


class TactileHand:
    """A floating four-finger tactile hand in a pybullet client.

    States (``state``): "open", "opening", "closing", "grasping", "stopped" (an opening or
    closing ended by :meth:`stop`). Commands return at once; the motion happens over the
    following :meth:`step` calls.
    """

    def __init__(self, physics: Physics, position, orientation_xyzw=(1.0, 0.0, 0.0, 0.0), *,
                 config: HandConfig | None = None) -> None:
        self.client_id = physics.client_id
        self.config = config or HandConfig()
        if self.config.virtual_frame not in ("centroid", "midpoint"):
            raise ValueError("config.virtual_frame must be 'centroid' or 'midpoint', got "
                             f"{self.config.virtual_frame!r}")
        p, q = _check_pose(position, orientation_xyzw)
        cid = self.client_id
        self.dt = physics.dt
        self.body_id = self._build(p, q)
        self.tip_links = [f * _LINKS_PER_FINGER + JOINTS_PER_FINGER for f in range(N_FINGERS)]
        self.finger_joints = [[f * _LINKS_PER_FINGER + j for j in range(JOINTS_PER_FINGER)]
                              for f in range(N_FINGERS)]
        n_links = pb.getNumJoints(self.body_id, physicsClientId=cid)
        self._all_links = list(range(n_links))
        self._masses_by_finger = np.array(
            [pb.getDynamicsInfo(self.body_id, i, physicsClientId=cid)[0]
             for i in range(n_links)]).reshape(N_FINGERS, _LINKS_PER_FINGER)
        self._axes_local = np.array([[self._axis_local(f, j) for j in range(JOINTS_PER_FINGER)]
                                     for f in range(N_FINGERS)])
        self.constraint_id = pb.createConstraint(
            self.body_id, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], p.tolist(),
            childFrameOrientation=q.tolist(), physicsClientId=cid)
        pb.changeConstraint(self.constraint_id, p.tolist(), q.tolist(),
                            maxForce=self.config.base_max_force_N, physicsClientId=cid)
        self._cmd_p, self._cmd_q = p.copy(), q.copy()
        self._goal_p, self._goal_q = p.copy(), q.copy()
        self._speed = self.config.max_speed_m_s
        c = self.config
        self._open_q = np.array([[0.0, *c.open_angles] for _ in range(N_FINGERS)])
        self._target_q = self._open_q.copy()
        for f in range(N_FINGERS):
            for j, jid in enumerate(self.finger_joints[f]):
                pb.resetJointState(self.body_id, jid, self._open_q[f, j], physicsClientId=cid)
        self.state = "open"
        self._threshold_N = 0.5
        self._grasp_force_N = 0.0
        self._stopped = np.zeros(N_FINGERS, bool)
        self._touched = np.zeros(N_FINGERS, bool)
        self._spring = np.zeros(N_FINGERS, bool)
        self._K = 0.0
        self._L = np.zeros(N_FINGERS)
        self._close_time = 0.0
        self._stall = np.zeros(N_FINGERS)
        self.last_spring_forces = np.zeros((N_FINGERS, 3))

    # -----------------------------------------------------------------------------------------
    # Construction

    def _build(self, p: np.ndarray, q: np.ndarray) -> int:
        c, cid = self.config, self.client_id
        palm = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(c.palm_half_extents),
                                       physicsClientId=cid)
        palm_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(c.palm_half_extents),
                                        rgbaColor=[0.2, 0.2, 0.2, 1], physicsClientId=cid)
        caps, vis = [], []
        for length in c.link_lengths:
            caps.append(pb.createCollisionShape(
                pb.GEOM_CAPSULE, radius=c.link_radius, height=length,
                collisionFramePosition=[0, 0, length / 2], physicsClientId=cid))
            vis.append(pb.createVisualShape(
                pb.GEOM_CAPSULE, radius=c.link_radius, length=length,
                visualFramePosition=[0, 0, length / 2], rgbaColor=[0.1, 0.1, 0.1, 1],
                physicsClientId=cid))
        tip = pb.createCollisionShape(pb.GEOM_SPHERE, radius=c.tip_radius, physicsClientId=cid)
        tip_vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=c.tip_radius,
                                       rgbaColor=[0.9, 0.9, 0.9, 1], physicsClientId=cid)
        z0 = c.palm_half_extents[2]
        bases = [(-c.finger_base_x, 0.0)] + [(c.finger_base_x, y) for y in c.finger_ys]
        masses, cols, viss, poss, orns, inert, parents, types, axes = ([] for _ in range(9))
        for f, (bx, by) in enumerate(bases):
            flex_axis = [0.0, 1.0, 0.0] if f == 0 else [0.0, -1.0, 0.0]
            first = f * _LINKS_PER_FINGER + 1  # pybullet parent index of this finger's link 0
            # knuckle (abduction about the hand x axis)
            masses.append(c.knuckle_mass_kg)
            cols.append(-1)
            viss.append(-1)
            poss.append([bx, by, z0])
            inert.append([0, 0, 0])
            parents.append(0)
            types.append(pb.JOINT_REVOLUTE)
            axes.append([1.0, 0.0, 0.0])
            offsets = [0.0, *c.link_lengths[:-1]]
            for k, length in enumerate(c.link_lengths):
                masses.append(c.link_mass_kg)
                cols.append(caps[k])
                viss.append(vis[k])
                poss.append([0, 0, offsets[k]])
                inert.append([0, 0, length / 2])
                parents.append(first + k)
                types.append(pb.JOINT_REVOLUTE)
                axes.append(flex_axis)
            masses.append(c.tip_mass_kg)
            cols.append(tip)
            viss.append(tip_vis)
            poss.append([0, 0, c.link_lengths[-1]])
            inert.append([0, 0, 0])
            parents.append(first + JOINTS_PER_FINGER - 1)
            types.append(pb.JOINT_FIXED)
            axes.append([0.0, 0.0, 1.0])
            orns += [[0, 0, 0, 1]] * _LINKS_PER_FINGER
        body = pb.createMultiBody(
            baseMass=c.palm_mass_kg, baseCollisionShapeIndex=palm, baseVisualShapeIndex=palm_vis,
            basePosition=p.tolist(), baseOrientation=q.tolist(), linkMasses=masses,
            linkCollisionShapeIndices=cols, linkVisualShapeIndices=viss, linkPositions=poss,
            linkOrientations=orns, linkInertialFramePositions=inert,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * len(masses),
            linkParentIndices=parents, linkJointTypes=types, linkJointAxis=axes,
            physicsClientId=cid)
        for f in range(N_FINGERS):
            tip_link = f * _LINKS_PER_FINGER + JOINTS_PER_FINGER
            pb.changeDynamics(body, tip_link, lateralFriction=c.tip_friction,
                              spinningFriction=0.005, physicsClientId=cid)
        return body

    # -----------------------------------------------------------------------------------------
    # Commands

    def move_to(self, position, orientation_xyzw=None, *, speed_m_s: float | None = None
                ) -> None:
        """Move the palm frame to a world pose at a bounded speed (keeps the orientation if
        ``orientation_xyzw`` is None)."""
        p, q = _check_pose(position, self._goal_q if orientation_xyzw is None
                           else orientation_xyzw)
        if speed_m_s is not None and not (math.isfinite(speed_m_s) and speed_m_s > 0):
            raise ValueError(f"speed_m_s must be positive, got {speed_m_s!r}")
        self._goal_p, self._goal_q = p, q
        self._speed = self.config.max_speed_m_s if speed_m_s is None else float(speed_m_s)

    def lift(self, height_m: float, *, speed_m_s: float | None = None) -> None:
        """Raise the hand by ``height_m`` (world z) from its current goal."""
        if not math.isfinite(height_m):
            raise ValueError(f"height_m must be finite, got {height_m!r}")
        self.move_to(self._goal_p + np.array([0.0, 0.0, float(height_m)]), speed_m_s=speed_m_s)

    def open(self) -> None:
        """Release: every finger returns to the open posture under position control."""
        self._target_q = self._open_q.copy()
        self._stopped[:] = False
        self._touched[:] = False
        self._spring[:] = False
        self.state = "opening"

    def close(self, threshold_N: float = 0.5, grasp_force_N: float = 5.0) -> None:
        """Close the fingers until each fingertip feels ``threshold_N``, then apply the
        virtual-spring grasp force (mean fingertip force ``grasp_force_N``; 0 = only touch)."""
        for label, v in (("threshold_N", threshold_N), ("grasp_force_N", grasp_force_N)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{label} must be a finite number >= 0, got {v!r}")
        self._threshold_N = float(threshold_N)
        self._grasp_force_N = float(grasp_force_N)
        self._target_q = self.joint_positions()
        self._stopped[:] = False
        self._touched[:] = False
        self._spring[:] = False
        self._stall[:] = 0.0
        self._close_time = 0.0
        self.state = "closing"

    def stop(self) -> None:
        """End the running command where it is (a canceled command): the palm stays at the pose
        it has reached, and fingers that are opening or closing hold their present posture
        (state "stopped"). A grasp keeps its spring, so a held object stays held."""
        self._goal_p, self._goal_q = self._cmd_p.copy(), self._cmd_q.copy()
        if self.state in ("opening", "closing"):
            self._target_q = self.joint_positions()
            self._stopped[:] = True
            self._touched[:] = False
            self._spring[:] = False
            self.state = "stopped"

    # -----------------------------------------------------------------------------------------
    # Queries

    @property
    def is_moving(self) -> bool:
        """True while the base target has not reached the goal pose."""
        dq = abs(float(np.dot(self._cmd_q, self._goal_q)))
        return bool(np.linalg.norm(self._goal_p - self._cmd_p) > 1e-9 or dq < 1 - 1e-12)

    @property
    def fingers_in_spring(self) -> np.ndarray:
        """(4,) bool: fingers currently driven by the virtual spring."""
        return self._spring.copy()

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Actual palm pose (position, orientation_xyzw) in the world."""
        p, q = pb.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client_id)
        return np.array(p), np.array(q)

    def joint_positions(self) -> np.ndarray:
        """(4, 4) joint angles (rad), rows ``FINGER_NAMES``, columns abduction..distal."""
        out = np.zeros((N_FINGERS, JOINTS_PER_FINGER))
        for f in range(N_FINGERS):
            states = pb.getJointStates(self.body_id, self.finger_joints[f],
                                       physicsClientId=self.client_id)
            out[f] = [s[0] for s in states]
        return out

    def fingertip_positions(self) -> np.ndarray:
        """(4, 3) fingertip sphere centres in the world (m)."""
        states = pb.getLinkStates(self.body_id, self.tip_links, computeForwardKinematics=True,
                                  physicsClientId=self.client_id)
        return np.array([s[4] for s in states])

    def tactile(self, exclude_bodies: tuple[int, ...] = ()) -> TactileReading:
        """Contact sensing of the four fingertips after the last physics step.

        Per contact, the force on the fingertip is the normal force along the contact normal
        plus the two lateral friction forces along their directions; a fingertip's reading is
        the vector sum over its contact points. pybullet reports friction as the force on the
        first body of its internal contact pair and does not flip it when a bodyA filter swaps
        the pair (measured: the normal flips, the friction does not), so the contacts are read
        unfiltered, in internal order, and signed by which side the fingertip is on.
        """
        tip_index = {link: f for f, link in enumerate(self.tip_links)}
        rows: list[list[tuple]] = [[] for _ in range(N_FINGERS)]
        for cp in pb.getContactPoints(physicsClientId=self.client_id):
            if cp[1] == self.body_id and cp[3] in tip_index and cp[2] != self.body_id:
                sign, other, point = 1.0, cp[2], cp[5]
                f = tip_index[cp[3]]
            elif cp[2] == self.body_id and cp[4] in tip_index and cp[1] != self.body_id:
                sign, other, point = -1.0, cp[1], cp[6]
                f = tip_index[cp[4]]
            else:
                continue
            if other in exclude_bodies:
                continue
            rows[f].append((sign, other, point, cp))
        forces = np.zeros((N_FINGERS, 3))
        pts, nrms, cfs, bodies = [], [], [], []
        for f in range(N_FINGERS):
            if not rows[f]:
                pts.append(np.zeros((0, 3)))
                nrms.append(np.zeros((0, 3)))
                cfs.append(np.zeros((0, 3)))
                bodies.append(np.zeros(0, dtype=int))
                continue
            sign = np.array([r[0] for r in rows[f]])
            cps = [r[3] for r in rows[f]]
            n_on_b = np.array([c[7] for c in cps])
            raw = (np.array([c[9] for c in cps])[:, None] * n_on_b
                   + np.array([c[10] for c in cps])[:, None] * np.array([c[11] for c in cps])
                   + np.array([c[12] for c in cps])[:, None] * np.array([c[13] for c in cps]))
            fc = sign[:, None] * raw
            pts.append(np.array([r[2] for r in rows[f]]))
            nrms.append(-sign[:, None] * n_on_b)  # from the fingertip into the touched body
            cfs.append(fc)
            bodies.append(np.array([r[1] for r in rows[f]], dtype=int))
            forces[f] = fc.sum(0)
        in_contact = np.linalg.norm(forces, axis=1) > self.config.contact_min_force_N
        return TactileReading(forces, in_contact, self.fingertip_positions(), pts, nrms, cfs,
                              bodies)

    def fingertip_forces(self) -> np.ndarray:
        """(4, 3) net contact force on each fingertip, world frame (N)."""
        return self.tactile().forces

    # -----------------------------------------------------------------------------------------
    # Per-step control

    def step(self) -> None:
        """Advance the base target and the finger controllers by one physics step."""
        self._step_base()
        mags = np.linalg.norm(self.tactile().forces, axis=1)
        states = [pb.getJointStates(self.body_id, j, physicsClientId=self.client_id)
                  for j in self.finger_joints]
        q = np.array([[s[0] for s in st] for st in states])
        qd = np.array([[s[1] for s in st] for st in states])
        c = self.config
        if self.state == "opening":
            if np.abs(q - self._open_q).max() < 0.05:
                self.state = "open"
        elif self.state == "closing":
            self._close_time += self.dt
            limits = np.array(c.close_limits)
            for f in np.flatnonzero(~self._stopped):
                if mags[f] > self._threshold_N:
                    self._touched[f] = True
                elif (q[f, 1:] < limits - 0.01).any():
                    # still closing unless blocked by its links (no motion for a while)
                    slow = np.abs(qd[f, 1:]).max() < 0.05 and self._close_time > 0.3
                    self._stall[f] = self._stall[f] + self.dt if slow else 0.0
                    if self._stall[f] < 0.15:
                        continue
                self._stopped[f] = True
                self._target_q[f] = q[f]
            if self._stopped.all() or self._close_time > c.close_timeout_s:
                self._target_q[~self._stopped] = q[~self._stopped]
                self._stopped[:] = True
                self._start_spring()
                self.state = "grasping"
        self._apply_finger_commands(q)

    def _start_spring(self) -> None:
        self._spring = self._touched.copy()
        if self._spring.sum() < 2 or self._grasp_force_N <= 0:
            self._spring[:] = False
            return
        self._L = np.zeros(N_FINGERS)
        self._K = 1.0
        mags = np.linalg.norm(self.spring_forces(), axis=1)[self._spring]
        self._K = self._grasp_force_N / max(float(mags.mean()), 1e-4)

    def virtual_frame(self, tips: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Virtual frame position p_v and spring stiffness weights (K_i / K) of eq. 1.

        ``config.virtual_frame == "centroid"`` (default): p_v is the centroid of the
        fingertips in contact, all K_i equal. ``"midpoint"``: p_v is midway between the thumb
        tip and the centroid of the other touching fingertips, and the thumb's spring is n
        times stiffer than each of the n opposing fingers'. Both make the spring forces sum to
        zero (internal forces); the thumb pushes as hard as the fingers together.
        """
        tips = self.fingertip_positions() if tips is None else tips
        on = self._spring
        w = on.astype(float)
        fingers = on.copy()
        fingers[0] = False
        if self.config.virtual_frame == "midpoint" and on[0] and fingers.any():
            p_v = 0.5 * (tips[0] + tips[fingers].mean(0))
            w[0] = float(fingers.sum())
        elif on.any():
            p_v = tips[on].mean(0)
        else:
            p_v = tips.mean(0)
        return p_v, w

    def spring_forces(self, tips: np.ndarray | None = None) -> np.ndarray:
        """(4, 3) virtual-spring forces of eq. 1 the fingertips apply (zero when not engaged):
        f_i = K_i (|dp_i| - L_i) dp_i / |dp_i|, dp_i = p_v - p_i."""
        out = np.zeros((N_FINGERS, 3))
        if not self._spring.any():
            return out
        tips = self.fingertip_positions() if tips is None else tips
        p_v, w = self.virtual_frame(tips)
        for f in np.flatnonzero(self._spring):
            dp = p_v - tips[f]
            d = float(np.linalg.norm(dp))
            if d > 1e-9:
                out[f] = w[f] * self._K * (d - self._L[f]) * dp / d
        return out

    @staticmethod
    def _axis_local(f: int, j: int) -> np.ndarray:
        if j == 0:
            return np.array([1.0, 0.0, 0.0])
        return np.array([0.0, 1.0, 0.0]) if f == 0 else np.array([0.0, -1.0, 0.0])

    def _step_base(self) -> None:
        c = self.config
        dp = self._goal_p - self._cmd_p
        dist = float(np.linalg.norm(dp))
        step_len = self._speed * self.dt
        if dist <= step_len:
            self._cmd_p = self._goal_p.copy()
        else:
            self._cmd_p = self._cmd_p + dp * step_len / dist
        ang = 2 * math.acos(min(1.0, abs(float(np.dot(self._cmd_q, self._goal_q)))))
        max_ang = c.max_angular_speed_rad_s * self.dt
        if ang <= max_ang:
            self._cmd_q = self._goal_q.copy()
        else:
            r0, r1 = Rotation.from_quat(self._cmd_q), Rotation.from_quat(self._goal_q)
            slerp = Slerp([0.0, 1.0], Rotation.concatenate([r0, r1]))
            self._cmd_q = slerp([max_ang / ang]).as_quat()[0]
        pb.changeConstraint(self.constraint_id, self._cmd_p.tolist(), self._cmd_q.tolist(),
                            maxForce=c.base_max_force_N, physicsClientId=self.client_id)

    def _kinematics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """World joint origins (4, 4, 3), joint axes (4, 4, 3), link COMs (4, 5, 3) and the
        fingertip centres (4, 3), from one getLinkStates call."""
        st = pb.getLinkStates(self.body_id, self._all_links, computeForwardKinematics=True,
                              physicsClientId=self.client_id)
        com = np.array([s[0] for s in st]).reshape(N_FINGERS, _LINKS_PER_FINGER, 3)
        origin = np.array([s[4] for s in st]).reshape(N_FINGERS, _LINKS_PER_FINGER, 3)
        R = Rotation.from_quat([s[5] for s in st]).as_matrix().reshape(
            N_FINGERS, _LINKS_PER_FINGER, 3, 3)
        axes = np.einsum("fjab,fjb->fja", R[:, :JOINTS_PER_FINGER], self._axes_local)
        return origin[:, :JOINTS_PER_FINGER], axes, com, origin[:, JOINTS_PER_FINGER]

    @staticmethod
    def _jacobians(origins: np.ndarray, axes: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(..., 3, 4) positional Jacobians of world points on each finger w.r.t. its joints.

        Hand-written geometric Jacobian (a_j x (p - o_j)): pybullet's calculateJacobian gave
        wrong columns for this floating-base body. points: (4, k, 3) -> (4, k, 3, 4).
        """
        r = points[:, :, None, :] - origins[:, None, :, :]
        a = np.broadcast_to(axes[:, None, :, :], r.shape)
        cr = np.stack([a[..., 1] * r[..., 2] - a[..., 2] * r[..., 1],
                       a[..., 2] * r[..., 0] - a[..., 0] * r[..., 2],
                       a[..., 0] * r[..., 1] - a[..., 1] * r[..., 0]], axis=-1)
        return np.swapaxes(cr, -1, -2)

    def _apply_finger_commands(self, q: np.ndarray) -> None:
        """Position-hold, closing and spring torques for each finger.

        Joint torques (closing torque, or J^T f of the virtual spring plus gravity
        compensation) are applied through velocity motors with the torque as force limit and a
        target speed in the torque's direction: pybullet solves those motors implicitly, which
        stays stable for the light finger links where explicit TORQUE_CONTROL blew up. While
        the finger is blocked by the object the motor delivers exactly that torque.
        """
        c, cid, body = self.config, self.client_id, self.body_id
        tau_all = np.zeros((N_FINGERS, JOINTS_PER_FINGER))
        self.last_spring_forces = np.zeros((N_FINGERS, 3))
        if self._spring.any():
            origins, axes, com, tips = self._kinematics()
            spring_f = self.spring_forces(tips)
            self.last_spring_forces = spring_f
            J_tip = self._jacobians(origins, axes, tips[:, None, :])[:, 0]  # (4, 3, 4)
            # link k (knuckle, proximal, middle, distal, tip) moves with joints j <= k only
            upstream = (np.arange(JOINTS_PER_FINGER)[None, :]
                        <= np.arange(_LINKS_PER_FINGER)[:, None])
            J_com = self._jacobians(origins, axes, com) * upstream[None, :, None, :]
            up = np.array([0.0, 0.0, GRAVITY])
            tau_g = np.einsum("fkij,fk,i->fj", J_com, self._masses_by_finger, up)
            tau_all = np.einsum("fij,fi->fj", J_tip, spring_f) + tau_g
        limits = np.array(c.close_limits)
        for f in range(N_FINGERS):
            joints = self.finger_joints[f]
            if self._spring[f]:
                # the spring joints render J^T f; the others hold their posture at contact
                sj = list(c.spring_joints)
                hj = [j for j in range(JOINTS_PER_FINGER) if j not in sj]
                tau = np.clip(tau_all[f, sj], -c.max_spring_torque_Nm, c.max_spring_torque_Nm)
                vel = np.sign(tau) * c.spring_speed_rad_s
                pb.setJointMotorControlArray(body, [joints[j] for j in sj], pb.VELOCITY_CONTROL,
                                             targetVelocities=vel.tolist(),
                                             forces=np.abs(tau).tolist(), physicsClientId=cid)
                if hj:
                    pb.setJointMotorControlArray(
                        body, [joints[j] for j in hj], pb.POSITION_CONTROL,
                        targetPositions=[float(self._target_q[f, j]) for j in hj],
                        forces=[c.position_max_torque_Nm] * len(hj), physicsClientId=cid)
                continue
            pb.setJointMotorControl2(body, joints[0], pb.POSITION_CONTROL,
                                     targetPosition=float(self._target_q[f, 0]),
                                     force=c.abduction_max_torque_Nm, physicsClientId=cid)
            if self.state == "closing" and not self._stopped[f]:
                vel = np.where(q[f, 1:] < limits, np.array(c.close_rates), 0.0)
                pb.setJointMotorControlArray(body, joints[1:], pb.VELOCITY_CONTROL,
                                             targetVelocities=vel.tolist(),
                                             forces=[c.close_torque_Nm] * 3, physicsClientId=cid)
            else:
                pb.setJointMotorControlArray(body, joints[1:], pb.POSITION_CONTROL,
                                             targetPositions=self._target_q[f, 1:].tolist(),
                                             forces=[c.position_max_torque_Nm] * 3,
                                             physicsClientId=cid)

    def remove(self) -> None:
        """Remove the hand and its constraint from the simulation."""
        pb.removeConstraint(self.constraint_id, physicsClientId=self.client_id)
        pb.removeBody(self.body_id, physicsClientId=self.client_id)
